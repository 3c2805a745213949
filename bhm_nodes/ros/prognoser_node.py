"""`prognoser` node: EOD and RUL prediction of one battery from its SOC estimates.

Subscribes `bhm/soc` (bhm_msgs/SocEstimate); publishes `bhm/eod` (bhm_msgs/EodPrediction), one
message per configured method every `period_s` of stamp time, and `/diagnostics`. All the work
is `bhm_nodes.prognosis.Prognoser`, as in the offline tools.

`sample_path` says how the estimates come in: `rcl` (the default), the C extension's
`EstimateLoop` on this node's rcl handle, which takes each SocEstimate in C on a thread of its
own and passes its fields to `on_estimate` (an estimator at 400 Hz costs this node about a
tenth of a core, against 41 % through rclpy); `rclpy`, an rclpy subscription (`on_soc`).
Both run the same `process` on every estimate.

The node lowers its own scheduling priority (`nice`, 10 by default): its predictions come in
bursts, and on a companion computer with few cores they must not delay the estimators, the flight
stack or the sensor drivers (measured: four prognosers at niceness 0 raise the estimators' p99
latency at 400 Hz to 4.2-4.8 ms on two cores, against 0.9-2.3 ms at niceness 10).
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from bhm_nodes.core.alerts import Level
from bhm_nodes.core.flight_plan import load_flight_plan
from bhm_nodes.prognosis import METHOD_NAMES, EodDistribution, Prognoser, PrognoserConfig
from bhm_nodes.core.tracker import STATUS_ERROR, STATUS_OK, STATUS_WARN, SocEstimate
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import (ConfigError, INTERNAL_QOS, NICE_PARAM, OUTPUT_QOS,
                                  SAMPLE_PATH_PARAM, WARNING_PARAMS, Param, SinceLastReport,
                                  Throttle, battery_from_param, check_sample_path, declare,
                                  load_sample_loop, node_arguments, qos_numbers, raise_niceness,
                                  run_node, warnings_from_params)

PARAMS = (
    Param('battery_file', '', "battery YAML file; '' = the packaged battery_paper000_6s.yaml"),
    Param('methods', ['unscented', 'voltage_sim_mean_power', 'soc_slope_ema'],
          f'prediction methods, some of {", ".join(METHOD_NAMES)}; the first drives warnings'),
    Param('period_s', 10.0, 'time between predictions, s of message stamps', 0.05, 3600.0),
    Param('horizon_s', 3600.0, 'how far ahead to simulate, s', 1.0, 86400.0),
    Param('sim_dt_s', 1.0, 'step of the forward simulation, s', 0.01, 60.0),
    Param('load_window_s', 100.0, 'window of the mean-power load forecast, s', 1.0, 3600.0),
    Param('ema_tau_s', 30.0, 'time constant of the SOC-slope moving average, s', 0.1, 3600.0),
    Param('flight_plan', '', "flight-plan YAML file; '' = forecast from the recent load"),
    Param('plan_start_stamp_s', -1.0, "stamp of the plan's t = 0 (s); -1 = the first estimate",
          -1.0, 1e10),
    Param('load_uncertainty', 0.3, 'u of the load multiplier U(1-u, 1+u) without a plan',
          0.0, 0.95),
    Param('max_dt_s', 10.0, 'longest adaptive step of the unscented / Monte Carlo simulation, s',
          0.01, 600.0),
    Param('mc_samples', 200, 'samples of the monte_carlo method', 2, 100000),
    Param('v_eod_v', -1.0, 'voltage cut-off (V, pack); -1 = the battery file\'s', -1.0, 1000.0),
    Param('soc_floor', -1.0, 'SOC floor (fraction); -1 = the battery file\'s', -1.0, 0.99),
    Param('battery_id', '', "battery id for frame_id and diagnostics; '' = the namespace"),
    Param('diagnostics_period_s', 1.0, 'period of /diagnostics (s, wall time)', 0.05, 60.0),
    *WARNING_PARAMS,
    SAMPLE_PATH_PARAM,
    NICE_PARAM,
)


class PrognoserNode(Node):
    """Thin adapter: SocEstimate -> Prognoser -> EodPrediction, diagnostics."""

    def __init__(self) -> None:
        super().__init__('prognoser')
        p = declare(self, PARAMS)
        check_sample_path(p['sample_path'])
        self.nice, problem = raise_niceness(p['nice'])
        if problem:
            self.get_logger().warn(f'niceness {p["nice"]} not set everywhere: {problem}')
        self.battery = battery_from_param(p['battery_file'])
        plan = load_flight_plan(p['flight_plan']) if p['flight_plan'] else None
        try:
            self.config = PrognoserConfig(
                flight_plan=plan,
                plan_start_s=None if p['plan_start_stamp_s'] < 0 else p['plan_start_stamp_s'],
                load_uncertainty=p['load_uncertainty'], max_dt_s=p['max_dt_s'],
                mc_samples=p['mc_samples'],
                methods=tuple(p['methods']), period_s=p['period_s'], horizon_s=p['horizon_s'],
                sim_dt_s=p['sim_dt_s'], load_window_s=p['load_window_s'],
                ema_tau_s=p['ema_tau_s'],
                v_eod_v=None if p['v_eod_v'] < 0 else p['v_eod_v'],
                soc_floor=None if p['soc_floor'] < 0 else p['soc_floor'])
        except ValueError as err:
            raise ConfigError(str(err)) from err
        self.warnings = warnings_from_params(p)
        self.prognoser = Prognoser(self.battery, self.config)
        self.battery_id = p['battery_id'] or self.get_namespace().strip('/') or 'battery'
        self.eod_pub = self.create_publisher(EodPredictionMsg, 'bhm/eod', OUTPUT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', INTERNAL_QOS)
        self.create_timer(p['diagnostics_period_s'], self.publish_diagnostics)
        self.error_throttle = Throttle(5.0)
        self.n_predictions = 0
        self.skipped_since_report = SinceLastReport()
        self.last_error = ''
        self.last: EodDistribution | None = None
        self.last_wall = math.nan
        # Last: estimates may arrive (on another thread, for rcl) as soon as this is made.
        self.estimate_loop: Any = None
        extension = load_sample_loop(self) if p['sample_path'] == 'rcl' else None
        if extension is not None:
            self.estimate_loop = extension.EstimateLoop(
                self.handle.pointer, self.on_estimate, 'bhm/soc', qos_numbers(INTERNAL_QOS))
            self.estimate_loop.start()
        else:
            self.create_subscription(SocEstimateMsg, 'bhm/soc', self.on_soc, INTERNAL_QOS)
        self.get_logger().info(
            f'battery {self.battery.name!r}: methods {", ".join(self.config.methods)}, every '
            f'{self.config.period_s:g} s, cut-off {self.prognoser.v_eod_v:g} V, SOC floor '
            f'{self.prognoser.soc_floor:g}, future load '
            f'{"plan " + repr(plan.name) if plan else "from the recent mean power"}')

    def destroy_node(self) -> None:
        """Stop the C intake (its subscription lives on this node's handle), then the node."""
        if self.estimate_loop is not None:
            self.estimate_loop.close()
            self.estimate_loop = None
        super().destroy_node()

    def on_soc(self, msg: SocEstimateMsg) -> None:
        """sample_path rclpy: one estimate message in."""
        self.process(conv.soc_estimate_from_msg, msg)

    def on_estimate(self, *fields: Any) -> None:
        """sample_path rcl: the fields of one SocEstimate in (see `_sample_loop.EstimateLoop`)."""
        self.process(conv.soc_estimate_from_numbers, *fields)

    def process(self, convert: Callable[..., SocEstimate], *message: Any) -> None:
        """One estimate in (`convert(*message)`), the predictions due at its stamp out: both
        sample paths."""
        try:
            estimate = convert(*message)
            self.warnings.update_soc(estimate.soc)
            predictions = self.prognoser.update(estimate)
            for pred in predictions:   # the first method's RUL drives the warning
                if pred.method == self.config.methods[0]:
                    self.warnings.update_rul(pred.rul_mean_s, pred.eod_lower_s - pred.t_s)
                    self.last, self.last_wall = pred, time.monotonic()
            for pred in predictions:   # every message of this update carries the same level
                self.eod_pub.publish(conv.eod_prediction_msg(
                    pred, frame_id=self.battery_id, v_eod_v=self.prognoser.v_eod_v,
                    soc_floor=self.prognoser.soc_floor, warning=self.warnings.level,
                    warning_message=self.warnings.message))
                self.n_predictions += 1
        except Exception as err:  # a callback must never kill the spin loop or intake thread
            self.last_error = f'{type(err).__name__}: {err}'
            if self.error_throttle.ready():
                self.get_logger().error(f'estimate dropped after an error: {self.last_error}')

    def publish_diagnostics(self) -> None:
        """One status for this battery: RUL level and whether predictions flow."""
        status, message = STATUS_OK, 'ok'
        skipped = self.prognoser.periods_skipped
        values = {'predictions': str(self.n_predictions), 'last_error': self.last_error,
                  'nice': str(self.nice), 'periods_skipped': str(skipped)}
        newly_skipped = self.skipped_since_report(skipped)
        if newly_skipped:
            # A WARN the RUL levels below replace: those matter more to the pilot.
            status, message = STATUS_WARN, (
                f'{newly_skipped} prediction periods skipped since the last report: no '
                'estimate reached this node in them (a gap, or a starved node)')
        if self.last is None:
            status, message = STATUS_WARN, 'no prediction yet'
        else:
            values.update(method=self.last.method, rul_s=f'{self.last.rul_mean_s:.1f}',
                          eod_s=f'{self.last.eod_mean_s:.1f}', criterion=self.last.criterion,
                          rul_lower_s=f'{self.last.eod_lower_s - self.last.t_s:.1f}',
                          rul_level=self.warnings.rul_level.label,
                          warning_level=self.warnings.level.label)
            if self.warnings.level == Level.CRITICAL:
                status, message = STATUS_ERROR, self.warnings.message
            elif self.warnings.level == Level.WARN:
                status, message = STATUS_WARN, self.warnings.message
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [conv.diagnostic_status(
            name=f'bhm/{self.battery_id}/prognoser', hardware_id=self.battery_id, status=status,
            message=message, values=values)]
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Console script `prognoser`."""
    return run_node('prognoser', PrognoserNode,
                    node_arguments('prognoser', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
