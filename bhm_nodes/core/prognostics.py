"""End-of-discharge (EOD) and remaining-useful-life (RUL) prediction (docs/equations.md, EOD prediction).

The methods, all fed by the stream of SOC estimates:

- `unscented` (paper 002): the state's sigma points x the future-load sigma points (a uniform
  multiplier U(1 - u, 1 + u) on the flight plan, or without a plan on the recent mean power),
  simulated together to EOD (`bhm_nodes.core.prediction.predict_unscented`).
- `monte_carlo`: the same with `mc_samples` seeded samples of state and load.

- `soc_slope_ema` (paper 001 eq 2.7): the SOC slope, smoothed with an exponential moving average
  of time constant `ema_tau_s`, extrapolated linearly to the SOC floor.
- `voltage_sim_mean_power`: the model simulated forward from the estimated state under the mean
  power of the last `load_window_s` (paper 002's baseline load forecast) until the terminal
  voltage falls to `v_eod_v` or the SOC to the floor, whichever comes first. The bounds come from
  simulating the state shifted by -2 and +2 standard deviations of SOC (the full state moved
  along its covariance with SOC); future-load uncertainty is not in these bounds.

`Prognoser.update(estimate)` returns the predictions due at that estimate's time stamp, one per
method, every `period_s` of stamp time (not wall time), so replays at any speed agree.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery
from bhm_nodes.core.flight_plan import KIND_POWER, FlightPlan
from bhm_nodes.core.adaptive import ResistanceAugmentedModel
from bhm_nodes.models import BatteryModel, current_for_power
from bhm_nodes.models.eod import run_to_eod
from bhm_nodes.core.prediction import (CRITERIA, EodDistribution, predict_monte_carlo, predict_unscented,
                                       recent_mean_load_plan)
from bhm_nodes.core.tracker import SocEstimate

FloatArray = NDArray[np.float64]

METHOD_NAMES = ('voltage_sim_mean_power', 'soc_slope_ema', 'unscented', 'monte_carlo')


@dataclass(frozen=True)
class EodPrediction:
    """One prediction, times in seconds on the clock of the estimates."""

    t_s: float
    method: str
    criterion: str           # 'voltage', 'soc' or 'none' (nothing reached within the horizon)
    eod_mean_s: float
    eod_median_s: float
    eod_lower_s: float
    eod_upper_s: float
    n_simulations: int
    n_reached: int
    horizon_s: float
    future_power_w: float = math.nan
    future_current_a: float = math.nan
    bounds_probability: float = 0.95

    @property
    def rul_mean_s(self) -> float:
        """Remaining useful life at the mean, s."""
        return self.eod_mean_s - self.t_s

    @property
    def horizon_reached(self) -> bool:
        """True when at least one simulation reached EOD within the horizon."""
        return self.n_reached > 0


@dataclass(frozen=True)
class PrognoserConfig:
    """Options of `Prognoser`."""

    methods: tuple[str, ...] = ('unscented', 'voltage_sim_mean_power', 'soc_slope_ema')
    period_s: float = 10.0
    horizon_s: float = 3600.0
    sim_dt_s: float = 1.0
    load_window_s: float = 100.0
    ema_tau_s: float = 30.0
    v_eod_v: float | None = None    # None: the battery file's
    soc_floor: float | None = None  # None: the battery file's
    flight_plan: FlightPlan | None = None   # None: the recent mean power, held
    plan_start_s: float | None = None       # stamp of the plan's t = 0; None: the first estimate
    load_uncertainty: float = 0.3   # u of the load multiplier without a plan (a plan has its own)
    max_dt_s: float = 10.0          # longest adaptive step of the UT / Monte Carlo simulations
    mc_samples: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHOD_NAMES]
        if unknown or not self.methods:
            msg = f'unknown prognostic methods {unknown}; expected some of {list(METHOD_NAMES)}'
            raise ValueError(msg)
        for label in ('period_s', 'horizon_s', 'sim_dt_s', 'load_window_s', 'ema_tau_s'):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                msg = f'{label} must be a positive number, got {value}'
                raise ValueError(msg)
        if self.sim_dt_s > self.horizon_s:
            msg = f'sim_dt_s ({self.sim_dt_s}) must not exceed horizon_s ({self.horizon_s})'
            raise ValueError(msg)
        if not 0.0 <= self.load_uncertainty < 1.0:
            msg = f'load_uncertainty must be in [0, 1), got {self.load_uncertainty}'
            raise ValueError(msg)
        if not self.max_dt_s >= self.sim_dt_s:
            msg = f'max_dt_s ({self.max_dt_s}) must be >= sim_dt_s ({self.sim_dt_s})'
            raise ValueError(msg)
        if self.mc_samples < 2:
            msg = f'mc_samples must be >= 2, got {self.mc_samples}'
            raise ValueError(msg)


def simulate_to_eod(model: BatteryModel, x0: FloatArray, *, power_w: FloatArray | float | None = None,
                    current_a: FloatArray | float | None = None, dt_s: float, horizon_s: float,
                    v_eod_v: float, soc_floor: float,
                    max_dt_s: float | None = None) -> tuple[FloatArray, list[str]]:
    """Simulate every state in `x0` (shape `(m, n)`) under a constant load until EOD.

    Give exactly one of `power_w` or `current_a` (broadcastable to `(m,)`, discharge positive).
    Returns the time to EOD of each sample (NaN where it is not reached within `horizon_s`), with
    the EOD crossing interpolated within the step, and which criterion ended each sample.
    Steps of `dt_s`, adaptive up to `max_dt_s` when it is longer (see `run_to_eod`).
    """
    if (power_w is None) == (current_a is None):
        msg = 'give exactly one of power_w or current_a'
        raise ValueError(msg)
    x = np.array(x0, dtype=float, ndmin=2)
    m = x.shape[0]
    load = np.broadcast_to(np.asarray(power_w if power_w is not None else current_a,
                                      dtype=float), (m,))
    time_to_eod = np.empty(m)
    code = np.empty(m, dtype=np.int64)
    # One leg held for ever, the rows' loads as their multipliers: the one simulation loop.
    run_to_eod(np.asarray(model.params), np.ascontiguousarray(x),   # type: ignore[attr-defined]
               np.array([math.inf]), np.array([1.0]), np.array([power_w is not None]), 1, True,
               np.ascontiguousarray(load.reshape(m, 1)), float(v_eod_v), float(soc_floor),
               float(dt_s), float(horizon_s), float(dt_s if max_dt_s is None else max_dt_s),
               time_to_eod, code)
    criterion = [CRITERIA[c] for c in code]
    return np.where(np.isfinite(time_to_eod), time_to_eod, np.nan), criterion


class _LoadWindow:
    """Mean of the power drawn over the last `window_s` seconds of stamps (time-weighted)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._t: deque[float] = deque()
        self._dt: deque[float] = deque()
        self._p: deque[float] = deque()
        self._energy = 0.0
        self._time = 0.0

    def add(self, t_s: float, dt_s: float, power_w: float) -> None:
        self._t.append(t_s)
        self._dt.append(dt_s)
        self._p.append(power_w)
        self._energy += dt_s * power_w
        self._time += dt_s
        limit = t_s - self.window_s
        while self._t and self._t[0] <= limit:
            self._t.popleft()
            dt_old = self._dt.popleft()
            self._energy -= dt_old * self._p.popleft()
            self._time -= dt_old

    @property
    def mean_power_w(self) -> float:
        return self._energy / self._time if self._time > 0 else math.nan

    def history(self) -> tuple[FloatArray, FloatArray]:
        """Times and powers in the window."""
        n = len(self._t)
        return np.fromiter(self._t, float, n), np.fromiter(self._p, float, n)


