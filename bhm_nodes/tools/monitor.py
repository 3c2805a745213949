"""`bhm-monitor`: a terminal ground-station monitor of the batteries of a running bhm graph.

    bhm-monitor [--battery b1 --battery b2] [--silence-s 3.0] [--period-s 1.0] [--plain]
                [--duration-s N] [--once [--wait-s 10.0]] [--method unscented]
                [--ros-args ...]

Shows per battery SOC ± σ, voltage, discharge current, RUL with its bounds and method, the
warning level (worst of the prediction's warning, the estimate's status, the battery's
`/diagnostics` statuses and `power_supply_health`), the age of the last message and SILENT when
none arrived for `--silence-s`; one line per aircraft summary (`bhm/aircraft/eod`). Batteries are
the namespaces of the topics ending in `/bhm/soc` or `/bhm/eod` (the graph is rescanned, so a
battery started later appears), or those given with `--battery`.

The graph is the one of `ROS_DOMAIN_ID` (default 0); `ROS_AUTOMATIC_DISCOVERY_RANGE` must be
SUBNET (the default when unset) to see nodes on another machine. On a terminal the table
refreshes in place; with `--plain`, or when stdout is not a terminal, one block is printed per
refresh. Exit 0 at the end or on Ctrl-C; with `--once`, 1 if no battery sent data in time.

The view model and the rendering are `bhm_nodes.ground_station.view` (no ROS); this module converts
messages and manages subscriptions whose QoS follows the publishers of each topic.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Callable, TextIO

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import BatteryState

from bhm_msgs.msg import EodPrediction, SocEstimate
from bhm_nodes.ground_station.view import (DiagnosticReading, EodReading, MonitorState, PublisherQos,
                                    SocReading, StateReading, accepts, battery_from_topic,
                                    battery_key, render, subscription_qos)
from bhm_nodes.ros import conversions as conv
from bhm_nodes.tools.cli import make_parser, summary_of

AIRCRAFT_SUFFIX = 'bhm/aircraft/eod'
DIAGNOSTICS_TOPIC = '/diagnostics'
# Deep enough to take a latched publisher's whole history (OUTPUT_QOS keeps 50).
DEPTH = 50


def soc_reading(msg: SocEstimate) -> SocReading:
    """The monitor's view of a `bhm/soc` message."""
    return SocReading(soc=float(msg.soc), soc_std=float(msg.soc_std),
                      voltage_v=float(msg.voltage_v), current_a=conv.discharge_current_a(msg),
                      estimator=str(msg.estimator), status=int(msg.status),
                      status_message=str(msg.status_message), frame_id=str(msg.header.frame_id))


def eod_reading(msg: EodPrediction) -> EodReading:
    """The monitor's view of a `bhm/eod` or `bhm/aircraft/eod` message."""
    return EodReading(method=str(msg.method), stamp_s=conv.time_to_s(msg.header.stamp),
                      rul_mean_s=float(msg.rul_mean_s), rul_lower_s=float(msg.rul_lower_s),
                      rul_upper_s=float(msg.rul_upper_s),
                      horizon_reached=bool(msg.horizon_reached), horizon_s=float(msg.horizon_s),
                      warning=int(msg.warning), warning_message=str(msg.warning_message),
                      frame_id=str(msg.header.frame_id))


def state_reading(msg: BatteryState) -> StateReading:
    """The monitor's view of a `bhm/battery_state` message (current discharge positive)."""
    sample = conv.sample_from_battery_state(msg)
    return StateReading(voltage_v=sample.voltage_v, current_a=sample.current_a,
                        health=int(msg.power_supply_health))


def diagnostic_readings(msg: DiagnosticArray) -> list[DiagnosticReading]:
    """The statuses of a DiagnosticArray (a `byte` level arrives as bytes)."""
    readings = []
    for status in msg.status:
        level = status.level
        value = int.from_bytes(level, 'little') if isinstance(level, bytes) else int(level)
        readings.append(DiagnosticReading(name=str(status.name), level=value,
                                          message=str(status.message)))
    return readings


