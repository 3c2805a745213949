"""`mavlink_bridge` node: the batteries' estimates out as MAVLink BATTERY_STATUS, and an
autopilot's BATTERY_STATUS / SYS_STATUS in as `battery/state`.

Out (`url`, '' = none): for each namespace of `batteries`, it subscribes `bhm/soc`, `bhm/eod` and
`bhm/battery_state` there and sends, `rate_hz` times a second, a BATTERY_STATUS with id
`battery_ids[k]`: `battery_remaining` from the SOC, `time_remaining` from the RUL
(`time_remaining_statistic`, the lower bound by default, counted down from the prediction's
stamp to the estimate's), voltage (cells when the input has them), current, temperature and a
charge state from the estimator's warning level. It speaks as component `component_id` (191,
MAV_COMP_ID_ONBOARD_COMPUTER) of system `system_id` (the vehicle's), with a HEARTBEAT a second.
A battery whose bhm/soc stops for `stale_timeout_s` is no longer sent.

In (`input_url`, '' = none; the same string as `url` = the same connection): BATTERY_STATUS of
the ids in `input_ids` from the autopilot (`input_system_id`, `input_component_id`) are published
as sensor_msgs/BatteryState on `<input_namespaces[k]>/battery/state` (one namespace for all:
one shared topic, told apart by `location` 'id<N>', as MAVROS does), stamped with this node's
clock on arrival (the message has no time of its own). SYS_STATUS stands for battery 0 while no
BATTERY_STATUS of id 0 comes (`input_sys_status`). All the packing and unpacking is
`bhm_nodes.mavlink.battery_fields`; docs/mavlink.md says what PX4, ArduPilot and the ground stations do
with these messages.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from bhm_nodes.core.tracker import STATUS_ERROR, STATUS_OK, STATUS_WARN
from bhm_nodes.mavlink import battery_fields as mav
from bhm_nodes.mavlink.link import Link, LinkError
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import (INTERNAL_QOS, ConfigError, Param, SinceLastReport, Throttle,
                                  declare, node_arguments, run_node)

STATISTICS = ('lower', 'median', 'mean', 'upper')
MSG_BATTERY_STATUS = 147
PARAMS = (
    Param('url', 'udpout:127.0.0.1:14550', "pymavlink connection BATTERY_STATUS goes to: "
          "udpout:HOST:PORT, udpin:ADDR:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD; '' = send none"),
    Param('rate_hz', 1.0, 'BATTERY_STATUS messages a second, each battery', 0.01, 50.0),
    Param('batteries', [''], "namespaces whose bhm/soc, bhm/eod, bhm/battery_state are sent "
          "('' = this node's own)"),
    Param('battery_ids', [10], 'MAVLink battery id of each entry of batteries (the last one '
          "counts on for the rest); keep them apart from the autopilot's own (0, 1, ...)"),
    Param('system_id', 1, 'MAVLink system id this node sends as (the vehicle\'s)', 1, 255),
    Param('component_id', 191, 'MAVLink component id this node sends as (191 = '
          'MAV_COMP_ID_ONBOARD_COMPUTER)', 1, 255),
    Param('heartbeat', True, 'send a HEARTBEAT (onboard controller) every second'),
    Param('time_remaining_statistic', 'lower', f'RUL sent as time_remaining, one of '
          f'{", ".join(STATISTICS)} (lower = the lower bound: cautious)'),
    Param('eod_method', '', "prediction method whose RUL is sent; '' = the prognoser's first "
          '(the one its warnings follow)'),
    Param('stale_timeout_s', 5.0, 'a battery with no bhm/soc for this long is not sent, and an '
          'input battery 0 with no BATTERY_STATUS for this long falls back to SYS_STATUS '
          '(s, wall time)', 0.1, 3600.0),
    Param('eod_max_age_s', 60.0, 'a prediction older than this (s of stamps) before the estimate '
          'gives time_remaining unknown', 0.1, 86400.0),
    Param('input_url', '', "pymavlink connection to read the autopilot's battery messages from "
          "('' = none; the same as url = that connection)"),
    Param('input_ids', [0], 'MAVLink battery ids published as battery/state'),
    Param('input_namespaces', [''], 'namespace of each input id (one for all: a shared topic)'),
    Param('input_system_id', 1, 'system id of the autopilot read (0 = any)', 0, 255),
    Param('input_component_id', 1, 'component id of the autopilot read (1 = '
          'MAV_COMP_ID_AUTOPILOT1, 0 = any)', 0, 255),
    Param('input_sys_status', True, 'take SYS_STATUS as battery 0 while no BATTERY_STATUS id 0 '
          'comes'),
    Param('input_rate_hz', 0.0, 'ask the autopilot for BATTERY_STATUS at this rate (every 10 s, '
          'MAV_CMD_SET_MESSAGE_INTERVAL); 0 = leave its rate', 0.0, 100.0),
    Param('diagnostics_period_s', 1.0, 'period of /diagnostics (s, wall time)', 0.05, 60.0),
)
# Reliable and volatile: matches the estimator's and prognoser's transient-local writers and any
# other; only the latest message counts.
LATEST_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TECHNOLOGY = {BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO: 'lipo',
              BatteryState.POWER_SUPPLY_TECHNOLOGY_LIFE: 'life',
              BatteryState.POWER_SUPPLY_TECHNOLOGY_LION: 'lion',
              BatteryState.POWER_SUPPLY_TECHNOLOGY_NIMH: 'nimh'}
TECHNOLOGY_IDS = {name: number for number, name in TECHNOLOGY.items()}
HEALTH_IDS = {'overheat': BatteryState.POWER_SUPPLY_HEALTH_OVERHEAT,
              'cold': BatteryState.POWER_SUPPLY_HEALTH_COLD,
              'failure': BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE}
# The estimator's output health (conversions.power_supply_health) -> warning level.
HEALTH_LEVEL = {BatteryState.POWER_SUPPLY_HEALTH_GOOD: 0,
                BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE: 1,
                BatteryState.POWER_SUPPLY_HEALTH_DEAD: 2}


def topic(namespace: str, name: str) -> str:
    """`name` in `namespace` ('' = the node's own)."""
    return f'{namespace.rstrip("/")}/{name}' if namespace.strip('/') else name


@dataclass
class Source:
    """One battery sent: its id and the latest of its three topics."""

    battery_id: int
    namespace: str
    soc: SocEstimateMsg | None = None
    soc_wall: float = -math.inf
    eod: EodPredictionMsg | None = None
    state: BatteryState | None = None


def battery_state_msg(reading: mav.BatteryReading, stamp: Any) -> BatteryState:
    """sensor_msgs/BatteryState of a reading: current negative when discharging (ROS)."""
    msg = BatteryState()
    msg.header.stamp = stamp
    msg.voltage = reading.voltage_v
    msg.current = -reading.discharge_current_a
    msg.temperature = reading.temperature_c
    msg.charge = msg.capacity = msg.design_capacity = math.nan
    msg.percentage = reading.remaining
    i = reading.discharge_current_a
    msg.power_supply_status = (
        BatteryState.POWER_SUPPLY_STATUS_CHARGING if reading.charging or i < 0 else
        BatteryState.POWER_SUPPLY_STATUS_DISCHARGING if i > 0 else
        BatteryState.POWER_SUPPLY_STATUS_NOT_CHARGING if i == 0 else
        BatteryState.POWER_SUPPLY_STATUS_UNKNOWN)
    msg.power_supply_health = HEALTH_IDS.get(reading.health,
                                             BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN)
    msg.power_supply_technology = TECHNOLOGY_IDS.get(
        reading.technology, BatteryState.POWER_SUPPLY_TECHNOLOGY_UNKNOWN)
    msg.present = True
    msg.cell_voltage = [float(v) for v in reading.cell_voltages_v]
    msg.location = f'id{reading.battery_id}'
    return msg


class MavlinkBridgeNode(Node):
    """Thin adapter: bhm/soc + bhm/eod -> BATTERY_STATUS; BATTERY_STATUS -> battery/state."""

    def __init__(self) -> None:
        super().__init__('mavlink_bridge')
        p = declare(self, PARAMS)
        if p['time_remaining_statistic'] not in STATISTICS:
            msg = (f"parameter 'time_remaining_statistic' must be one of {STATISTICS}, got "
                   f"{p['time_remaining_statistic']!r}")
            raise ConfigError(msg)
        self.p = p
        self.sources = self._sources(p['batteries'], p['battery_ids']) if p['url'] else []
        self.inputs = self._inputs(p['input_ids'], p['input_namespaces']) if p['input_url'] else {}
        self.ids = (p['system_id'], p['component_id'])
        self.out_link = self.in_link = None
        try:
            if p['url']:
                self.out_link = Link(p['url'], system_id=p['system_id'],
                                     component_id=p['component_id'])
            if p['input_url']:
                self.in_link = (self.out_link if p['input_url'] == p['url'] else
                                Link(p['input_url'], system_id=p['system_id'],
                                     component_id=p['component_id']))
        except LinkError as err:
            self._close_links()
            raise ConfigError(str(err)) from err
        self.counts = dict.fromkeys((
            'sent', 'send_errors', 'battery_status_in', 'sys_status_in', 'published',
            'bad_data', 'unknown_battery_ids', 'invalid', 'other_sources', 'receive_errors'), 0)
        self.throttles = {key: Throttle(5.0) for key in self.counts}
        self.bad_since_report = SinceLastReport()
        self.unsent_since_report = SinceLastReport()
        self.last_problem = ''
        self.battery0_wall = -math.inf   # when BATTERY_STATUS of id 0 last came
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        for source in self.sources:
            self.create_subscription(SocEstimateMsg, topic(source.namespace, 'bhm/soc'),
                                     lambda m, s=source: self.on_soc(s, m), LATEST_QOS)
            self.create_subscription(EodPredictionMsg, topic(source.namespace, 'bhm/eod'),
                                     lambda m, s=source: self.on_eod(s, m), LATEST_QOS)
            self.create_subscription(BatteryState, topic(source.namespace, 'bhm/battery_state'),
                                     lambda m, s=source: self.on_state(s, m), LATEST_QOS)
        if self.out_link is not None:
            self.create_timer(1.0 / p['rate_hz'], self.send_all, clock=steady)
        if p['heartbeat'] and (self.out_link or self.in_link):
            self.create_timer(1.0, self.send_heartbeats, clock=steady)
        if self.in_link is not None:
            self.create_timer(0.02, self.receive_all, clock=steady)
            if p['input_rate_hz'] > 0:
                self.create_timer(10.0, self.request_rate, clock=steady)
                self.request_rate()
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', INTERNAL_QOS)
        self.create_timer(p['diagnostics_period_s'], self.publish_diagnostics)
        self.get_logger().info(
            f'sending {len(self.sources)} batteries as {p["system_id"]}/{p["component_id"]} to '
            f'{p["url"] or "nowhere"} at {p["rate_hz"]:g} Hz '
            f'(ids {[s.battery_id for s in self.sources]}); reading '
            f'{p["input_url"] or "nothing"} (ids {sorted(self.inputs)})')

    def _sources(self, namespaces: list[str], ids: list[int]) -> list[Source]:
        """One Source per namespace, with its id (the last of `ids` counting on)."""
        wanted = [ids[k] if k < len(ids) else ids[-1] + k - len(ids) + 1
                  for k in range(len(namespaces))]
        if not ids or any(not 0 <= i <= 254 for i in wanted) or len(set(wanted)) != len(wanted):
            msg = f"parameter 'battery_ids' must give distinct ids within 0..254, got {wanted}"
            raise ConfigError(msg)
        self._check_names(namespaces, 'bhm/soc')
        return [Source(i, ns) for i, ns in zip(wanted, namespaces)]

    def _inputs(self, ids: list[int], namespaces: list[str]) -> dict[int, Any]:
        """A battery/state publisher per input id."""
        if len(set(ids)) != len(ids) or any(not 0 <= i <= 254 for i in ids):
            raise ConfigError(f"parameter 'input_ids' must be distinct ids in 0..254, got {ids}")
        if len(namespaces) not in (1, len(ids)):
            msg = (f"parameter 'input_namespaces' must have one entry or one per input id "
                   f"({len(ids)}), got {namespaces}")
            raise ConfigError(msg)
        names = [topic(namespaces[k if len(namespaces) > 1 else 0], 'battery/state')
                 for k in range(len(ids))]
        self._check_names(namespaces, 'battery/state')
        publishers = {name: self.create_publisher(BatteryState, name, INTERNAL_QOS)
                      for name in dict.fromkeys(names)}
        return {i: publishers[name] for i, name in zip(ids, names)}

    def _check_names(self, namespaces: list[str], name: str) -> None:
        for ns in namespaces:
            try:
                self.resolve_topic_name(topic(ns, name))
            except InvalidTopicNameException as err:
                raise ConfigError(f'namespace {ns!r}: {err}') from err

    def _close_links(self) -> None:
        for link in {id(x): x for x in (self.out_link, self.in_link) if x}.values():
            link.close()

    def destroy_node(self) -> None:
        """Close the MAVLink connections, then the node."""
        self._close_links()
        super().destroy_node()

    def problem(self, key: str, text: str) -> None:
        """Count a problem of kind `key`; warn about it, throttled per kind."""
        self.counts[key] += 1
        self.last_problem = text
        if self.throttles[key].ready():
            self.get_logger().warn(f'{text} ({self.counts[key]} so far)')

    def on_soc(self, source: Source, msg: SocEstimateMsg) -> None:
        source.soc, source.soc_wall = msg, time.monotonic()

    def on_state(self, source: Source, msg: BatteryState) -> None:
        source.state = msg

    def on_eod(self, source: Source, msg: EodPredictionMsg) -> None:
        """Keep the prediction of `eod_method`, or the first of each stamp (the prognoser's first
        method, which its warnings follow)."""
        method = self.p['eod_method']
        if method and msg.method != method:
            return
        if (not method and source.eod is not None
                and conv.time_to_s(msg.header.stamp) <= conv.time_to_s(source.eod.header.stamp)):
            return
        source.eod = msg

    def report(self, source: Source, soc: SocEstimateMsg) -> mav.BatteryReport:
        """The BatteryReport of a battery's latest estimate `soc` and its other messages."""
        t_s = conv.time_to_s(soc.header.stamp)
        remaining, level = math.nan, -1
        if source.eod is not None:
            eod = source.eod
            age = t_s - conv.time_to_s(eod.header.stamp)
            if age <= self.p['eod_max_age_s']:
                rul = getattr(eod, f'rul_{self.p["time_remaining_statistic"]}_s')
                remaining = mav.time_remaining_s(rul, horizon_s=eod.horizon_s, age_s=age)
            level = int(eod.warning) if int(eod.warning) in (0, 1, 2) else -1
        temperature, cells, technology = math.nan, (), 'unknown'
        if source.state is not None:
            state = source.state
            temperature, cells = state.temperature, tuple(state.cell_voltage)
            technology = TECHNOLOGY.get(state.power_supply_technology, 'unknown')
            level = HEALTH_LEVEL.get(state.power_supply_health, level)
        return mav.BatteryReport(
            battery_id=source.battery_id, soc=soc.soc, time_remaining_s=remaining,
            voltage_v=soc.voltage_v, discharge_current_a=conv.discharge_current_a(soc),
            temperature_c=temperature, cell_voltages_v=cells, warning_level=level,
            technology=technology)

    def send_all(self) -> None:
        """One BATTERY_STATUS per battery with a fresh estimate."""
        now = time.monotonic()
        for source in self.sources:
            soc = source.soc
            if soc is None or now - source.soc_wall > self.p['stale_timeout_s']:
                continue
            try:
                fields = mav.battery_status_fields(self.report(source, soc))
                self.out_link.send_battery_status(fields)
                self.counts['sent'] += 1
            except (LinkError, ValueError, TypeError) as err:
                self.problem('send_errors', f'battery {source.battery_id} not sent: {err}')

    def send_heartbeats(self) -> None:
        for link in {id(x): x for x in (self.out_link, self.in_link) if x}.values():
            try:
                link.send_heartbeat()
            except LinkError as err:
                self.problem('send_errors', f'HEARTBEAT not sent: {err}')

    def request_rate(self) -> None:
        try:
            self.in_link.request_interval(
                MSG_BATTERY_STATUS, self.p['input_rate_hz'],
                target_system=self.p['input_system_id'] or 1,
                target_component=self.p['input_component_id'] or 1)
        except LinkError as err:
            self.problem('send_errors', f'message interval not requested: {err}')

    def receive_all(self) -> None:
        """Every message waiting on the input connection."""
        try:
            messages = self.in_link.receive()
        except LinkError as err:
            self.problem('receive_errors', str(err))
            return
        for msg in messages:
            try:
                self.on_message(msg)
            except Exception as err:  # a bad message must never stop the timer
                self.problem('invalid', f'{msg.get_type()} dropped: {type(err).__name__}: {err}')

    def on_message(self, msg: Any) -> None:
        """One received message: published if it is a battery message of an input id."""
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            self.problem('bad_data', f'malformed MAVLink data: {msg.reason}')
            return
        if kind not in ('BATTERY_STATUS', 'SYS_STATUS'):
            return
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        system, component = self.p['input_system_id'], self.p['input_component_id']
        if (source == self.ids or (system and source[0] != system)
                or (component and source[1] != component)):
            self.counts['other_sources'] += 1
            return
        now = time.monotonic()
        if kind == 'BATTERY_STATUS':
            self.counts['battery_status_in'] += 1
            reading = mav.reading_from_battery_status(msg.to_dict())
            if reading.battery_id == 0:
                self.battery0_wall = now
        else:
            self.counts['sys_status_in'] += 1
            if (not self.p['input_sys_status']
                    or now - self.battery0_wall <= self.p['stale_timeout_s']):
                return
            reading = mav.reading_from_sys_status(msg.to_dict())
        publisher = self.inputs.get(reading.battery_id)
        if publisher is None:
            self.problem('unknown_battery_ids', f'{kind} of battery id {reading.battery_id} '
                         f'ignored: not in input_ids {sorted(self.inputs)}')
            return
        publisher.publish(battery_state_msg(reading, self.get_clock().now().to_msg()))
        self.counts['published'] += 1

    def publish_diagnostics(self) -> None:
        """One status: what went out, what came in, and the problems since the last report."""
        now = time.monotonic()
        stale = [s.battery_id for s in self.sources
                 if now - s.soc_wall > self.p['stale_timeout_s']]
        bad = sum(self.counts[k] for k in ('send_errors', 'bad_data', 'unknown_battery_ids',
                                           'invalid', 'receive_errors'))
        newly_bad = self.bad_since_report(bad)
        newly_unsent = self.unsent_since_report(self.counts['send_errors'])
        status, message = STATUS_OK, 'ok'
        if newly_bad:
            status, message = STATUS_WARN, (f'{newly_bad} problems since the last report: '
                                            f'{self.last_problem}')
        if stale:
            status, message = STATUS_WARN, f'no bhm/soc of batteries {stale}: not sent'
        if newly_unsent:
            status, message = STATUS_ERROR, (f'{newly_unsent} messages not sent since the last '
                                             f'report: {self.last_problem}')
        values = {'url': self.p['url'], 'input_url': self.p['input_url'],
                  'system_id': str(self.ids[0]), 'component_id': str(self.ids[1]),
                  'battery_ids': ','.join(str(s.battery_id) for s in self.sources),
                  'last_problem': self.last_problem,
                  **{key: str(n) for key, n in self.counts.items()}}
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [conv.diagnostic_status(
            name=f'bhm/{self.get_namespace().strip("/") or "vehicle"}/mavlink_bridge',
            hardware_id=self.p['url'] or self.p['input_url'], status=status, message=message,
            values=values)]
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Console script `mavlink_bridge`."""
    return run_node('mavlink_bridge', MavlinkBridgeNode,
                    node_arguments('mavlink_bridge', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
