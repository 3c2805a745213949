"""A ground-station stand-in: subscribe to SOC estimates and write what arrives as JSON lines.

Run as its own process (e.g. inside another network namespace) by tests/integration:

    python soc_client.py --topic /b1/bhm/soc --output received.jsonl --count 200 --timeout-s 40

Each line is either `{"event": "publishers", "count": n, "t_s": ...}` when the number of matched
publishers changes (so a test can tell "not discovered" from "discovered, nothing sent"), or
`{"event": "soc", "stamp_s": ..., "soc": ..., "bytes": ...}` for an estimate (`bytes`: its CDR
serialization, the least a network link must have carried for it). The QoS is the one of the
estimator's outputs (reliable, transient local) so a late client still gets the last ones. Exits 0
after `--count` estimates, or at `--timeout-s` (exit 0 too: the test judges what was written), or
on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import IO, Any

import rclpy
from bhm_msgs.msg import SocEstimate
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message


class SocClient(Node):
    """Writes every SocEstimate of one topic, and the publisher count, to a JSON-lines file."""

    def __init__(self, topic: str, out: IO[str]) -> None:
        super().__init__('soc_client')
        self.topic = topic
        self.out = out
        self.received = 0
        self.matched = -1
        self.start_s = time.monotonic()
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(SocEstimate, topic, self.on_soc, qos)
        self.create_timer(0.1, self.check_publishers)

    def write(self, record: dict[str, Any]) -> None:
        record['t_s'] = round(time.monotonic() - self.start_s, 3)
        self.out.write(json.dumps(record) + '\n')
        self.out.flush()

    def check_publishers(self) -> None:
        count = self.count_publishers(self.topic)
        if count != self.matched:
            self.matched = count
            self.write({'event': 'publishers', 'count': count})

    def on_soc(self, msg: SocEstimate) -> None:
        self.received += 1
        stamp = msg.header.stamp
        self.write({'event': 'soc', 'stamp_s': stamp.sec + 1e-9 * stamp.nanosec, 'soc': msg.soc,
                    'soc_std': msg.soc_std, 'frame_id': msg.header.frame_id,
                    'estimator': msg.estimator, 'bytes': len(serialize_message(msg))})


def main(argv: list[str] | None = None) -> int:
    """Subscribe until enough estimates arrived, the timeout passed, or a signal came."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--topic', default='/b1/bhm/soc')
    parser.add_argument('--output', type=Path, required=True)
    parser.add_argument('--count', type=int, default=100, help='stop after this many estimates')
    parser.add_argument('--timeout-s', type=float, default=60.0)
    args = parser.parse_args(argv)
    rclpy.init()  # with rclpy's SIGINT/SIGTERM handlers: they end the loop below
    with args.output.open('w', encoding='utf-8') as out:
        node = SocClient(args.topic, out)
        deadline = time.monotonic() + args.timeout_s
        try:
            while rclpy.ok() and node.received < args.count and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