def qos_profile(policies: PublisherQos) -> QoSProfile:
    """A keep-last subscription profile with the given reliability and durability."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
        reliability=(ReliabilityPolicy.RELIABLE if policies.reliable
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if policies.transient_local
                    else DurabilityPolicy.VOLATILE))


def _type_name(msg_type: Any) -> str:
    """'bhm_msgs/msg/SocEstimate' for the generated class SocEstimate, as the graph names it."""
    return f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'


@dataclass
class _Subscribed:
    subscription: Subscription
    policies: PublisherQos


class MonitorNode(Node):
    """Subscribes the bhm topics of the known batteries; QoS chosen per topic from its publishers.

    A subscription is made when a topic has a publisher of the expected type, with the strongest
    policies all its publishers offer (reliable and transient local for the bhm outputs, so a
    late monitor gets their last samples). rclpy's BEST_AVAILABLE policies do the same but only
    once, at creation: here a publisher that appears later and cannot be matched (e.g. a
    best-effort one) makes the subscription be created again with weaker policies.
    """

    def __init__(self, state: MonitorState, *, discover: bool,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(f'bhm_monitor_{os.getpid()}')
        self.state = state
        self.discover = discover
        self.clock = clock
        self.subscribed: dict[str, _Subscribed] = {}

    def scan(self) -> bool:
        """Find batteries and aircraft summaries, (re)subscribe their topics; True if a
        subscription was made."""
        topics = dict(self.get_topic_names_and_types())
        made = False
        if self.discover:
            for topic, types in topics.items():
                key = battery_from_topic(topic)
                if key is not None and set(types) & {_type_name(SocEstimate),
                                                     _type_name(EodPrediction)}:
                    self.state.add_battery(key)
        for key in list(self.state.batteries):
            base = '' if key == '/' else key
            made |= self._ensure(f'{base}/bhm/soc', SocEstimate, self._on_soc(key))
            made |= self._ensure(f'{base}/bhm/eod', EodPrediction, self._on_eod(key))
            made |= self._ensure(f'{base}/bhm/battery_state', BatteryState, self._on_state(key))
        for topic, types in topics.items():
            if topic.endswith('/' + AIRCRAFT_SUFFIX) and _type_name(EodPrediction) in types:
                key = battery_key(topic[:-len(AIRCRAFT_SUFFIX)])
                made |= self._ensure(topic, EodPrediction, self._on_aircraft(key))
        made |= self._ensure(DIAGNOSTICS_TOPIC, DiagnosticArray, self._on_diagnostics())
        return made

    def _ensure(self, topic: str, msg_type: Any, callback: Callable[[Any], None]) -> bool:
        type_name = _type_name(msg_type)
        publishers = [PublisherQos(
            reliable=i.qos_profile.reliability == ReliabilityPolicy.RELIABLE,
            transient_local=i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)
            for i in self.get_publishers_info_by_topic(topic) if i.topic_type == type_name]
        current = self.subscribed.get(topic)
        if not publishers or (current is not None and accepts(current.policies, publishers)):
            return False
        if current is not None:
            self.destroy_subscription(current.subscription)
        policies = subscription_qos(publishers)
        subscription = self.create_subscription(msg_type, topic, callback,
                                                qos_profile(policies))
        self.subscribed[topic] = _Subscribed(subscription, policies)
        return True

    def ready(self) -> bool:
        """True when every battery has an estimate, and a prediction if it has a prognoser."""
        if not self.state.all_have_data():
            return False
        for key, view in self.state.batteries.items():
            eod_topic = f'{"" if key == "/" else key}/bhm/eod'
            if eod_topic in self.subscribed and not view.eods:
                return False
        return True

    def _guarded(self, what: str, handle: Callable[[Any], None]) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            try:
                handle(msg)
            except Exception as err:  # a bad message must never stop the monitor
                self.state.on_bad_message(f'{what}: {type(err).__name__}: {err}')
        return callback

    def _on_soc(self, key: str) -> Callable[[Any], None]:
        return self._guarded(f'{key}/bhm/soc', lambda m: self.state.on_soc(
            key, soc_reading(m), self.clock()))

    def _on_eod(self, key: str) -> Callable[[Any], None]:
        return self._guarded(f'{key}/bhm/eod', lambda m: self.state.on_eod(
            key, eod_reading(m), self.clock()))

    def _on_state(self, key: str) -> Callable[[Any], None]:
        return self._guarded(f'{key}/bhm/battery_state', lambda m: self.state.on_state(
            key, state_reading(m), self.clock()))

    def _on_aircraft(self, key: str) -> Callable[[Any], None]:
        return self._guarded(f'{key}/{AIRCRAFT_SUFFIX}', lambda m: self.state.on_aircraft(
            key, eod_reading(m), self.clock()))

    def _on_diagnostics(self) -> Callable[[Any], None]:
        return self._guarded(DIAGNOSTICS_TOPIC, lambda m: self.state.on_diagnostics(
            diagnostic_readings(m), self.clock()))


class Screen:
    """Writes blocks: in place on a terminal (ANSI), else one block after the other."""

    def __init__(self, out: TextIO, *, in_place: bool) -> None:
        self.out = out
        self.in_place = in_place
        self.started = False

    def show(self, block: str) -> None:
        if not self.in_place:
            self.out.write(block + '\n\n')
        else:
            # Home, each line cleared to its end, then the rest of the screen: no flicker.
            prefix = '' if self.started else '\x1b[?25l\x1b[2J'   # hide the cursor, clear
            body = '\x1b[K\n'.join(block.split('\n'))
            self.out.write(f'{prefix}\x1b[H{body}\x1b[K\n\x1b[J')
        self.started = True
        self.out.flush()

    def close(self) -> None:
        if self.in_place and self.started:
            self.out.write('\x1b[?25h')
            self.out.flush()


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number of seconds, got {text!r}') from None
    if not value > 0 or value == float('inf'):
        raise argparse.ArgumentTypeError(f'expected a positive number of seconds, got {text!r}')
    return value


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Command-line options (ROS arguments already removed)."""
    parser = make_parser(
        'bhm-monitor', summary_of(__doc__),
        epilog='The ROS graph is the one of ROS_DOMAIN_ID; ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET '
               '(the default) is needed to see another machine.')
    parser.add_argument('--battery', action='append', default=[], metavar='NAMESPACE',
                        help='battery namespace to show (repeatable); default: discover them')
    parser.add_argument('--silence-s', type=_positive, default=3.0,
                        help='a battery without a message for this long is SILENT, s')
    parser.add_argument('--period-s', type=_positive, default=1.0,
                        help='refresh period, s')
    parser.add_argument('--rescan-s', type=_positive, default=1.0,
                        help='period of the graph scan for new batteries, s')
    parser.add_argument('--plain', action='store_true',
                        help='one block per refresh, no control codes (default when not a TTY)')
    parser.add_argument('--duration-s', type=_positive, default=None,
                        help='stop after this many seconds')
    parser.add_argument('--once', action='store_true',
                        help='wait for data (up to --wait-s), print one block, exit')
    parser.add_argument('--wait-s', type=_positive, default=10.0,
                        help='with --once: longest wait for every battery to send data, s')
    parser.add_argument('--method', default='',
                        help="prediction method to show; default: the prognoser's first method")
    args = parser.parse_args(argv)
    names = [b for b in args.battery if b.strip('/ ')]
    if len(names) != len(args.battery):
        parser.error('--battery needs a namespace such as b1 or /b1')
    return args


