"""`recorder` node (also `bhm-record`): writes every topic of a run to an MCAP rosbag2.

Topics are discovered as they appear (or named with `topics`) and subscribed raw, with the
reliability of their publishers, so the serialized messages are written byte for byte. Message
definitions come from the rosbags Jazzy typestore plus the bhm_msgs `.msg` files, so the bag
opens in Foxglove and replays through `sensor_replay`. The bag is closed cleanly (a valid MCAP
with its summary) on SIGINT or SIGTERM.

Its metadata is rosbag2's for Jazzy (format version 9, `ros_distro: jazzy`), with the QoS
profiles each topic's publishers offered when it was subscribed (`offered_qos_profiles`), which
`ros2 bag play` offers again on replay.

A recorder killed outright (SIGKILL, a crash) cannot close it: to lose little, the pending chunk
is written out and flushed to the operating system after every `flush_period_s` of messages
(and on a timer when the topics fall quiet), so at most that much is lost. The tools read such
a bag from its MCAP records (`bhm_nodes.recordings.bags`).
"""
from __future__ import annotations

import dataclasses
import importlib
import signal
import threading
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
import yaml

from bhm_nodes.recordings.recording import RecordingError, typestore
from bhm_nodes.ros.common import (EXECUTOR_PARAM, ConfigError, Param, check_executor, declare,
                                  make_executor, node_arguments)

PARAMS = (
    Param('output', '', 'bag directory to create (must not exist yet)'),
    Param('topics', [''], "topics to record; [''] = every topic that appears"),
    Param('exclude', ['/rosout', '/parameter_events'], 'topics never recorded'),
    Param('discovery_period_s', 0.2, 'how often to look for new topics, s (wall time)',
          0.01, 60.0),
    Param('flush_period_s', 1.0, 'the bag is flushed after this much time of messages, s: what '
          'a killed recorder loses at most', 0.05, 60.0),
    # The C++ EventsExecutor takes about half the CPU per message of the Python one: a recorder
    # of several batteries at hundreds of hertz keeps up on a loaded two-core computer with it.
    dataclasses.replace(EXECUTOR_PARAM, default='events'),
)


ROS_DISTRO = 'jazzy'


def _qos_time(duration: Any) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


def offered_qos(profile: QoSProfile) -> Qos:
    """A publisher's QoS profile (as discovery reports it) in rosbags' terms, for the bag's
    `offered_qos_profiles`."""
    return Qos(
        history=QosHistory(int(profile.history)), depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _with_ros_distro(text: str) -> str:
    """Bag metadata (YAML, whole or the bag-file information alone) with `ros_distro` Jazzy."""
    document = yaml.safe_load(text)
    info = document.get('rosbag2_bagfile_information', document)
    info['ros_distro'] = ROS_DISTRO
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=False)


class JazzyWriter(Writer):
    """rosbags' rosbag2 writer, with the metadata saying the distribution it was recorded on
    (rosbags writes `ros_distro: rosbags`), in metadata.yaml and in the MCAP's own copy."""

    def close(self) -> None:
        storage = self.storage
        if storage is not None:
            close_storage = storage.close

            def close_with_distro(version: int, metadata: str) -> None:
                close_storage(version, _with_ros_distro(metadata).strip())

            storage.close = close_with_distro   # type: ignore[method-assign]
        super().close()
        self.metapath.write_text(_with_ros_distro(self.metapath.read_text('utf-8')), 'utf-8')


def _message_class(ros_type: str) -> Any:
    package, kind, name = ros_type.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