class Prognoser:
    """Turns the stream of SOC estimates of one battery into EOD predictions."""

    def __init__(self, battery: Battery, config: PrognoserConfig) -> None:
        self.battery = battery
        self.config = config
        self.v_eod_v = battery.v_eod_v if config.v_eod_v is None else config.v_eod_v
        self.soc_floor = battery.soc_floor if config.soc_floor is None else config.soc_floor
        self._load = _LoadWindow(config.load_window_s)
        self._last: SocEstimate | None = None
        self._slope: float | None = None
        self._next_due: float | None = None
        self._plan_start: float | None = config.plan_start_s
        self._augmented = ResistanceAugmentedModel(battery.model)
        # Due times passed with no estimate in their period (a gap in the estimates, or
        # estimates lost by a starved subscriber): one prediction is made for the latest.
        self.periods_skipped = 0

    def model_for(self, estimate: SocEstimate) -> BatteryModel:
        """The model whose state `estimate` carries: the battery's, or, for a joint SOC and
        resistance estimate (one state more, `r0_scale`), the battery's with that factor, so the
        prediction flies the resistance the estimator has found."""
        n = len(estimate.state)
        if n == self.battery.model.n_states:
            return self.battery.model
        if n == self._augmented.n_states:
            return self._augmented
        msg = (f'an estimate with {n} states does not fit model {self.battery.model.name!r} '
               f'({self.battery.model.n_states} states, or one more for a joint estimate)')
        raise ValueError(msg)

    def update(self, estimate: SocEstimate) -> list[EodPrediction]:
        """Take one estimate; return the predictions due at its stamp (possibly none)."""
        last = self._last
        if last is not None and estimate.t_s <= last.t_s:
            return []
        if self._plan_start is None:
            self._plan_start = estimate.t_s
        if last is not None:
            dt = estimate.t_s - last.t_s
            power = 0.5 * (estimate.voltage_v * estimate.current_a
                           + last.voltage_v * last.current_a)
            self._load.add(estimate.t_s, dt, power)
            slope = (estimate.soc - last.soc) / dt
            w = 1.0 - math.exp(-dt / self.config.ema_tau_s)
            self._slope = slope if self._slope is None else self._slope + w * (slope - self._slope)
        self._last = estimate
        if self._next_due is None:
            self._next_due = estimate.t_s + self.config.period_s
            return []
        if estimate.t_s < self._next_due:
            return []
        due = max(1, math.floor((estimate.t_s - self._next_due) / self.config.period_s) + 1)
        self._next_due += self.config.period_s * due
        self.periods_skipped += due - 1
        return [self.predict(estimate, method) for method in self.config.methods]

    def predict(self, estimate: SocEstimate, method: str) -> EodPrediction | EodDistribution:
        """Predict EOD from `estimate` with `method`, using the load history seen so far."""
        if method == 'soc_slope_ema':
            return self._predict_slope(estimate)
        if method == 'voltage_sim_mean_power':
            return self._predict_voltage(estimate)
        if method in ('unscented', 'monte_carlo'):
            return self._predict_sampled(estimate, method)
        msg = f'unknown method {method!r}'
        raise ValueError(msg)

    def _future_load(self, estimate: SocEstimate) -> tuple[FlightPlan, float | None]:
        """The flight plan and the estimate's time on its clock; without one, the recent load."""
        if self.config.flight_plan is not None:
            start = self._plan_start if self._plan_start is not None else estimate.t_s
            return self.config.flight_plan, estimate.t_s - start
        times, powers = self._load.history()
        if times.size == 0:
            times = np.array([estimate.t_s])
            powers = np.array([estimate.voltage_v * estimate.current_a])
        plan = recent_mean_load_plan(times, powers, t_s=estimate.t_s,
                                     window_s=self.config.load_window_s, kind=KIND_POWER,
                                     uncertainty=self.config.load_uncertainty)
        return plan, 0.0

    def _predict_sampled(self, estimate: SocEstimate, method: str) -> EodDistribution:
        plan, plan_time = self._future_load(estimate)
        common = dict(t_s=estimate.t_s, v_eod_v=self.v_eod_v, soc_floor=self.soc_floor,
                      plan_time_s=plan_time, dt_s=self.config.sim_dt_s,
                      horizon_s=self.config.horizon_s, max_dt_s=self.config.max_dt_s)
        model = self.model_for(estimate)
        if method == 'unscented':
            return predict_unscented(model, estimate.state, estimate.covariance, plan,
                                     **common)  # type: ignore[arg-type]
        return predict_monte_carlo(model, estimate.state, estimate.covariance, plan,
                                   n_samples=self.config.mc_samples, rng=self.config.seed,
                                   **common)  # type: ignore[arg-type]

    def _sigma_states(self, estimate: SocEstimate) -> tuple[FloatArray, FloatArray]:
        model = self.model_for(estimate)
        p = estimate.covariance
        g = model.soc_gradient(estimate.state)
        var = float(g @ p @ g)
        # Move the whole state along its regression on SOC (P g / sigma), so that correlated
        # states follow: the points at SOC -2 sigma and +2 sigma.
        shift = 2.0 * (p @ g) / math.sqrt(var) if var > 0 else np.zeros(len(estimate.state))
        x = model.clamp(np.stack([estimate.state, estimate.state - shift,
                                  estimate.state + shift]))
        return x, model.soc(x)

    def _result(self, estimate: SocEstimate, method: str, times: FloatArray, criterion: str,
                n_sim: int, **load: float) -> EodPrediction:
        t0 = estimate.t_s
        horizon = self.config.horizon_s
        reached = np.isfinite(times)
        # A sample that does not reach EOD in the horizon is reported at the horizon (a bound).
        eod = t0 + np.where(reached, times, horizon)
        mean = float(eod[0]) if reached[0] else math.inf
        lower, upper = float(np.min(eod)), float(np.max(eod))
        if not reached.all():
            upper = math.inf
        return EodPrediction(
            t_s=t0, method=method, criterion=criterion, eod_mean_s=mean, eod_median_s=mean,
            eod_lower_s=lower, eod_upper_s=upper, n_simulations=n_sim,
            n_reached=int(reached.sum()), horizon_s=horizon, **load)

    def _predict_slope(self, estimate: SocEstimate) -> EodPrediction:
        _, socs = self._sigma_states(estimate)
        slope = self._slope if self._slope is not None else 0.0
        with np.errstate(divide='ignore', invalid='ignore'):
            times = np.where(slope < 0, (socs - self.soc_floor) / -slope, np.nan)
        times = np.where(times > self.config.horizon_s, np.nan, np.maximum(times, 0.0))
        criterion = 'soc' if np.isfinite(times[0]) else 'none'
        return self._result(estimate, 'soc_slope_ema', times, criterion, 0)

    def _predict_voltage(self, estimate: SocEstimate) -> EodPrediction:
        x, _ = self._sigma_states(estimate)
        power = self._load.mean_power_w
        if not math.isfinite(power):
            power = estimate.voltage_v * estimate.current_a
        times, criteria = simulate_to_eod(
            self.model_for(estimate), x, power_w=power, dt_s=self.config.sim_dt_s,
            horizon_s=self.config.horizon_s, v_eod_v=self.v_eod_v, soc_floor=self.soc_floor,
            max_dt_s=self.config.max_dt_s)
        return self._result(estimate, 'voltage_sim_mean_power', times, criteria[0], len(x),
                            future_power_w=power)