def _title(state: MonitorState) -> str:
    domain = os.environ.get('ROS_DOMAIN_ID') or '0'
    stamp = datetime.now().strftime('%Y-%m-%d %H:%M:%S')
    return (f'bhm-monitor {stamp}  ROS_DOMAIN_ID {domain}  '
            f'SILENT after {state.silence_s:g} s without a message')


def _hint(discover: bool) -> str:
    domain = os.environ.get('ROS_DOMAIN_ID') or '0'
    reach = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or 'SUBNET'
    what = 'topics */bhm/soc, */bhm/eod' if discover else 'the given batteries'
    return f'looking for {what} on ROS_DOMAIN_ID {domain}, discovery range {reach}'


def _drain(executor: SingleThreadedExecutor, state: MonitorState, *,
           quiet_s: float = 0.05, limit_s: float = 2.0) -> None:
    """Take what is already delivered (a latched history comes as a burst) before printing."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        before = state.received
        executor.spin_once(timeout_sec=quiet_s)
        if state.received == before:
            return


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Spin the monitor node until the duration ends, --once is done, or shutdown."""
    state = MonitorState(silence_s=args.silence_s, method=args.method, batteries=args.battery)
    discover = not args.battery
    node = MonitorNode(state, discover=discover)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    screen = Screen(out, in_place=out.isatty() and not args.plain and not args.once)
    start = time.monotonic()
    next_scan = next_show = last_change = start
    try:
        while rclpy.ok():
            now = time.monotonic()
            if now >= next_scan:
                if node.scan():
                    last_change = now
                next_scan = now + args.rescan_s
            if args.once:
                # Settle: a scan that found nothing new since the last subscription, so that
                # topics discovered a moment apart (a battery's eod after its soc, a second
                # battery) are shown together.
                ready = node.ready() and now - last_change >= min(args.rescan_s, args.wait_s)
                if ready or now - start >= args.wait_s:
                    _drain(executor, state)
                    now = time.monotonic()
                    screen.show(render(state, now, title=_title(state),
                                       empty_hint=_hint(discover)))
                    if state.any_has_data():
                        return 0
                    print(f'bhm-monitor: no battery data within {args.wait_s:g} s',
                          file=sys.stderr)
                    return 1
            elif now >= next_show:
                screen.show(render(state, now, title=_title(state), empty_hint=_hint(discover),
                                   color=screen.in_place))
                next_show = now + args.period_s
            if args.duration_s is not None and now - start >= args.duration_s:
                return 0
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        screen.close()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script `bhm-monitor`."""
    full = list(sys.argv if argv is None else ['bhm-monitor', *argv])
    args = parse_args(remove_ros_args(full)[1:])
    try:
        rclpy.init(args=full)
    except Exception as err:  # rclpy raises its own RCLError for e.g. a bad ROS_DOMAIN_ID
        print(f'bhm-monitor: cannot start ROS: {err}', file=sys.stderr)
        return 2
    try:
        return run(args, sys.stdout)
    except KeyboardInterrupt:
        return 0
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
