"""`estimator` node: SOC estimation of one battery from `battery/state`.

Subscribes `battery/state` (sensor_msgs/BatteryState) and `bhm/eod` (the prognoser's warning);
publishes `bhm/soc` (bhm_msgs/SocEstimate), `bhm/battery_state` (the input with `percentage`,
`charge`, `capacity` filled in and `power_supply_health` set from the warning level: the worse of
this node's SOC level and the prognoser's RUL warning) and `/diagnostics`. All the work is
`bhm_nodes.core.tracker.SocTracker`, as in the offline tools.

The samples and their two outputs go through `sample_path`: `rcl` (the default) is the C
extension `bhm_nodes.ros._sample_loop` on this node's rcl handle, which takes each BatteryState
and publishes the outputs in C on a thread of its own; `rclpy` is an rclpy subscription and
publishers (half a millisecond more CPU per sample). On `rcl`, the tracker's C step
(`SocTracker.core`, where the filter has one) takes the ordinary samples without Python, and the
others go to `on_sample`, which runs `process`, as the rclpy subscription does for every sample;
the node keeps the loop told of its SOC level and the prognoser's warning, which the outputs
carry. rclpy keeps the rest (parameters, timers, bhm/eod, diagnostics).

The samples are checked before the filter (`SocTracker`: values finite, voltage and current
within what the battery gives, stamps neither back nor far ahead; the refused ones counted by
kind in the diagnostics), and windows of the stream are checked for what no single sample
shows (`bhm_nodes.core.input_checks.InputWatch`: currents in mA, voltages in mV, stamps in
ms, samples in reverse order, a current sign the voltage contradicts): the diagnostics are
then ERROR with the reason. On `rcl` the watch reads the sample loop's buffer of every sample's
numbers (`recent()`) on a timer of the executor, so that the fast path's samples need no
Python call.

`input_location` selects one battery of a topic that carries several (MAVROS's
`/mavros/battery`, with `location` 'id0', 'id1', ...): only the BatteryStates whose `location`
equals it are samples; the others are counted (`samples_other_location`) and dropped before the
tracker. The C sample path cannot filter, so a non-empty `input_location` takes the rclpy path.

A restarted estimator resumes from its last estimate (`resume`): the node saves it about once a
second to `state_file` (`bhm_nodes.core.saved_estimate`) and on start-up continues from it when
the first sample fits it (same battery and filter, at most `resume_max_gap_s` later).
"""
from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import BatteryState

from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from bhm_nodes.core.alerts import Level, LevelWithHysteresis
from bhm_nodes.core.alerts import Thresholds
from bhm_nodes.core import saved_estimate
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.core.input_checks import InputLimits, InputWatch
from bhm_nodes.core.tracker import (SKIP_KINDS, STATUS_ERROR, STATUS_OK, STATUS_WARN, Sample,
                                    Skipped, SocEstimate, SocTracker, TrackerConfig,
                                    state_from_voltage)
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import (EXECUTOR_PARAM, INTERNAL_QOS, OUTPUT_QOS, SAMPLE_PATH_PARAM,
                                  SENSOR_QOS, SOC_WARNING_PARAMS, ConfigError, Param,
                                  SinceLastReport, Throttle, battery_from_param, check_executor,
                                  check_sample_path, declare, load_sample_loop, qos_numbers,
                                  node_arguments, run_node)

# How often the input watch reads the C sample loop's buffer (s): 200 samples at 400 Hz.
WATCH_PERIOD_S = 0.5
# The diagnostics key counting each kind of skipped sample: skipped_non_finite, ...
SKIP_KEYS = {kind: 'skipped_' + kind.replace(' ', '_').replace('-', '_') for kind in SKIP_KINDS}