class Recorder(Node):
    """Subscribes to topics as they appear and writes their raw messages to a bag."""

    def __init__(self) -> None:
        super().__init__('recorder')
        p = declare(self, PARAMS)
        self.executor_kind = check_executor(p['executor'])
        if not p['output']:
            raise ConfigError("parameter 'output' is required (a bag directory to create)")
        self.output = Path(p['output'])
        if self.output.exists():
            msg = f"parameter 'output': {str(self.output)!r} exists already (bags are not overwritten)"
            raise ConfigError(msg)
        self.wanted = {t for t in p['topics'] if t}
        self.exclude = set(p['exclude'])
        self.store = typestore()
        self.writer = open_bag(self.output)
        self.connections: dict[str, Any] = {}
        self.ignored: set[str] = set()
        self.count = 0
        self.flush_period_ns = int(p['flush_period_s'] * 1e9)
        self.unflushed_since_ns: int | None = None   # log time of the first unflushed message
        self.create_timer(p['discovery_period_s'], self.discover)
        self.create_timer(min(0.5, p['flush_period_s']), self._flush_when_quiet)
        self.discover()
        self.get_logger().info(f'recording to {self.output}')

    def discover(self) -> None:
        """Subscribe to every new topic worth recording that has a publisher."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self.connections or topic in self.ignored or topic in self.exclude:
                continue
            if self.wanted and topic not in self.wanted:
                continue
            ros_type = types[0]
            rosbags_type = ros_type if '/msg/' in ros_type else ros_type.replace('/', '/msg/', 1)
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                # Only subscribers so far: wait for a publisher, whose QoS the subscription
                # must match and the bag records.
                continue
            try:
                cls = _message_class(ros_type)
                conn = self.writer.add_connection(
                    topic, rosbags_type, typestore=self.store,
                    offered_qos_profiles=[offered_qos(i.qos_profile) for i in infos])
            except Exception as err:  # unknown type: say so once, record the rest
                self.ignored.add(topic)
                self.get_logger().warn(f'not recording {topic} ({ros_type}): {err}')
                continue
            self.connections[topic] = conn
            self.create_subscription(cls, topic, self._writer_for(topic),
                                     self._qos_for(infos), raw=True)

    @staticmethod
    def _qos_for(infos: list[Any]) -> QoSProfile:
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        # Reliable topics are kept whole on this side (KEEP_ALL; the depth then does not apply):
        # a recorder that falls behind loses nothing of a KEEP_ALL publisher (sensor_replay),
        # which it slows down instead (DDS flow control); a KEEP_LAST publisher drops its oldest
        # unacknowledged samples past its depth. Best effort cannot be lossless.
        return QoSProfile(
            history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST, depth=2000,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _writer_for(self, topic: str) -> Any:
        conn = self.connections[topic]

        def write(raw: bytes) -> None:
            now_ns = time.time_ns()
            self.writer.write(conn, now_ns, raw)
            self.count += 1
            if self.unflushed_since_ns is None:
                self.unflushed_since_ns = now_ns
            elif now_ns - self.unflushed_since_ns >= self.flush_period_ns:
                self.flush()
        return write

    def flush(self) -> None:
        """Write the pending chunk and hand the file to the operating system: what a killed
        recorder leaves is then readable up to here."""
        storage = self.writer.storage if self.writer is not None else None
        if storage is None or self.unflushed_since_ns is None:
            return
        # rosbags' MCAP writer (pinned in requirements) keeps the chunk in memory until 1 MiB
        # (and then closes it itself, without flushing the file).
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self.unflushed_since_ns = None

    def _flush_when_quiet(self) -> None:
        since = self.unflushed_since_ns
        if since is not None and time.time_ns() - since >= self.flush_period_ns:
            self.flush()

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            self.get_logger().info(f'closed {self.output}: {self.count} messages on '
                                   f'{len(self.connections)} topics')

    def destroy_node(self) -> None:
        """Close the bag before the node goes."""
        self.close()
        super().destroy_node()


def open_bag(output: Path) -> Writer:
    """Create the bag directory `output` and open its MCAP writer; a `ConfigError` in one line
    when the file system refuses (a parent that is a file, no permission, a full disk)."""
    blocking = next((a for a in output.parents if a.exists() and not a.is_dir()), None)
    if blocking is not None:
        msg = (f"parameter 'output': cannot create the bag {str(output)!r}: {str(blocking)!r} "
               'is a file, not a directory')
        raise ConfigError(msg)
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        writer = JazzyWriter(output, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
    except (OSError, WriterError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        where = getattr(err, 'filename', None)
        at = f' ({where})' if where and str(where) != str(output) else ''
        msg = f"parameter 'output': cannot create the bag {str(output)!r}: {reason}{at}"
        raise ConfigError(msg) from err
    return writer


def main(args: list[str] | None = None) -> int:
    """Console scripts `recorder` and `bhm-record`.

    SIGINT and SIGTERM stop the recording; messages already on their way are still taken and
    written (until the topics are quiet for 0.3 s, at most 3 s) before the bag is closed.
    """
    rclpy.init(args=node_arguments('recorder', __doc__, PARAMS, args),
               signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    logger = rclpy.logging.get_logger('recorder')
    node: Recorder | None = None
    executor: Executor | None = None
    code = 0
    try:
        node = Recorder()
        executor = make_executor(node.executor_kind)
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        quiet_since = time.monotonic()
        deadline = quiet_since + 3.0
        while time.monotonic() < deadline and time.monotonic() - quiet_since < 0.3:
            before = node.count
            executor.spin_once(timeout_sec=0.05)
            if node.count != before:
                quiet_since = time.monotonic()
    except (ConfigError, RecordingError) as err:
        logger.fatal(f'cannot record: {err}')
        code = 1
    except OSError as err:   # the disk filled up or went away under the bag
        logger.fatal(f'cannot write the bag: {err}')
        code = 1
    finally:
        if executor is not None:   # detach the node before its entities go
            executor.shutdown()
        if node is not None:
            try:
                node.destroy_node()
            except OSError as err:
                logger.fatal(f'cannot close the bag: {err}')
                code = 1
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
