"""`aircraft_summary` node: the smallest RUL across an aircraft's batteries, on its own topic.

Subscribes `<battery>/bhm/eod` for each namespace in `batteries`; publishes `bhm/aircraft/eod`
(bhm_msgs/EodPrediction: frame_id = the limiting battery, RUL and bounds of the earliest EOD, the
worst warning) on every update, and one `/diagnostics` status for the aircraft.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_nodes.core.aircraft import AircraftSummary, BatteryPrediction
from bhm_nodes.core.tracker import STATUS_ERROR, STATUS_OK, STATUS_WARN
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import (ConfigError, INTERNAL_QOS, OUTPUT_QOS, Param, Throttle,
                                  declare, node_arguments, run_node)

PARAMS = (
    Param('batteries', ['/b1'], 'namespaces of the batteries, e.g. [/b1, /b2]'),
    Param('method', '', "prediction method to summarize; '' = the first one each battery sends"),
    Param('stale_after_s', 30.0, 'a battery silent this long (stamp time) is reported stale, s',
          0.1, 3600.0),
    Param('silence_timeout_s', 60.0, 'no prediction from any battery for this long (wall time, '
          's) makes the diagnostics ERROR', 0.1, 3600.0),
    Param('diagnostics_period_s', 1.0, 'period of /diagnostics (s, wall time)', 0.05, 60.0),
)


class AircraftSummaryNode(Node):
    """Thin adapter: EodPrediction per battery -> AircraftSummary -> EodPrediction, diagnostics."""

    def __init__(self) -> None:
        super().__init__('aircraft_summary')
        p = declare(self, PARAMS)
        ids = tuple(b.strip('/') for b in p['batteries'] if b.strip('/'))
        try:
            self.summary = AircraftSummary(ids, stale_after_s=p['stale_after_s'])
        except ValueError as err:
            raise ConfigError(f"parameter 'batteries': {err}") from err
        self.method = p['method']
        self.silence_timeout_s = p['silence_timeout_s']
        self.last_wall = math.nan   # monotonic time of the last prediction received
        self.pub = self.create_publisher(EodPredictionMsg, 'bhm/aircraft/eod', OUTPUT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', INTERNAL_QOS)
        for battery in ids:
            self.create_subscription(EodPredictionMsg, f'/{battery}/bhm/eod',
                                     lambda msg, b=battery: self.on_eod(b, msg), INTERNAL_QOS)
        self.create_timer(p['diagnostics_period_s'], self.publish_diagnostics)
        self.error_throttle = Throttle(5.0)
        self.last_msg: EodPredictionMsg | None = None
        self.get_logger().info(f'summarizing batteries {", ".join(ids)}')

    def on_eod(self, battery: str, msg: EodPredictionMsg) -> None:
        """One battery's prediction in; the aircraft's summary out."""
        try:
            self.last_wall = time.monotonic()
            if not self.method:
                self.method = msg.method
            if msg.method != self.method:
                return
            status = self.summary.update(BatteryPrediction(
                battery_id=battery, t_s=conv.time_to_s(msg.header.stamp),
                rul_mean_s=msg.rul_mean_s, rul_lower_s=msg.rul_lower_s,
                rul_upper_s=msg.rul_upper_s, warning=msg.warning))
            if status is None:
                return
            out = EodPredictionMsg()
            out.header.stamp = conv.s_to_time(status.t_s)
            out.header.frame_id = status.limiting_battery
            out.method = f'aircraft_min({self.method})'
            out.criterion = msg.criterion if status.limiting_battery == battery else ''
            out.rul_mean_s = out.rul_median_s = status.rul_mean_s
            out.rul_lower_s, out.rul_upper_s = status.rul_lower_s, status.rul_upper_s
            out.eod_mean_s = out.eod_median_s = status.t_s + status.rul_mean_s
            out.eod_lower_s = status.t_s + status.rul_lower_s
            out.eod_upper_s = status.t_s + status.rul_upper_s
            out.bounds_probability = msg.bounds_probability
            out.horizon_reached = math.isfinite(status.rul_mean_s)
            out.warning = status.warning
            out.warning_message = (f'stale: {", ".join(status.stale)}' if status.stale else '')
            self.pub.publish(out)
            self.last_msg = out
        except Exception as err:  # a callback must never kill the spin loop
            if self.error_throttle.ready():
                self.get_logger().error(f'prediction dropped after an error: {err}')

    def publish_diagnostics(self) -> None:
        """The aircraft's status: limiting battery, RUL, stale batteries, silence (stale
        batteries are told by stamps, relative to the newest: when all fall silent, wall time
        tells it)."""
        status = self.summary.status()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        if status is None:
            level, message, values = STATUS_WARN, 'no prediction yet', {}
        else:
            level = (STATUS_ERROR if status.warning >= 2
                     else STATUS_WARN if status.warning or status.stale else STATUS_OK)
            message = (f'limited by {status.limiting_battery}: RUL {status.rul_mean_s:.0f} s'
                       + (f'; stale: {", ".join(status.stale)}' if status.stale else ''))
            values = {'limiting_battery': status.limiting_battery,
                      'rul_s': f'{status.rul_mean_s:.1f}', 'stale': ','.join(status.stale)}
            age = time.monotonic() - self.last_wall
            values['message_age_s'] = f'{age:.2f}'
            if age > self.silence_timeout_s:
                level, message = STATUS_ERROR, (f'no prediction from any battery for {age:.1f} s '
                                                f'(last: {message})')
        array.status = [conv.diagnostic_status(name='bhm/aircraft', hardware_id='aircraft',
                                               status=level, message=message, values=values)]
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Console script `aircraft_summary`."""
    return run_node('aircraft_summary', AircraftSummaryNode,
                    node_arguments('aircraft_summary', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
