"""The prognoser node's diagnostics say when prediction periods passed with no estimate."""
from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np
import pytest
import rclpy

from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.tracker import SocEstimate
from bhm_nodes.config.share import packaged_battery_file


class Published:
    """Stands in for the node's /diagnostics publisher: keeps what it is given."""

    def __init__(self) -> None:
        self.messages: list[Any] = []

    def publish(self, msg: Any) -> None:
        self.messages.append(msg)


@pytest.fixture
def prognoser(private_ros: None) -> Iterator[Any]:
    from bhm_nodes.ros.prognoser_node import PrognoserNode

    rclpy.init(args=['test', '--ros-args', '-p', 'period_s:=10.0', '-p',
                     'methods:=[soc_slope_ema]', '-p', 'sample_path:=rclpy', '-p', 'nice:=0'])
    try:
        node = PrognoserNode()
        node.diag_pub = Published()
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()


MODEL = load_battery(packaged_battery_file()).model


def estimate(t_s: float, soc: float) -> SocEstimate:
    x = MODEL.initial_state(soc)
    return SocEstimate(t_s=t_s, soc=soc, soc_std=0.01, state=x, covariance=np.diag([1e-4, 1e-4]),
                       voltage_v=float(MODEL.voltage(x, 12.0)), current_a=12.0,
                       voltage_pred_v=math.nan, innovation_v=0.0, innovation_std_v=0.0)


def report(node: Any) -> tuple[bytes, str, dict[str, str]]:
    node.publish_diagnostics()
    status = node.diag_pub.messages[-1].status[0]
    return status.level, status.message, {kv.key: kv.value for kv in status.values}


def feed(node: Any, stamps: range) -> None:
    for t in stamps:   # 12 A from 6 Ah: 1/1800 of the charge a second
        node.process(lambda e: e, estimate(1000.0 + t, 0.9 - t / 1800.0))


def test_skipped_periods_are_a_warning_once_then_counted(prognoser: Any) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    feed(prognoser, range(16))                       # a prediction at 1010 s
    level, message, values = report(prognoser)
    assert level == DiagnosticStatus.OK and values['periods_skipped'] == '0', message
    feed(prognoser, range(52, 80))                   # nothing due at 1020, 1030, 1040 s came
    level, message, values = report(prognoser)
    assert level == DiagnosticStatus.WARN and values['periods_skipped'] == '3'
    assert message.startswith('3 prediction periods skipped since the last report'), message
    level, message, values = report(prognoser)       # none since: OK again, the count stays
    assert level == DiagnosticStatus.OK and values['periods_skipped'] == '3', message
    assert values['predictions'] == '4'              # 1010, 1052, 1060, 1070 s
