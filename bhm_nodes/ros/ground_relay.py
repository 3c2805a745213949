"""`ground_relay` node: the battery's outputs at about 1 Hz, for a ground station over a radio.

Subscribes the outputs named in `topics` (relative names, so one relay per battery namespace)
and republishes them, unchanged, under `bhm/ground/...` (`bhm/soc` -> `bhm/ground/soc`): one
message per `period_s` of stamp time per topic (per topic and method for `bhm/eod`), and at once
every message whose warning level changed (`SocEstimate.status`, `EodPrediction.warning`,
`BatteryState.power_supply_health`); `methods` keeps only the predictions of those methods. A
ground station that subscribes only `bhm/ground/...` (Foxglove through `foxglove_server`,
`ros2 topic echo`) then pulls under a kilobyte a second over the link instead of every
sample. Same message types: nothing to rebuild.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

from rclpy.node import Node
from sensor_msgs.msg import BatteryState

from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from bhm_nodes.ground_station.decimation import Decimator
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import (ConfigError, INTERNAL_QOS, OUTPUT_QOS, Param, declare,
                                  node_arguments, run_node)

GROUND_PREFIX = 'bhm/ground'


class Stream(NamedTuple):
    """A relayed output: its type, its warning level, and what splits it into streams."""

    msg_type: Any
    level: Callable[[Any], int]
    method: Callable[[Any], str]     # the prediction method ('' for an estimate)


STREAMS = {
    'bhm/soc': Stream(SocEstimateMsg, lambda m: int(m.status), lambda m: ''),
    'bhm/eod': Stream(EodPredictionMsg, lambda m: int(m.warning), lambda m: str(m.method)),
    'bhm/battery_state': Stream(BatteryState, lambda m: int(m.power_supply_health),
                                lambda m: ''),
    'bhm/aircraft/eod': Stream(EodPredictionMsg, lambda m: int(m.warning),
                               lambda m: str(m.method)),
}

PARAMS = (
    Param('period_s', 1.0, 'least stamp time between two relayed messages of a stream, s '
          '(0.0 = every message); a change of warning level is relayed at once', 0.0, 3600.0),
    Param('topics', ['bhm/soc', 'bhm/eod', 'bhm/battery_state'],
          f'outputs to relay, of {", ".join(STREAMS)}; each goes out as {GROUND_PREFIX}/...'),
    Param('methods', [''], "prediction methods relayed (e.g. [unscented], the one that drives "
          "the warnings, for a plot tool that cannot filter by method); [''] = every method"),
)


def ground_topic(topic: str) -> str:
    """The relayed name of an output: `bhm/soc` -> `bhm/ground/soc`."""
    return f'{GROUND_PREFIX}/{topic.removeprefix("bhm/")}'


class GroundRelay(Node):
    """Thin adapter: output message -> Decimator -> the same message on bhm/ground/..."""

    def __init__(self) -> None:
        super().__init__('ground_relay')
        p = declare(self, PARAMS)
        unknown = [t for t in p['topics'] if t not in STREAMS]
        if unknown or not p['topics']:
            msg = f"parameter 'topics' must name some of {list(STREAMS)}, got {p['topics']}"
            raise ConfigError(msg)
        self.decimator = Decimator(p['period_s'])
        self.methods = {m for m in p['methods'] if m}
        self.relayed = 0
        for topic in dict.fromkeys(p['topics']):
            stream = STREAMS[topic]
            pub = self.create_publisher(stream.msg_type, ground_topic(topic), OUTPUT_QOS)
            self.create_subscription(
                stream.msg_type, topic,
                lambda msg, t=topic, s=stream, out=pub: self.on_message(t, s, out, msg),
                INTERNAL_QOS)
        self.get_logger().info(
            f'relaying {", ".join(p["topics"])} to {GROUND_PREFIX}/... every '
            f'{p["period_s"]} s of stamp time')

    def on_message(self, topic: str, stream: Stream, pub: Any, msg: Any) -> None:
        """Republish `msg` if its stream is due or its warning level changed."""
        method = stream.method(msg)
        if method and self.methods and method not in self.methods:
            return
        if self.decimator.offer((topic, method), conv.time_to_s(msg.header.stamp),
                                stream.level(msg)):
            pub.publish(msg)
            self.relayed += 1


def main(args: list[str] | None = None) -> int:
    """Console script `ground_relay`."""
    return run_node('ground_relay', GroundRelay, node_arguments('ground_relay', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
