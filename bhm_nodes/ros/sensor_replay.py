"""`sensor_replay` node: publishes a recorded flight as `battery/state`, with its own timing.

Reads a rosbag2 (directory, `.mcap` or `.db3`), a CSV recording (docs/formats.md), or a PX4 ULog / ArduPilot
DataFlash flight log (battery `instance`, see `bhm_nodes.recordings`). Bag messages are republished
byte for byte, header stamps included; a CSV or a log is converted to BatteryState (current negated
to the ROS convention; a log's stamps are the autopilot's boot time). `truth/battery_state` is
republished when the recording has it (bag topic `/truth/battery_state`, CSV column `soc_true`).
A bag or a CSV is read as it plays; a bag its recorder never closed is replayed up to its last
flushed chunk, with a warning. Exits 0 at the end of the file.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.input_checks import InputCheckError, check_recording
from bhm_nodes.core.tracker import Sample
from bhm_nodes.recordings.bags import BagReader
from bhm_nodes.recordings.recording import (BATTERY_STATE, CURRENT_SIGNS, DEFAULT_TOPIC,
                                            TRUTH_TOPIC, Recording, RecordingError,
                                            check_bag_topic, iter_csv, iter_recording,
                                            typestore)
from bhm_nodes.recordings.flight_logs import detect_log_format, read_flight_log
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import ConfigError, Param, declare, node_arguments

PARAMS = (
    Param('file', '', 'recording to replay: bag directory, .mcap, .db3, .csv, PX4 ULog (.ulg) '
          'or ArduPilot DataFlash log (.bin)'),
    Param('topic', DEFAULT_TOPIC, 'BatteryState topic inside a bag'),
    Param('truth_topic', TRUTH_TOPIC, 'truth BatteryState topic inside a bag (optional)'),
    Param('rate', 1.0, 'speed factor: 1.0 = real time, 0.0 = as fast as reliable subscribers '
          'keep up (best-effort ones, the estimator, are not waited for)',
          0.0, 10000.0),
    Param('loop', False, 'start again at the end instead of exiting'),
    Param('publish_clock', False, 'publish the recording time on /clock'),
    Param('current_sign', 'discharge-positive', f'CSV current sign, one of {CURRENT_SIGNS}'),
    Param('instance', 0, 'battery instance in a flight log: the battery_status instance of a '
          'ULog, the BAT Inst of a DataFlash log (BAT/BAT2 before ArduPilot 4.0); 0 = the first',
          0, 255),
    Param('wait_for_subscribers', 0, 'wait for this many battery/state subscribers first', 0, 100),
    Param('wait_timeout_s', 30.0, 'give up waiting for subscribers after this long, s',
          0.0, 3600.0),
    Param('start_delay_s', 0.5, 'pause before the first message (lets subscribers settle), s',
          0.0, 60.0),
    Param('frame_id', 'battery', 'frame_id of messages built from a CSV'),
)

# Keep every sample until reliable subscribers (a recorder) have it: a slow reader delays the
# replay instead of losing messages. Best-effort readers (the estimator) are not waited for.
REPLAY_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

# How long a reliable subscriber may acknowledge nothing (a publish refused, or the last
# messages at the end left unacknowledged) before the replay gives up, s.
PUBLISH_RETRY_S = 60.0


class ReplayStalled(RuntimeError):
    """A reliable subscriber acknowledged nothing for longer than PUBLISH_RETRY_S."""


def publish_waiting(pub: Any, msg: object) -> bool:
    """Publish `msg`, again while a reliable subscriber's full history refuses it; False if the
    node is shutting down.

    A keep-all publisher waits for its reliable subscribers (a recorder) when their history is
    full and gives up after the middleware's blocking time with an error: then it is sent again
    once they have acknowledged, so a slow subscriber slows the replay down and misses nothing.
    Best-effort subscribers (the estimator) are never waited for.
    """
    deadline = time.monotonic() + PUBLISH_RETRY_S
    while True:
        try:
            pub.publish(msg)
            return True
        except Exception as err:  # rclpy's RCLError: a timeout, or the context shut down
            if not rclpy.ok():   # SIGINT/SIGTERM shut the context down since the check
                return False
            if time.monotonic() > deadline:
                raise ReplayStalled(f'{pub.topic_name}: a subscriber has acknowledged nothing '
                                    f'for {PUBLISH_RETRY_S:g} s ({err})') from err
            pub.wait_for_all_acked(Duration(seconds=0.5))


def flush(pub: Any) -> bool:
    """Wait until every reliable subscriber has acknowledged all that `pub` published; False if
    the node is shutting down.

    A message lost on the way (a full socket or shared-memory queue on a loaded machine) is sent
    again only after the writer's next heartbeat, every 3 s with Fast DDS: a rate-0 replay's
    last messages are often acknowledged 2-3 s after they were published, sometimes later than
    5 s. Exiting before then would take them away from the subscriber.
    """
    deadline = time.monotonic() + PUBLISH_RETRY_S
    while not pub.wait_for_all_acked(Duration(seconds=0.5)):
        if not rclpy.ok():
            return False
        if time.monotonic() > deadline:
            raise ReplayStalled(f'{pub.topic_name}: a subscriber has not acknowledged the last '
                                f'messages for {PUBLISH_RETRY_S:g} s')
    return True


# (recording time s, 'state' | 'truth', message or raw CDR bytes)
Item = tuple[float, str, object]


def _bag_items(path: Path, topic: str, truth_topic: str,
               warn: Callable[[str], None]) -> Iterator[Item]:
    try:
        yield from _read_bag_items(path, topic, truth_topic, warn)
    except RecordingError:
        raise
    except Exception as err:  # rosbags raises many types for a damaged file
        msg = f'cannot read bag {str(path)!r}: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err


def _read_bag_items(path: Path, topic: str, truth_topic: str,
                    warn: Callable[[str], None]) -> Iterator[Item]:
    with BagReader(path, store=typestore()) as reader:
        if reader.recovered:
            warn(f'{reader.recovered}: replaying what its recorder flushed')
        if reader.topics_known and reader.topics.get(topic) != BATTERY_STATE:
            have = ', '.join(f'{t} ({m})' for t, m in reader.topics.items()) or 'no topics'
            msg = f'{path}: no {BATTERY_STATE} on topic {topic!r}; the bag has {have}'
            raise RecordingError(msg)
        kinds = {topic: 'state'}
        if reader.topics.get(truth_topic, BATTERY_STATE) == BATTERY_STATE:
            kinds[truth_topic] = 'truth'
        for name, msgtype, log_ns, raw in reader.raw_messages(kinds):
            if msgtype == BATTERY_STATE:
                yield log_ns * 1e-9, kinds[name], raw
        if not reader.topics_known:
            check_bag_topic(reader, topic, after=True)


def _recording_items(chunks: Iterable[Recording], frame_id: str) -> Iterator[Item]:
    for rec in chunks:
        for k, sample in enumerate(rec.samples()):
            yield sample.t_s, 'state', conv.battery_state_from_sample(sample, frame_id=frame_id)
            if rec.soc_true is not None:
                truth = conv.battery_state_from_sample(sample, frame_id=frame_id)
                truth.percentage = float(rec.soc_true[k])
                yield sample.t_s, 'truth', truth


class SensorReplay(Node):
    """Publishes the items of a recording at the recording's pace (scaled by `rate`)."""

    def __init__(self) -> None:
        super().__init__('sensor_replay')
        self.p = declare(self, PARAMS)
        if not self.p['file']:
            msg = ("parameter 'file' is required (a bag directory, .mcap, .db3, .csv, .ulg or "
                   ".bin)")
            raise ConfigError(msg)
        self.path = Path(self.p['file'])
        if not self.path.exists():
            msg = f"parameter 'file': {str(self.path)!r} does not exist"
            raise ConfigError(msg)
        if self.p['current_sign'] not in CURRENT_SIGNS:
            msg = f"parameter 'current_sign' must be one of {CURRENT_SIGNS}"
            raise ConfigError(msg)
        self.log: Recording | None = None
        self.told: set[str] = set()
        if detect_log_format(self.path) is not None:
            # Read once: a log is converted as a whole, and its warnings are said at start-up.
            self.log = read_flight_log(self.path, instance=self.p['instance'])
            for warning in self.log.warnings:
                self.get_logger().warn(warning)
        elif self.p['instance'] != 0:
            msg = (f"parameter 'instance' ({self.p['instance']}) selects a battery in a flight "
                   f'log; {self.path} is a bag or a CSV, which holds one battery')
            raise ConfigError(msg)
        self.is_csv = self.log is None and not (self.path.is_dir()
                                                or self.path.suffix in ('.mcap', '.db3'))
        # Fail at start-up, with the reason, on a file that cannot be read at all, or whose
        # order or current sign is wrong.
        next(iter(self.items()), None)
        first = self.log or next(iter_recording(self.path, topic=self.p['topic'],
                                                current_sign=self.p['current_sign']), None)
        if first is not None:   # judged on the first chunk, as bhm-evaluate does
            check_recording(first, sign_option="parameter 'current_sign'",
                            current_sign=self.p['current_sign'])
        self.state_pub = self.create_publisher(BatteryState, 'battery/state', REPLAY_QOS)
        self.truth_pub = self.create_publisher(BatteryState, 'truth/battery_state', REPLAY_QOS)
        self.clock_pub = (self.create_publisher(Clock, '/clock', 10)
                          if self.p['publish_clock'] else None)
        self.published = 0

    def items(self) -> Iterator[Item]:
        """The recording's messages in order."""
        if self.log is not None:
            return _recording_items([self.log], self.p['frame_id'])
        if self.is_csv:   # read as it plays, in chunks
            return _recording_items(iter_csv(self.path, current_sign=self.p['current_sign']),
                                    self.p['frame_id'])
        return _bag_items(self.path, self.p['topic'], self.p['truth_topic'], self._warn_once)

    def _warn_once(self, text: str) -> None:
        if text not in self.told:
            self.told.add(text)
            self.get_logger().warn(text)

    def wait_for_subscribers(self) -> None:
        """Block until enough battery/state subscribers are matched, or the timeout."""
        wanted = self.p['wait_for_subscribers']
        deadline = time.monotonic() + self.p['wait_timeout_s']
        while (wanted and self.state_pub.get_subscription_count() < wanted
               and time.monotonic() < deadline and rclpy.ok()):
            time.sleep(0.05)
        if wanted and self.state_pub.get_subscription_count() < wanted:
            self.get_logger().warn(f'starting with {self.state_pub.get_subscription_count()} of '
                                   f'{wanted} subscribers after {self.p["wait_timeout_s"]} s')
        time.sleep(self.p['start_delay_s'])

    def play_once(self) -> None:
        """Publish the recording once at its own pace."""
        rate = self.p['rate']
        t0_rec: float | None = None
        t0_wall = time.monotonic()
        for t_rec, kind, msg in self.items():
            if not rclpy.ok():
                return
            if t0_rec is None:
                t0_rec = t_rec
            if rate > 0:
                delay = t0_wall + (t_rec - t0_rec) / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pub = self.state_pub if kind == 'state' else self.truth_pub
            if not publish_waiting(pub, msg):
                return
            if self.clock_pub is not None and not publish_waiting(
                    self.clock_pub, Clock(clock=conv.s_to_time(t_rec))):
                return
            self.published += 1

    def play(self) -> None:
        """Wait for subscribers, play (looping if asked), and flush."""
        self.wait_for_subscribers()
        self.get_logger().info(f'replaying {self.path} at rate {self.p["rate"]:g}')
        while rclpy.ok():
            self.play_once()
            if not self.p['loop']:
                break
        if not rclpy.ok():   # stopped by a signal: nothing left to flush to
            return
        if not all(flush(pub) for pub in (self.state_pub, self.truth_pub)):
            return
        self.get_logger().info(f'end of {self.path}: {self.published} messages published')


def main(args: list[str] | None = None) -> int:
    """Console script `sensor_replay`: exits 0 at the end of the file, 1 on a bad file."""
    rclpy.init(args=node_arguments('sensor_replay', __doc__, PARAMS, args))
    logger = rclpy.logging.get_logger('sensor_replay')
    node = None
    executor = SingleThreadedExecutor()
    spinner: threading.Thread | None = None
    code = 0
    try:
        node = SensorReplay()
        executor.add_node(node)
        # Spin in the background (parameter services, graph events) while the main thread plays.
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        node.play()
    except (ConfigError, RecordingError, InputCheckError, ReplayStalled) as err:
        logger.fatal(f'cannot replay: {err}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=2.0)
        if spinner is not None:
            spinner.join(timeout=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