PARAMS = (
    Param('battery_file', '', "battery YAML file; '' = the packaged battery_paper000_6s.yaml"),
    Param('estimator', 'ekf', f'estimation method, one of {", ".join(ESTIMATOR_NAMES)}'),
    Param('initial_soc', -1.0, 'SOC at the first sample (fraction); -1 = from the first voltage',
          -1.0, 1.0),
    Param('battery_id', '', "battery id for frame_id and diagnostics; '' = the namespace"),
    Param('max_gap_s', 5.0, 'a gap between samples longer than this is reported (s)', 0.01, 3600.0),
    Param('max_c_rate', 200.0, 'a current above this many times the capacity (A per Ah) is '
          'refused as implausible', 1.0, 100000.0),
    Param('max_jump_s', 600.0, 'a stamp further ahead of the last than this is refused, until '
          'a steady run of such stamps re-anchors the clock (s)', 0.01, 1.0e9),
    Param('relax_s', 300.0, 'after a gap longer than this the estimator restarts from the '
          'voltage (s)', 0.01, 1.0e9),
    Param('silence_timeout_s', 3.0, 'no sample for this long (wall time) is reported (s)',
          0.1, 3600.0),
    Param('diagnostics_period_s', 1.0, 'period of /diagnostics (s, wall time)', 0.05, 60.0),
    *SOC_WARNING_PARAMS,
    EXECUTOR_PARAM,
    SAMPLE_PATH_PARAM,
    Param('input_location', '', "take only the battery/state messages whose location equals "
          "this (one battery of a shared topic, e.g. MAVROS's 'id0'); '' = every message"),
    Param('eod_timeout_s', 60.0, "the prognoser's last warning counts for this long without a "
          'new bhm/eod (s, wall time)', 0.1, 86400.0),
)

# Resuming after a restart: the parameters of the `Resume` section below.
RESUME_PARAMS = (
    Param('resume', True, 'save the last estimate to state_file about once a second and, on '
          'start-up, continue from it when it fits the first sample; false = neither'),
    Param('state_file', '', "file of the saved estimate; '' = "
          '$ROS_HOME/bhm/<namespace>/<node name>.json (ROS_HOME defaults to ~/.ros)'),
    Param('resume_max_gap_s', 60.0, 'the saved estimate is used when the first sample comes at '
          'most this long after it (s, stamps); else the filter starts from the voltage',
          0.0, 86400.0),
)
PARAMS = PARAMS + RESUME_PARAMS   # every parameter the node declares
STATE_SAVE_PERIOD_S = 1.0


