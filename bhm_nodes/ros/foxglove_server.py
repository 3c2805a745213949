"""`foxglove_server` node: the ROS graph's topics as a Foxglove WebSocket server (foxglove-sdk).

Foxglove (the app, or its web version) connects to `ws://<host>:<port>` ("Foxglove WebSocket"
data source) and gets every topic the node sees, or those named in `topics`, as ROS 2 channels:
message encoding `cdr`, schema encoding `ros2msg`, the schema the message definition with its
dependencies (from the rosbags Jazzy typestore plus the bhm_msgs `.msg` files, as the recorder
embeds them in bags). Topics are subscribed raw, with the reliability and durability of their
publishers, and the serialized messages go out byte for byte: Foxglove decodes
`bhm_msgs/msg/SocEstimate` and the others itself, and nothing is deserialized here. Each message
is stamped with the node's clock (the `/clock` time under `use_sim_time`). A message is only
forwarded while a client subscribes its channel.

For a radio link, point `topics` at the decimated `bhm/ground/...` outputs of `ground_relay`.
"""
from __future__ import annotations

import importlib
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bhm_nodes.recordings.recording import typestore
from bhm_nodes.ros.common import (ConfigError, Param, Throttle, declare, node_arguments,
                                  run_node)

PARAMS = (
    Param('host', '0.0.0.0', 'address to listen on (0.0.0.0 = every interface, so that a '
          'ground station can connect; 127.0.0.1 = this computer only)'),
    Param('port', 8765, 'TCP port (0 = any free port, logged at start-up)', 0, 65535),
    Param('topics', [''], "topics to serve (relative names resolve in the node's namespace); "
          "[''] = every topic that appears"),
    Param('exclude', ['/rosout', '/parameter_events'], 'topics never served'),
    Param('discovery_period_s', 1.0, 'how often to look for new topics, s (wall time)',
          0.05, 60.0),
    Param('name', 'bhm_nodes', 'server name shown by Foxglove'),
)


def _foxglove() -> Any:
    """The foxglove-sdk module, or ConfigError naming the package to install."""
    try:
        return importlib.import_module('foxglove')
    except ImportError as err:
        msg = ('the Python package foxglove-sdk is not installed (pip install foxglove-sdk; '
               'requirements/base.in pins it)')
        raise ConfigError(msg) from err


def _message_class(ros_type: str) -> Any:
    package, kind, name = ros_type.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


class FoxgloveServer(Node):
    """Serves discovered topics as Foxglove ROS 2 channels; thin: raw bytes in, raw bytes out."""

    def __init__(self) -> None:
        super().__init__('foxglove_server')
        p = declare(self, PARAMS)
        self.fox = _foxglove()
        self.wanted = {self.resolve_topic_name(t) for t in p['topics'] if t}
        self.exclude = set(p['exclude'])
        self.store = typestore()
        self.channels: dict[str, Any] = {}
        self.ignored: set[str] = set()
        self.forwarded = 0
        self.log_throttle = Throttle(5.0)
        try:
            self.server = self.fox.start_server(name=p['name'], host=p['host'], port=p['port'])
        except Exception as err:   # the SDK raises its own error type for a busy port
            msg = f"cannot listen on {p['host']}:{p['port']}: {err}"
            raise ConfigError(msg) from err
        self.create_timer(p['discovery_period_s'], self.discover)
        self.discover()
        self.get_logger().info(f"serving Foxglove on ws://{p['host']}:{self.server.port}")

    def discover(self) -> None:
        """Advertise a channel and subscribe raw for every new topic worth serving."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self.channels or topic in self.ignored or topic in self.exclude:
                continue
            if self.wanted and topic not in self.wanted:
                continue
            # A topic seen only through its subscribers waits for a publisher: its QoS is
            # what the subscription must match.
            if not self.get_publishers_info_by_topic(topic):
                continue
            ros_type = types[0]
            try:
                cls = _message_class(ros_type)
                definition, _ = self.store.generate_msgdef(ros_type, ros_version=2)
            except Exception as err:  # a type without a definition here: say so once
                self.ignored.add(topic)
                self.get_logger().warn(f'not serving {topic} ({ros_type}): {err}')
                continue
            schema = self.fox.Schema(name=ros_type, encoding='ros2msg',
                                     data=definition.encode())
            channel = self.fox.Channel(topic, schema=schema, message_encoding='cdr')
            self.channels[topic] = channel
            self.create_subscription(cls, topic, self._forwarder(channel),
                                     self._qos_for(topic), raw=True)

    def _qos_for(self, topic: str) -> QoSProfile:
        """Reliable and transient local only when every publisher is (else nothing matches)."""
        infos = self.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=100,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _forwarder(self, channel: Any) -> Any:
        def forward(raw: bytes) -> None:
            if not channel.has_sinks():
                return
            try:
                channel.log(raw, log_time=self.get_clock().now().nanoseconds)
                self.forwarded += 1
            except Exception as err:  # a client gone mid-send must not stop the others
                if self.log_throttle.ready():
                    self.get_logger().warn(f'{channel.topic()}: not sent: {err}')
        return forward

    def destroy_node(self) -> None:
        """Close the clients' connections before the node goes."""
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script `foxglove_server`."""
    return run_node('foxglove_server', FoxgloveServer, node_arguments('foxglove_server', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
