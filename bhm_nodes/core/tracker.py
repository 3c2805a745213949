"""SOC tracking of one battery from a stream of samples: the one code path of node and tools.

`SocTracker.update(sample)` checks the sample (finite, time moving forward and not jumping
ahead, voltage and current within what the battery can give),
initializes the estimator from the first good voltage when no initial SOC is given, forms the
step's current (the mean of the two samples bounding it), steps the estimator, and returns an
`SocEstimate` or the reason the sample was skipped. The ROS node and the offline evaluator both
call it, so a replayed bag and a live battery are processed the same way.

It runs once per sample, up to hundreds of times a second. The per-sample work is compiled once
in `bhm_nodes.core.tracker_kernel`: the checks, the step's current and the moving averages, the
divergence test, and the whole ordinary sample (the filter running, the sample good, no gap, no
divergence) of an EKF or Coulomb counter, which `bhm_nodes.core._fast_tracker` holds for C
callers (the estimator's C sample loop calls it without Python). Every other sample, and every
other filter, takes the Python path below around the same kernels. The state moves between the
two only when the path changes (`FastTracker.load` and `dump`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core import filter_kernels, tracker_kernel
from bhm_nodes.core.alerts import Level
from bhm_nodes.core.battery import Battery
from bhm_nodes.core.estimators import Estimator, StepResult, make_estimator
from bhm_nodes.core.input_checks import battery_limits
from bhm_nodes.models import BatteryModel

try:
    from bhm_nodes.core._fast_tracker import FastTracker
except ImportError:   # an optional extension (setup.py): without it, all samples take Python
    FastTracker = None

FloatArray = NDArray[np.float64]

# The estimate's status on the package's one severity scale (its message's STATUS_ERROR is CRITICAL).
STATUS_OK, STATUS_WARN, STATUS_ERROR = Level.OK, Level.WARN, Level.CRITICAL
# A first sample above this C-rate may be a start in flight, not at rest (see SocTracker).
IN_FLIGHT_C_RATE = 0.5


@dataclass(frozen=True)
class Sample:
    """One measurement: time (s), terminal voltage (V), current (A, discharge positive)."""

    t_s: float
    voltage_v: float
    current_a: float
    temperature_c: float = math.nan


class SocEstimate(NamedTuple):
    """The estimator's answer to one sample (immutable; a named tuple: made at every sample,
    ten times faster than a frozen dataclass)."""

    t_s: float
    soc: float
    soc_std: float
    state: FloatArray
    covariance: FloatArray
    voltage_v: float
    current_a: float
    voltage_pred_v: float
    innovation_v: float
    innovation_std_v: float
    status: int = STATUS_OK
    status_message: str = ''


SKIP_NON_FINITE = 'non-finite'
SKIP_IMPLAUSIBLE = 'implausible voltage'
SKIP_DUPLICATE = 'duplicate stamp'
SKIP_BACKWARDS = 'stamp going backwards'
SKIP_CURRENT = 'implausible current'
SKIP_JUMP = 'stamp jumping ahead'
SKIP_KINDS = (SKIP_NON_FINITE, SKIP_IMPLAUSIBLE, SKIP_DUPLICATE, SKIP_BACKWARDS, SKIP_CURRENT,
              SKIP_JUMP)


@dataclass(frozen=True)
class Skipped:
    """A sample the tracker refused: which kind of problem (one of `SKIP_KINDS`, so that a node
    can throttle its warnings per kind) and why, in words."""

    t_s: float
    reason: str
    kind: str


@dataclass(frozen=True)
class TrackerConfig:
    """Options of `SocTracker`.

    `initial_soc`: SOC at the first sample, or None to take it from the first voltage.
    `max_gap_s`: a step longer than this is flagged (WARN) in the estimate; the filter still
    propagates over it, so its covariance grows with the gap.
    `divergence_nis`, `divergence_tau_s`: the filter is declared diverged when the moving average
    (time constant `divergence_tau_s`) of the normalized innovation squared, innovation^2 / S,
    exceeds `divergence_nis` (its expected value is 1 for a consistent filter); it is then
    re-initialized from the voltage and the estimate says so.
    `hypothesis_window_s`: when the first sample is under load (no `initial_soc`), the rested
    and the settled-polarization starts are both filtered this long and the likelier is kept.
    `max_c_rate`: a current above this many times the capacity (A per Ah) is refused as a
    sensor fault or a wrong unit (200 C is far above the bursts of any LiPo pack).
    `max_jump_s`: a stamp further ahead of the last one than this is refused as a wrong clock,
    unless `reanchor_samples` samples in a row follow it steadily (each less than `max_gap_s`
    after the one before): the clock has then really moved (a long drop-out, a restarted
    sensor) and the tracker restarts from the voltage at the new stamps. A run of stamps going
    backwards re-anchors the same way.
    `relax_s`: after a gap longer than this the battery may have rested or worked at any load:
    the estimator restarts from the voltage, as at the first sample, instead of propagating
    over the gap. Over a shorter gap it propagates at the mean of the two currents bounding it,
    its SOC variance grown by the charge that an unknown current of the size of those could
    have moved over the gap.
    """

    estimator: str = 'ekf'
    initial_soc: float | None = None
    max_gap_s: float = 5.0
    divergence_nis: float = 25.0
    divergence_tau_s: float = 10.0
    hypothesis_window_s: float = 60.0
    max_c_rate: float = 200.0
    max_jump_s: float = 600.0
    reanchor_samples: int = 5
    relax_s: float = 300.0

    def __post_init__(self) -> None:
        if self.initial_soc is not None and not 0.0 <= self.initial_soc <= 1.0:
            msg = f'initial_soc must be in [0, 1] (a fraction), got {self.initial_soc}'
            raise ValueError(msg)
        if not self.max_gap_s > 0:
            msg = f'max_gap_s must be > 0, got {self.max_gap_s}'
            raise ValueError(msg)
        if not self.hypothesis_window_s >= 0:
            msg = f'hypothesis_window_s must be >= 0, got {self.hypothesis_window_s}'
            raise ValueError(msg)
        for name in ('max_c_rate', 'max_jump_s', 'relax_s'):
            if not getattr(self, name) > 0:
                msg = f'{name} must be > 0, got {getattr(self, name)}'
                raise ValueError(msg)
        if self.max_jump_s < self.max_gap_s:
            msg = (f'max_jump_s ({self.max_jump_s}) must be at least max_gap_s '
                   f'({self.max_gap_s})')
            raise ValueError(msg)
        if not self.reanchor_samples >= 1:
            msg = f'reanchor_samples must be >= 1, got {self.reanchor_samples}'
            raise ValueError(msg)
        if not (self.divergence_nis > 1 and self.divergence_tau_s > 0):
            msg = (f'need divergence_nis > 1 and divergence_tau_s > 0, got '
                   f'{self.divergence_nis} and {self.divergence_tau_s}')
            raise ValueError(msg)


def polarized_states(model: BatteryModel, soc: FloatArray, current_a: float) -> FloatArray:
    """States at each `soc` with the polarization settled under a steady `current_a`.

    The model is stepped under the current with its SOC put back after every step, so the RC
    branches settle at the parameters of that SOC; at zero current this is the rested state.
    """
    x = model.initial_state(soc)
    if current_a == 0.0:
        return x
    g = model.soc_gradient(x)
    direction = g / np.sum(g * g, axis=-1, keepdims=True)
    for _ in range(40):   # 40 x 200 s settles any time constant up to an hour
        x = model.step(x, current_a, 200.0)
        x = x + (soc - model.soc(x))[..., None] * direction
    return x


def state_from_voltage(model: BatteryModel, voltage_v: float, current_a: float,
                       settled_current_a: float | None = None) -> FloatArray:
    """The state whose terminal voltage under `current_a` is `voltage_v`.

    The polarization is taken as settled under `settled_current_a` (default `current_a`): rested
    at take-off, where the current is small, and loaded when the estimator starts or restarts in
    flight.
    """
    grid = np.linspace(0.0, 1.0, 1001)
    states = polarized_states(model, grid, current_a if settled_current_a is None
                              else settled_current_a)
    v = model.voltage(states, current_a)
    order = np.argsort(v)
    soc = float(np.clip(np.interp(voltage_v, v[order], grid[order]), 0.0, 1.0))
    return polarized_states(model, np.array([soc]), current_a if settled_current_a is None
                            else settled_current_a)[0]


class SocTracker:
    """Runs one estimator over a stream of samples, refusing the bad ones."""

    def __init__(self, battery: Battery, config: TrackerConfig, *, fast: bool = True) -> None:
        """`fast=False` keeps every sample on the Python path (for comparisons)."""
        self.battery = battery
        self.config = config
        self._estimator = make_estimator(config.estimator, battery.model, battery.tuning)
        self._last: Sample | None = None
        self._nis = 0.0
        self._mean_current = 0.0   # moving average of the current (time constant 30 s)
        self.reinitializations = 0
        # Start under load: the rival hypothesis (polarization settled), its score and the end
        # of the window in which the two are weighed.
        self._rival: Estimator | None = None
        self._scores = [0.0, 0.0]
        self._rival_until_s = -math.inf
        self.start_hypothesis = 'rested'
        # Voltages and currents beyond these cannot come from this battery: a wrong unit or a
        # broken sensor.
        self._v_low, self._v_high, self._i_max = battery_limits(battery, config.max_c_rate)
        # A run of refused stamps that may be a new clock: (the last accepted stamp it follows,
        # its last stamp, its length).
        self._run = (math.nan, math.nan, 0)
        self._kernel_spec = self._spec()
        # The C step of the ordinary sample, None where it does not apply or is not built.
        self.core = self._fast_core() if fast else None

    def _spec(self) -> FloatArray:
        """The tracker spec of `tracker_kernel` for this battery, options and filter."""
        est: Any = self._estimator
        cfg = self.config
        fs = filter_kernels.filter_spec(est.tuning, est.model.capacity_ah)
        return np.array([1.0 if est.name == 'ekf' else 0.0, self._v_low, self._v_high,
                         cfg.max_gap_s, cfg.divergence_tau_s, cfg.divergence_nis, self._i_max,
                         cfg.max_jump_s, float(est.model.n_states), *fs], dtype=float)

    def _fast_core(self) -> Any:
        if FastTracker is None or self._estimator.name not in ('ekf', 'cc'):
            return None
        est: Any = self._estimator
        return FastTracker(tracker_kernel.ordinary_address(), est.model.params.tolist(),
                           self._spec().tolist(), est.model.n_states)

    @property
    def estimator(self) -> Estimator:
        """The estimator, its state up to date (the C step hands it back: the next sample
        then takes the Python path, which gives it to the C step again). Read it anew after
        an update: a reference kept from before does not see what the C step did since."""
        self._take_from_core()
        return self._estimator

    @estimator.setter
    def estimator(self, value: Estimator) -> None:
        self._take_from_core()
        if value is not self._estimator:   # the C step was made for the one it has
            self.core = None
        self._estimator = value

    @property
    def model(self) -> BatteryModel:
        """The model the estimator filters: the battery's, augmented for a joint estimator."""
        return self._estimator.model

    @property
    def initialized(self) -> bool:
        """True once the first good sample has been seen."""
        return self._last is not None

    def _state(self) -> FloatArray:
        """The tracker's header of a `tracker_kernel` state vector (no filter state)."""
        last = self._last
        if last is None:
            return np.zeros(tracker_kernel.STATE_HEADER)
        return np.array([1.0, last.t_s, last.voltage_v, last.current_a, self._mean_current,
                         self._nis, 0.0])

    def check(self, sample: Sample) -> tuple[str, str]:
        """Return `(kind, reason)` of why `sample` cannot be used, or `('', '')` when it can."""
        self._take_from_core()
        return self._check(sample, self._state())

    def _check(self, sample: Sample, state: FloatArray) -> tuple[str, str]:
        """`check` against the header `state` of `_state()`."""
        code = tracker_kernel.check(self._kernel_spec, state, float(sample.t_s),
                                    float(sample.voltage_v), float(sample.current_a))
        if code == tracker_kernel.OK:
            return '', ''
        if code == tracker_kernel.NON_FINITE:
            return SKIP_NON_FINITE, (f'non-finite sample (t={sample.t_s}, '
                                     f'v={sample.voltage_v}, i={sample.current_a})')
        if code == tracker_kernel.IMPLAUSIBLE:
            return SKIP_IMPLAUSIBLE, (
                f'voltage {sample.voltage_v:.3f} V outside the plausible range '
                f'{self._v_low:.1f}..{self._v_high:.1f} V of battery '
                f'{self.battery.name!r} (wrong unit or sensor fault?)')
        if code == tracker_kernel.IMPLAUSIBLE_CURRENT:
            return SKIP_CURRENT, (
                f'current {sample.current_a:.6g} A beyond the plausible +-{self._i_max:.0f} A '
                f'({self.config.max_c_rate:g} C) of battery {self.battery.name!r} (wrong unit '
                'or sensor fault?)')
        last_t = float(state[1])
        if code == tracker_kernel.JUMP_AHEAD:
            return SKIP_JUMP, (f'time stamp jumping ahead: {sample.t_s:.6f} s, '
                               f'{sample.t_s - last_t:.6g} s after {last_t:.6f} s (more than '
                               f'max_jump_s {self.config.max_jump_s:g} s)')
        kind, what = ((SKIP_DUPLICATE, 'duplicate') if code == tracker_kernel.DUPLICATE
                      else (SKIP_BACKWARDS, 'going backwards'))
        return kind, f'time stamp {what}: {sample.t_s:.6f} s after {last_t:.6f} s'

    def update(self, sample: Sample) -> SocEstimate | Skipped:
        """Process one sample; return the new estimate or why the sample was skipped."""
        core = self.core
        if core is None:
            return self._update(sample)
        if core.active:
            answer = core.step(sample.t_s, sample.voltage_v, sample.current_a)
            if answer is not None:
                soc, soc_std, x, p, v_pred, innovation, innovation_std = answer
                return SocEstimate(sample.t_s, soc, soc_std, np.array(x), np.array(p),
                                   sample.voltage_v, sample.current_a, v_pred, innovation,
                                   innovation_std)
            self._take_from_core()
        result = self._update(sample)
        if self._last is not None and self._rival is None:
            x, p = self._estimator.float_state()   # type: ignore[attr-defined]
            last = self._last
            core.load(x, p, last.t_s, last.voltage_v, last.current_a, self._mean_current,
                      self._nis)
        return result

    def resume(self, x: FloatArray, p: FloatArray, last: Sample) -> None:
        """Continue from a state and covariance at sample `last` (the estimate an earlier run
        made there, `bhm_nodes.core.saved_estimate`) instead of starting from the next
        voltage; the next sample steps from `last` as from any previous sample."""
        self._take_from_core()
        self._estimator.reset(np.asarray(x, dtype=float), np.asarray(p, dtype=float))
        self._last = last
        self._mean_current = last.current_a
        self._nis = 0.0
        self._rival = None
        if self.core is not None:   # the C step continues from here too
            x_f, p_f = self._estimator.float_state()   # type: ignore[attr-defined]
            self.core.load(x_f, p_f, last.t_s, last.voltage_v, last.current_a,
                           self._mean_current, self._nis)

    def _take_from_core(self) -> None:
        """Bring the state back from the C step, if it has it."""
        core = self.core
        if core is None or not core.active:
            return
        x, p, last_t, last_v, last_i, self._mean_current, self._nis = core.dump()
        self._estimator.set_float_state(x, p)   # type: ignore[attr-defined]
        self._last = Sample(last_t, last_v, last_i)

    def _update(self, sample: Sample) -> SocEstimate | Skipped:
        """`update` on the Python path."""
        self._take_from_core()
        state = self._state()
        kind, reason = self._check(sample, state)
        if kind:
            if kind in (SKIP_JUMP, SKIP_BACKWARDS) and self._clock_moved(sample):
                return self._reinitialize(sample, after_gap=True, why=(
                    f'time stamps moved to {sample.t_s:.3f} s from {state[1]:.3f} s for '
                    f'{self.config.reanchor_samples} samples in a row: the clock re-anchored'))
            return Skipped(sample.t_s, reason, kind)
        self._run = (math.nan, math.nan, 0)
        model = self.model
        est = self._estimator
        if self._last is None:
            self._mean_current = sample.current_a
            if self.config.initial_soc is None:
                x0 = state_from_voltage(model, sample.voltage_v, sample.current_a,
                                        settled_current_a=0.0)
                self._start_in_flight_hypothesis(sample)
            else:
                x0 = model.initial_state(self.config.initial_soc)
            return self._initialize(sample, x0, STATUS_OK, '')
        dt, current, mean_current = tracker_kernel.begin(
            state, float(sample.t_s), float(sample.current_a))
        if dt > self.config.relax_s:
            return self._reinitialize(sample, after_gap=True, why=(
                f'gap of {dt:.1f} s in the measurements (longer than relax_s '
                f'{self.config.relax_s:g} s)'))
        self._mean_current = mean_current
        if dt > self.config.max_gap_s:
            self._inflate_for_gap(dt, max(abs(sample.current_a), abs(state[3]),
                                          abs(state[4])))
        result = est.step(dt, current, sample.voltage_v, sample.current_a)
        if self._rival is not None:
            result = self._weigh_hypotheses(sample, dt, current, result)
            est = self._estimator
        self._last = sample
        self._nis, flags = tracker_kernel.finish(self._kernel_spec, state, dt,
                                                 float(result.innovation_v),
                                                 float(result.innovation_std_v))
        status, message = STATUS_OK, ''
        if flags & tracker_kernel.GAP:
            status, message = STATUS_WARN, f'gap of {dt:.1f} s in the measurements'
        if flags & tracker_kernel.DIVERGED:
            return self._reinitialize(sample, after_gap=False, why=(
                f'filter diverged (innovation {self._nis:.0f}x its expected size)'))
        return self._estimate(sample, result.voltage_pred_v, result.innovation_v,
                              result.innovation_std_v, status, message)

    def _reinitialize(self, sample: Sample, *, after_gap: bool, why: str) -> SocEstimate:
        """Restart the estimator from the voltage of `sample` (WARN, saying `why`).

        After a divergence the polarization is taken as settled under the recent mean current.
        After a long gap or a new clock (`after_gap`) nothing is known of the load in between:
        as at the first sample, the rested start is followed and, under load, weighed against
        the one settled under the mean current before the gap.
        """
        self.reinitializations += 1
        self._rival = None
        self._run = (math.nan, math.nan, 0)
        x = state_from_voltage(self.model, sample.voltage_v, sample.current_a,
                               settled_current_a=0.0 if after_gap else self._mean_current)
        if after_gap:
            self._start_in_flight_hypothesis(sample, settled_current_a=self._mean_current)
            self._mean_current = sample.current_a
        soc0 = float(self.model.soc(x))
        return self._initialize(sample, x, STATUS_WARN, (
            f'{why}: re-initialized from the voltage at SOC {soc0:.3f} '
            f'({self.reinitializations} so far)'))

    def _clock_moved(self, sample: Sample) -> bool:
        """Count `sample`, refused for its stamp, in a run of steady stamps; True when the run
        is long enough to take as the new clock (see `TrackerConfig.max_jump_s`)."""
        if self._last is None:
            return False
        anchor, last_t, count = self._run
        step = sample.t_s - last_t
        steady = anchor == self._last.t_s and 0.0 < step <= self.config.max_gap_s
        count = count + 1 if steady else 1
        self._run = (self._last.t_s, sample.t_s, count)
        return count >= self.config.reanchor_samples

    def _inflate_for_gap(self, dt_s: float, current_scale_a: float) -> None:
        """Grow the SOC variance by `(current_scale_a dt / Q)^2`: what the current over a gap
        of `dt_s` may have moved beyond the mean of the samples bounding it (the process noise
        of the step counts the current sensor's noise only)."""
        est = self._estimator
        g = np.asarray(self.model.soc_gradient(est.x), dtype=float)
        gg = float(g @ g)
        if not gg > 0.0:
            return
        sigma = current_scale_a * dt_s / (self.battery.capacity_ah * 3600.0)
        est.p = est.p + np.outer(g, g) * (sigma * sigma / (gg * gg))

    def _start_in_flight_hypothesis(self, sample: Sample, *,
                                    settled_current_a: float | None = None) -> None:
        """Under load at the first sample, also try the polarization settled under that load
        (or under `settled_current_a`: after a gap in flight, the mean current before it).

        One voltage cannot tell a battery just loaded at take-off (rested polarization) from
        one that has been under that load for minutes (an estimator restarted in flight): the
        two differ by the polarization voltage, i.e. by up to tens of percent of SOC. Both are
        filtered for `hypothesis_window_s`; the one whose innovations are more likely so far is
        followed (the rested one on a tie) and the leader at the end of the window is kept.
        """
        if (abs(sample.current_a) <= IN_FLIGHT_C_RATE * self.battery.capacity_ah
                or self.config.estimator == 'cc'):
            return
        rival = make_estimator(self.config.estimator, self.battery.model, self.battery.tuning)
        rival.reset(state_from_voltage(rival.model, sample.voltage_v, sample.current_a,
                                       settled_current_a=settled_current_a))
        self._rival, self._scores = rival, [0.0, 0.0]
        self._rival_until_s = sample.t_s + self.config.hypothesis_window_s

    def _weigh_hypotheses(self, sample: Sample, dt: float, current: float,
                          result: StepResult) -> StepResult:
        """Step the rival, score both (negative log-likelihood), keep the better at the end."""
        assert self._rival is not None
        rival = self._rival.step(dt, current, sample.voltage_v, sample.current_a)
        for k, r in enumerate((result, rival)):
            if r.innovation_std_v > 0:
                self._scores[k] += ((r.innovation_v / r.innovation_std_v) ** 2
                                    + 2.0 * math.log(r.innovation_std_v))
        if self._scores[1] < self._scores[0]:   # the settled hypothesis leads: follow it
            self._estimator, self._rival = self._rival, self._estimator
            self._scores.reverse()
            result = rival
            self.start_hypothesis = ('settled' if self.start_hypothesis == 'rested'
                                     else 'rested')
        if sample.t_s >= self._rival_until_s:
            self._rival = None
        return result

    def _initialize(self, sample: Sample, x0: FloatArray, status: int,
                    message: str) -> SocEstimate:
        model = self.model
        self._estimator.reset(x0)
        self._last = sample
        self._nis = 0.0
        v_pred = float(model.voltage(self._estimator.x, sample.current_a))
        return self._estimate(sample, v_pred, sample.voltage_v - v_pred, 0.0, status, message)

    def _estimate(self, sample: Sample, v_pred: float, innovation: float, innovation_std: float,
                  status: int, message: str) -> SocEstimate:
        soc, soc_std, state, covariance = self._estimator.snapshot()
        # By position, in the order of the fields: a microsecond less than by keyword.
        return SocEstimate(sample.t_s, soc, soc_std, state, covariance, sample.voltage_v,
                           sample.current_a, v_pred, innovation, innovation_std, status, message)