class EstimatorNode(Node):
    """Thin adapter: BatteryState -> SocTracker -> SocEstimate, BatteryState, diagnostics."""

    def __init__(self) -> None:
        super().__init__('estimator')
        p = declare(self, PARAMS)
        if p['estimator'] not in ESTIMATOR_NAMES:
            msg = f"parameter 'estimator' must be one of {ESTIMATOR_NAMES}, got {p['estimator']!r}"
            raise ConfigError(msg)
        check_executor(p['executor'])
        check_sample_path(p['sample_path'])
        self.battery = battery_from_param(p['battery_file'])
        initial = None if p['initial_soc'] < 0 else p['initial_soc']
        try:
            self.tracker = SocTracker(self.battery, TrackerConfig(
                estimator=p['estimator'], initial_soc=initial, max_gap_s=p['max_gap_s'],
                max_c_rate=p['max_c_rate'], max_jump_s=p['max_jump_s'], relax_s=p['relax_s']))
        except ValueError as err:
            raise ConfigError(str(err)) from err
        self.input_watch = InputWatch(
            InputLimits.of_battery(self.battery, max_c_rate=p['max_c_rate']),
            sign_fix='the publisher has it flipped: a BatteryState current is negative when '
                     'discharging', max_step_s=p['max_gap_s'])
        self.input_problem = ''
        try:
            self.soc_level = LevelWithHysteresis(Thresholds(
                p['soc_warn'], p['soc_critical'], p['soc_hysteresis']))
        except ValueError as err:
            raise ConfigError(f'SOC thresholds: {err}') from err
        self.battery_id = p['battery_id'] or self.get_namespace().strip('/') or 'battery'
        self.resume = Resume(self, {q.name: p[q.name] for q in RESUME_PARAMS}, p['estimator'])
        self.estimator_name = p['estimator']
        self.silence_timeout_s = p['silence_timeout_s']
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', INTERNAL_QOS)
        self.sample_loop: Any = None
        self.create_subscription(EodPredictionMsg, 'bhm/eod', self.on_eod, INTERNAL_QOS)
        self.eod_timeout_s = p['eod_timeout_s']
        self.eod_warning = (0, '', -math.inf)   # level, message, wall time received
        self.create_timer(p['diagnostics_period_s'], self.publish_diagnostics)
        self.skip_throttles = {kind: Throttle(5.0) for kind in SKIP_KINDS}
        self.skips_by_kind = dict.fromkeys(SKIP_KINDS, 0)
        self.skipped_since_report = SinceLastReport()
        self.error_throttle = Throttle(5.0)
        self.status_throttle = Throttle(5.0)
        self.n_used = 0
        self.n_skipped = 0
        self.last_skip = ''
        self.last: SocEstimate | None = None
        self.last_wall = math.nan
        # `last` and `last_wall` are written by the sample thread (rcl) and read and caught up
        # with the fast path's samples by the executor's.
        self.bookkeeping = threading.Lock()
        self.fast_core: Any = None   # the tracker's C step, when the sample loop has it
        self.input_location = p['input_location']
        self.n_other_location = 0
        # Last: samples may arrive (on another thread, for rcl) as soon as this is made.
        if p['sample_path'] == 'rcl' and self.input_location:
            self.get_logger().info(
                f"input_location {self.input_location!r}: sample_path rclpy (the C sample path "
                'cannot filter by location)')
        elif p['sample_path'] == 'rcl':
            self._start_sample_loop()
        if self.sample_loop is None:
            # One output message of each kind, filled for every sample (publish copies it):
            # cheaper than building new ones hundreds of times a second.
            self.soc_out = SocEstimateMsg()
            self.state_out = BatteryState()
            self.soc_pub = self.create_publisher(SocEstimateMsg, 'bhm/soc', OUTPUT_QOS)
            self.state_pub = self.create_publisher(BatteryState, 'bhm/battery_state',
                                                   OUTPUT_QOS)
            self.create_subscription(BatteryState, 'battery/state', self.on_battery_state,
                                     SENSOR_QOS)
        self.get_logger().info(
            f'battery {self.battery.name!r} ({self.battery.series}S{self.battery.parallel}P, '
            f'{self.battery.capacity_ah:g} Ah, model {self.battery.model.name}), '
            f'estimator {self.estimator_name}, initial SOC '
            f'{"from voltage" if initial is None else initial}')

    def _start_sample_loop(self) -> None:
        """The C sample path on this node's rcl handle, as `self.sample_loop`, started (see the
        module docstring); it stays None if this install has no C extension."""
        extension = load_sample_loop(self)
        if extension is None:
            return
        loop = extension.SampleLoop(
            self.handle.pointer, self.on_sample, 'battery/state', 'bhm/soc', 'bhm/battery_state',
            qos_numbers(SENSOR_QOS), qos_numbers(OUTPUT_QOS), self.battery_id,
            self.tracker.model.name, self.estimator_name, list(self.tracker.model.state_names))
        core = self.tracker.core
        if core is not None:   # all told before the first sample
            loop.set_fast(core, self.battery.capacity_ah, *conv.fast_path_conversions())
            loop.set_soc_level(self.soc_level.level, *self.soc_level.band())
            loop.set_rul_warning(0, -math.inf)
            self.fast_core = core
        self.sample_loop = loop
        self.create_timer(WATCH_PERIOD_S, self._watch_recent)
        loop.start()

    def _watch_recent(self) -> None:
        """Give the input watch the samples the loop took since the last call (rcl)."""
        data, lost = self.sample_loop.recent()
        if lost:   # the buffer overflowed: the stream the watch sees has a hole
            self.input_watch.restart()
        for t_s, voltage_v, current_a in np.frombuffer(data).reshape(-1, 3).tolist():
            self._watch(t_s, voltage_v, conv.DISCHARGE_SIGN * current_a)

    def _watch(self, t_s: float, voltage_v: float, current_a: float) -> None:
        """Give the input watch one sample; say what a judged window showed."""
        if not self.input_watch.add(t_s, voltage_v, current_a):
            return
        problem = self.input_watch.problem
        text = '' if problem is None else problem.message
        if text and text != self.input_problem:
            self.get_logger().error(f'input: {text}')
        elif self.input_problem and not text:
            self.get_logger().info('input: the last window of samples is plausible again')
        self.input_problem = text

    def n_fast(self) -> int:
        """Samples the loop's fast path took (not counted in `n_used`)."""
        return 0 if self.fast_core is None else self.sample_loop.counts()['fast']

    def _catch_up(self) -> None:
        """Take the latest estimate if the loop's fast path made it."""
        if self.fast_core is None:
            return
        last = self.fast_core.last()
        if last is None:
            return
        t_s, voltage_v, current_a, (soc, soc_std, x, p, v_pred, innovation, std) = last
        with self.bookkeeping:
            if self.last is None or t_s > self.last.t_s:
                self.last = SocEstimate(t_s, soc, soc_std, np.array(x), np.array(p), voltage_v,
                                        current_a, v_pred, innovation, std)
                self.last_wall = self.sample_loop.last_fast_time()

    def destroy_node(self) -> None:
        """Stop the C sample path (its entities live on this node's handle), save the last
        estimate, then the node."""
        self.resume.save()
        if self.sample_loop is not None:
            self.sample_loop.close()
            self.fast_core = None
            self.sample_loop = None
        super().destroy_node()

    def process(self, sample: Sample) -> SocEstimate | None:
        """Every sample of both sample paths: the estimate to publish, or None (a warning,
        throttled per kind of problem, says why the sample was not used)."""
        try:
            if self.resume.pending is not None and not self.tracker.initialized:
                self.resume.at_first_sample(sample)
            if self.sample_loop is None:   # rcl: from the loop's buffer (_watch_recent)
                self._watch(sample.t_s, sample.voltage_v, sample.current_a)
            result = self.tracker.update(sample)
            if isinstance(result, Skipped):
                self.n_skipped += 1
                self.skips_by_kind[result.kind] += 1
                self.last_skip = result.reason
                if self.skip_throttles[result.kind].ready():   # each kind of problem is told
                    self.get_logger().warn(f'skipped sample ({result.kind}): {result.reason} '
                                           f'({self.n_skipped} skipped so far)')
                return None
            self.n_used += 1
            if result.status != STATUS_OK and self.status_throttle.ready():
                self.get_logger().warn(result.status_message)
            with self.bookkeeping:
                self.last = result
                self.last_wall = time.monotonic()
            self.soc_level.update(result.soc)
            if self.sample_loop is not None:   # for the samples of its fast path
                self.sample_loop.set_soc_level(self.soc_level.level, *self.soc_level.band())
            return result
        except Exception as err:  # a callback must never kill the spin loop
            self.n_skipped += 1
            self.last_skip = f'{type(err).__name__}: {err}'
            if self.error_throttle.ready():
                self.get_logger().error(f'sample dropped after an error: {self.last_skip}')
            return None

    def on_battery_state(self, msg: BatteryState) -> None:
        """sample_path rclpy: one sample in, its estimate and BatteryState out."""
        if self.input_location and msg.location != self.input_location:
            self.n_other_location += 1   # another battery of a shared topic
            return
        result = self.process(conv.sample_from_battery_state(msg))
        if result is None:
            return
        try:
            out = conv.soc_estimate_msg(
                result, frame_id=self.battery_id, capacity_ah=self.battery.capacity_ah,
                model=self.tracker.model.name, estimator=self.estimator_name,
                state_names=self.tracker.model.state_names, out=self.soc_out)
            out.header.stamp = msg.header.stamp   # exactly the stamp answered, as in C
            self.soc_pub.publish(out)
            self.state_pub.publish(conv.output_battery_state(
                msg, result, capacity_ah=self.battery.capacity_ah,
                warning_level=self.warning_level(), out=self.state_out))
        except Exception as err:  # a callback must never kill the spin loop
            if self.error_throttle.ready():
                self.get_logger().error(f'estimate not published: {type(err).__name__}: {err}')

    def on_sample(self, sec: int, nanosec: int, voltage: float, current: float,
                  temperature: float, health: int, design_capacity: float) -> Any:
        """sample_path rcl: the numbers of one BatteryState in (ROS sign), what the C loop
        publishes out (see `bhm_nodes.ros._sample_loop`), or None."""
        result = self.process(conv.sample_from_numbers(sec, nanosec, voltage, current,
                                                       temperature))
        if result is None:
            return None
        try:
            capacity = self.battery.capacity_ah
            return (conv.soc_estimate_fields(result, capacity), result.state,
                    result.covariance, result.status, result.status_message,
                    conv.battery_state_fields(result, capacity_ah=capacity,
                                              warning_level=self.warning_level(),
                                              source_health=health,
                                              source_design_capacity=design_capacity))
        except Exception as err:  # a callback must never kill the sample thread
            if self.error_throttle.ready():
                self.get_logger().error(f'estimate not published: {type(err).__name__}: {err}')
            return None

    def on_eod(self, msg: EodPredictionMsg) -> None:
        """Keep the prognoser's warning (it combines its RUL and SOC levels)."""
        warning = int(msg.warning)
        level = Level(warning) if warning in tuple(Level) else Level.OK
        self.eod_warning = (level, str(msg.warning_message), time.monotonic())
        if self.sample_loop is not None:   # as rul_warning() has it
            self.sample_loop.set_rul_warning(level, self.eod_warning[2] + self.eod_timeout_s)

    def rul_warning(self) -> tuple[int, str]:
        """The prognoser's last warning while it is fresh, else (0, '')."""
        level, text, wall = self.eod_warning
        return (level, text) if time.monotonic() - wall <= self.eod_timeout_s else (0, '')

    def warning_level(self) -> int:
        """The worse of this node's SOC level and the prognoser's fresh warning."""
        return max(self.soc_level.level, self.rul_warning()[0])

    def publish_diagnostics(self) -> None:
        """One status for this battery: SOC level, filter health, silence."""
        self._catch_up()
        status, message = STATUS_OK, 'ok'
        n_fast = self.n_fast()
        values = {'estimator': self.estimator_name, 'samples_used': str(self.n_used + n_fast),
                  'samples_skipped': str(self.n_skipped), 'last_skip_reason': self.last_skip,
                  'samples_fast_path': str(n_fast),
                  'reinitializations': str(self.tracker.reinitializations),
                  **{SKIP_KEYS[kind]: str(n) for kind, n in self.skips_by_kind.items()}}
        if self.input_location:
            values.update(input_location=self.input_location, sample_path='rclpy',
                          samples_other_location=str(self.n_other_location))
        newly_skipped = self.skipped_since_report(self.n_skipped)
        values.update(input_problem=self.input_problem,
                      input_windows_judged=str(self.input_watch.judged))
        if self.last is None:
            status, message = ((STATUS_ERROR, f'input: {self.input_problem}')
                               if self.input_problem else (STATUS_WARN, 'no valid sample yet'))
        else:
            age = time.monotonic() - self.last_wall
            values.update(soc=f'{self.last.soc:.4f}', soc_std=f'{self.last.soc_std:.4f}',
                          voltage_v=f'{self.last.voltage_v:.3f}',
                          innovation_v=f'{self.last.innovation_v:.4f}',
                          message_age_s=f'{age:.2f}',
                          soc_level=Level(self.soc_level.level).label)
            rul_level, rul_text = self.rul_warning()
            values.update(warning_level=Level(max(self.soc_level.level, rul_level)).label)
            if self.soc_level.level == Level.CRITICAL:
                status, message = STATUS_ERROR, f'SOC critical: {self.last.soc:.1%}'
            elif rul_level == Level.CRITICAL:
                status, message = STATUS_ERROR, f'prognoser: {rul_text}'
            elif self.soc_level.level == Level.WARN:
                status, message = STATUS_WARN, f'SOC low: {self.last.soc:.1%}'
            elif rul_level == Level.WARN:
                status, message = STATUS_WARN, f'prognoser: {rul_text}'
            if self.last.status != STATUS_OK and status == STATUS_OK:
                status, message = self.last.status, self.last.status_message
            if newly_skipped and status == STATUS_OK:
                status, message = STATUS_WARN, (f'{newly_skipped} samples skipped since the '
                                                f'last report: {self.last_skip}')
            if self.input_problem:
                status, message = STATUS_ERROR, f'input: {self.input_problem}'
            if age > self.silence_timeout_s:
                status, message = STATUS_ERROR, f'no battery/state for {age:.1f} s'
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [conv.diagnostic_status(
            name=f'bhm/{self.battery_id}/estimator', hardware_id=self.battery_id, status=status,
            message=message, values=values)]
        self.diag_pub.publish(array)


class Resume:
    """The estimator's saved estimate: written about once a second (and at shutdown), read at
    start-up and used at the first sample when it fits it (`saved_estimate.refusal`)."""

    def __init__(self, node: EstimatorNode, p: dict[str, Any], estimator: str) -> None:
        self.node = node
        self.enabled = bool(p['resume'])
        self.max_gap_s = float(p['resume_max_gap_s'])
        self.estimator = estimator
        self.path = Path(p['state_file']) if p['state_file'] else self.default_path(node)
        self.pending: saved_estimate.SavedEstimate | None = None
        self.saved_t_s = math.nan
        self.write_throttle = Throttle(60.0)
        if not self.enabled:
            return
        self.pending, problem = saved_estimate.load(self.path)
        if problem:
            node.get_logger().warn(f'not resuming: {problem}')
        elif self.pending is not None:
            node.get_logger().info(
                f'saved estimate found in {self.path}: SOC {self.pending.soc:.4f} '
                f'(std {self.pending.soc_std:.4f}) at {self.pending.t_s:.3f} s; resumed if the '
                'first sample fits it')
        node.create_timer(STATE_SAVE_PERIOD_S, self.save)

    @staticmethod
    def default_path(node: Node) -> Path:
        home = Path(os.environ.get('ROS_HOME') or Path.home() / '.ros')
        namespace = node.get_namespace().strip('/') or '_'
        return home / 'bhm' / namespace / f'{node.get_name()}.json'

    def at_first_sample(self, sample: Sample) -> None:
        """Continue the tracker from the saved estimate if it fits `sample`; said either way."""
        saved, self.pending = self.pending, None
        if saved is None:
            return
        tracker = self.node.tracker
        model = tracker.model
        soc_v = (float(model.soc(state_from_voltage(model, sample.voltage_v, sample.current_a)))
                 if math.isfinite(sample.voltage_v) and math.isfinite(sample.current_a)
                 else math.nan)
        why = saved_estimate.refusal(
            saved, battery=self.node.battery.name, model=model.name, estimator=self.estimator,
            state_names=tuple(model.state_names), t_s=sample.t_s, max_gap_s=self.max_gap_s,
            soc_from_voltage=soc_v)
        log = self.node.get_logger()
        if why:
            log.warn(f'not resuming from {self.path}: {why}; starting from the voltage')
            return
        tracker.resume(saved.state, saved.covariance,
                       Sample(saved.t_s, saved.voltage_v, saved.current_a))
        log.info(f'resumed from {self.path}: SOC {saved.soc:.4f} (std {saved.soc_std:.4f}) '
                 f'{sample.t_s - saved.t_s:.1f} s before the first sample')

    def save(self) -> None:
        """Write the last estimate if it is new; a file-system error is one throttled line."""
        if not self.enabled:
            return
        node = self.node
        node._catch_up()
        last = node.last
        if last is None or last.t_s == self.saved_t_s:
            return
        model = node.tracker.model
        saved = saved_estimate.SavedEstimate(
            node.battery.name, model.name, self.estimator, tuple(model.state_names), last.t_s,
            last.voltage_v, last.current_a, last.state, last.covariance, last.soc,
            last.soc_std)
        try:
            saved_estimate.save(self.path, saved)
            self.saved_t_s = last.t_s
        except OSError as err:
            if self.write_throttle.ready():
                node.get_logger().error(f'cannot save the estimate to {self.path}: {err}')


def main(args: list[str] | None = None) -> int:
    """Console script `estimator`."""
    return run_node('estimator', EstimatorNode,
                    node_arguments('estimator', __doc__, PARAMS, args))


if __name__ == '__main__':
    raise SystemExit(main())
