"""EOD predictors: one interface, `predictor.predict(estimate, load) -> EodDistribution`.

In the style of ProgPy's predictors, a predictor is built once over a model and a cut-off
(`CutOff`: the EOD voltage, the SOC floor, the steps and the horizon) and asked at each estimate:

- `estimate`: any object with `t_s` (s), `state` `(n,)` and `covariance` `(n, n)` for the
  predictor's model (`bhm_nodes.core.tracker.SocEstimate` is one);
- `load`: the future load from the estimate's time on, a `FlightPlan` (t = 0 at `estimate.t_s`;
  `FlightPlan.remaining(t)` cuts a whole flight's plan); its `uncertainty` u is the half-width of
  the load multiplier `U(1 - u, 1 + u)`.

The predictors (docs/equations.md, EOD prediction):

- `UnscentedPredictor` (paper 002, after Daigle et al. 2012): the state's 2n+1 sigma points x the
  multiplier's sigma points, every combination simulated to EOD (`simulate_to_eod`), the
  weighted samples summarized (`summarize_eod`).
- `MonteCarloPredictor`: seeded samples of the state (Gaussian) and of the multiplier (uniform),
  the same simulation, equal weights.
- `SocTrendPredictor` (paper 001 eq 2.7 when the load is the current the recent SOC slope
  implies): the SOC counted down under the plan's current, no voltage model, to the SOC floor;
  bounds from the SOC at -z and +z of its standard deviation.

`RecentLoad` is the future load when there is no flight plan: the time-weighted mean of the
recent window, held (paper 002's baseline load forecast).
"""
from __future__ import annotations

from collections import deque
import math
from statistics import NormalDist
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.estimators import guarded_cholesky
from bhm_nodes.core.flight_plan import KIND_CURRENT, KIND_POWER, FlightPlan
from bhm_nodes.models import BatteryModel
from bhm_nodes.prognosis.distribution import (BOUNDS, EodDistribution, sigma_point_bounds,
                                              summarize_eod)
from bhm_nodes.prognosis.sigma_points import (check_estimate, state_sigma_points,
                                              state_sigma_scale, uniform_multiplier_points)
from bhm_nodes.prognosis.simulation import CutOff, constant_load, simulate_to_eod

FloatArray = NDArray[np.float64]

LOAD_SIGMA = ('shared', 'per_leg')


class StateEstimate(Protocol):
    """What a predictor reads of an estimate."""

    @property
    def t_s(self) -> float: ...

    @property
    def state(self) -> FloatArray: ...

    @property
    def covariance(self) -> FloatArray: ...


class Predictor(Protocol):
    """An EOD predictor over one model (`method` names it in the results)."""

    method: str

    def predict(self, estimate: StateEstimate, load: FlightPlan) -> EodDistribution: ...


def _check_choice(label: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        msg = f'{label} must be one of {choices}, got {value!r}'
        raise ValueError(msg)


def _check_probability(p: float) -> None:
    if not 0.0 < p < 1.0:
        msg = f'bounds_probability must be in (0, 1), got {p!r}'
        raise ValueError(msg)


def _t_s(estimate: StateEstimate) -> float:
    t = float(estimate.t_s)
    if not math.isfinite(t):
        msg = f'the estimate time t_s must be finite, got {t!r}'
        raise ValueError(msg)
    return t


def _relevant_legs(plan: FlightPlan, horizon_s: float) -> int:
    """Legs that start within the horizon (their multipliers matter), at least 1."""
    return max(1, int(np.count_nonzero(plan.starts_s < horizon_s)))


def _future_load(plan: FlightPlan) -> dict[str, float]:
    leg = plan.legs[0]
    key = 'future_power_w' if leg.kind == KIND_POWER else 'future_current_a'
    return {key: leg.value}


class UnscentedPredictor:
    """State sigma points x load sigma points, simulated to EOD (paper 002).

    `load_sigma`: `'shared'`, one multiplier for all legs (paper 002; 3 points, 1 if u = 0), or
    `'per_leg'`, independent multipliers for the legs that start within the horizon
    (`uniform_multiplier_points`; the last leg's holds after it). `alpha`, `kappa`: the scaling
    of the state sigma points (`state_sigma_points`). `bounds`, `bounds_probability`: how the
    bounds are made (`EodDistribution`). The result has `(2n+1) x (load points)` samples and the
    `criterion` of the mean state under the mean load (the first sample).
    """

    def __init__(self, model: BatteryModel, cut_off: CutOff, *, load_sigma: str = 'shared',
                 alpha: float = 1.0, kappa: float | None = None, bounds: str = 'sigma',
                 bounds_probability: float = 0.95, method: str = 'unscented') -> None:
        _check_choice('load_sigma', load_sigma, LOAD_SIGMA)
        _check_choice('bounds', bounds, BOUNDS)
        _check_probability(bounds_probability)
        self.model, self.cut_off, self.method = model, cut_off, method
        self.load_sigma, self.alpha, self.kappa = load_sigma, alpha, kappa
        self.bounds, self.bounds_probability = bounds, bounds_probability
        self._z = NormalDist().inv_cdf(0.5 * (1.0 + bounds_probability))

    def predict(self, estimate: StateEstimate, load: FlightPlan) -> EodDistribution:
        t_s = _t_s(estimate)
        model, c = self.model, self.cut_off
        u = load.uncertainty
        states, w_state = state_sigma_points(model, estimate.state, estimate.covariance,
                                             alpha=self.alpha, kappa=self.kappa)
        n_cols = _relevant_legs(load, c.horizon_s) if self.load_sigma == 'per_leg' else 1
        load_points, w_load = uniform_multiplier_points(u, n_cols)
        n_s, n_l = len(states), len(load_points)
        rows_x = np.repeat(states, n_l, axis=0) if n_l > 1 else states   # row = i * n_l + j
        rows_m = np.tile(load_points, (n_s, 1))
        weights = np.outer(w_state, w_load).ravel()
        sim = simulate_to_eod(model, rows_x, load, c, multipliers=rows_m)
        sigma_bounds = None
        if self.bounds == 'sigma' and np.all(np.isfinite(sim.time_to_eod_s)):
            c_state = state_sigma_scale(model.n_states, self.alpha, self.kappa)
            spread = abs(float(load_points[1, 0]) - 1.0) if n_l > 1 else 0.0
            load_scale = self.bounds_probability * u / spread if spread > 0 else 0.0
            sigma_bounds = sigma_point_bounds(sim.time_to_eod_s, n_s, self._z / c_state,
                                              load_scale)
        return summarize_eod(t_s, sim.time_to_eod_s, weights, sim.criteria, method=self.method,
                             criterion=sim.criteria[0], horizon_s=c.horizon_s,
                             bounds=self.bounds, bounds_probability=self.bounds_probability,
                             sigma_bounds=sigma_bounds, n_steps=sim.n_steps,
                             **_future_load(load))


class MonteCarloPredictor:
    """`n_samples` states `N(x, P)` (clamped) x uniform multipliers, equal weights.

    `rng` is a generator or a seed (a seed starts a new generator at every prediction, so each is
    reproducible). One more row, the mean state under the mean load, is simulated for
    `criterion` and is not part of the statistics (`n_simulations` counts it). `load_sigma`
    `'per_leg'` draws one multiplier per leg starting within the horizon.
    """

    def __init__(self, model: BatteryModel, cut_off: CutOff, *, n_samples: int = 1000,
                 rng: np.random.Generator | int = 0, load_sigma: str = 'shared',
                 bounds: str = 'quantile', bounds_probability: float = 0.95,
                 method: str = 'monte_carlo') -> None:
        _check_choice('load_sigma', load_sigma, LOAD_SIGMA)
        _check_choice('bounds', bounds, BOUNDS[:2])
        _check_probability(bounds_probability)
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
                or n_samples < 1:
            msg = f'n_samples must be a whole number >= 1, got {n_samples!r}'
            raise ValueError(msg)
        self.model, self.cut_off, self.method = model, cut_off, method
        self.n_samples, self.rng, self.load_sigma = int(n_samples), rng, load_sigma
        self.bounds, self.bounds_probability = bounds, bounds_probability

    def predict(self, estimate: StateEstimate, load: FlightPlan) -> EodDistribution:
        t_s = _t_s(estimate)
        model, c, n = self.model, self.cut_off, self.n_samples
        gen = self.rng if isinstance(self.rng, np.random.Generator) \
            else np.random.default_rng(self.rng)
        xa, pa = check_estimate(model, estimate.state, estimate.covariance)
        u = load.uncertainty
        n_cols = _relevant_legs(load, c.horizon_s) if self.load_sigma == 'per_leg' else 1
        root = guarded_cholesky(pa)[0] if np.any(pa) else np.zeros_like(pa)
        states = model.clamp(xa + gen.standard_normal((n, len(xa))) @ root.T)
        mult = gen.uniform(1.0 - u, 1.0 + u, size=(n, n_cols))
        rows_x = np.concatenate([states, model.clamp(xa[None])])
        rows_m = np.concatenate([mult, np.ones((1, n_cols))])
        sim = simulate_to_eod(model, rows_x, load, c, multipliers=rows_m)
        return summarize_eod(t_s, sim.time_to_eod_s[:-1], np.full(n, 1.0 / n),
                             sim.criteria[:-1], method=self.method, criterion=sim.criteria[-1],
                             horizon_s=c.horizon_s, bounds=self.bounds,
                             bounds_probability=self.bounds_probability, n_simulations=n + 1,
                             n_steps=sim.n_steps, **_future_load(load))


class SocTrendPredictor:
    """The SOC counted down under the plan's current to the SOC floor, no voltage model.

    The SOC falls at `i / (3600 capacity_ah)` per second under a current `i` (A, discharge
    positive); only current legs are accepted (a power needs the voltage: use a model-based
    predictor). With the load the recent SOC slope implies (`i = -slope 3600 capacity_ah`, as
    the prognoser's `soc_slope_ema` makes it) this is paper 001's linear extrapolation. Samples:
    the estimate's SOC (weight 1, the mean and median) and its SOC at -z and +z standard
    deviations (weight 0; the lower and upper bound, z of `bounds_probability`). A sample that
    does not reach the floor within the horizon has EOD inf.
    """

    def __init__(self, model: BatteryModel, cut_off: CutOff, *, bounds_probability: float = 0.95,
                 method: str = 'soc_slope_ema') -> None:
        _check_probability(bounds_probability)
        self.model, self.cut_off, self.method = model, cut_off, method
        self.bounds_probability = bounds_probability
        self._z = NormalDist().inv_cdf(0.5 * (1.0 + bounds_probability))

    def predict(self, estimate: StateEstimate, load: FlightPlan) -> EodDistribution:
        t_s = _t_s(estimate)
        if np.any(load.is_power):
            msg = 'SocTrendPredictor takes current legs only (a power needs the voltage model)'
            raise ValueError(msg)
        x, p = check_estimate(self.model, estimate.state, estimate.covariance)
        g = self.model.soc_gradient(x)
        soc = float(self.model.soc(x))
        sd = math.sqrt(max(float(g @ p @ g), 0.0))
        socs = np.clip(np.array([soc, soc - self._z * sd, soc + self._z * sd]), 0.0, 1.0)
        tte = self._time_to_floor(socs, load)
        eod = t_s + tte
        mean = float(eod[0])
        lower, upper = float(np.min(eod)), float(np.max(eod))
        std = (upper - lower) / (2.0 * self._z) if math.isfinite(upper) else math.inf
        reached = np.isfinite(eod)
        criterion = 'soc' if reached[0] else 'none'
        return EodDistribution(
            t_s=t_s, method=self.method, criterion=criterion, eod_mean_s=mean,
            eod_median_s=mean, eod_lower_s=lower, eod_upper_s=upper, eod_std_s=std,
            n_simulations=3, n_reached=int(reached.sum()),
            reached_probability=1.0 if reached[0] else 0.0, horizon_s=self.cut_off.horizon_s,
            bounds='std', bounds_probability=self.bounds_probability,
            future_current_a=float(load.legs[0].value), eod_samples_s=eod,
            weights=np.array([1.0, 0.0, 0.0]),
            sample_criteria=tuple('soc' if r else 'none' for r in reached))

    def _time_to_floor(self, socs: FloatArray, load: FlightPlan) -> FloatArray:
        """Time for each SOC to fall to the floor under the plan (inf: not within the horizon)."""
        c = self.cut_off
        rate = np.asarray(load.values, dtype=float) / (3600.0 * self.model.capacity_ah)
        ends = np.asarray(load.ends_s, dtype=float)
        starts = np.concatenate([[0.0], ends[:-1]])
        need = socs - c.soc_floor
        out = np.full(len(socs), math.inf)
        out[need <= 0] = 0.0
        drop = np.concatenate([[0.0], np.cumsum(rate * (ends - starts))])   # at each leg start
        holds = load.after_last_leg == 'repeat'     # the last leg's load holds after the plan
        for k, d in enumerate(need):
            if d <= 0:
                continue
            j = int(np.searchsorted(drop, d, side='left')) - 1      # the leg in which it crosses
            if j < len(rate):
                out[k] = starts[j] + (d - drop[j]) / rate[j]
            elif holds and rate[-1] > 0:
                out[k] = ends[-1] + (d - drop[-1]) / rate[-1]
        out[out > c.horizon_s] = math.inf
        return out


class RecentLoad:
    """The time-weighted mean load of the last `window_s` seconds of stamps, as a plan.

    `add(t_s, dt_s, value)` takes the mean load over the step `(t_s - dt_s, t_s]` (A or W,
    discharge positive); steps that end before `t_s - window_s` leave the window. Paper 002's
    baseline holds the mean of the last 100 s; it lags throttle changes by about half a window.
    """

    def __init__(self, window_s: float) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            msg = f'window_s must be a positive number, got {window_s!r}'
            raise ValueError(msg)
        self.window_s = window_s
        self._t: deque[float] = deque()
        self._dt: deque[float] = deque()
        self._y: deque[float] = deque()
        self._integral = 0.0
        self._time = 0.0

    def add(self, t_s: float, dt_s: float, value: float) -> None:
        self._t.append(t_s)
        self._dt.append(dt_s)
        self._y.append(value)
        self._integral += dt_s * value
        self._time += dt_s
        limit = t_s - self.window_s
        while self._t and self._t[0] <= limit:
            self._t.popleft()
            dt_old = self._dt.popleft()
            self._integral -= dt_old * self._y.popleft()
            self._time -= dt_old
        if not self._t:
            self._integral = self._time = 0.0

    @property
    def mean(self) -> float:
        """The mean load over the window (NaN before the first step)."""
        return self._integral / self._time if self._time > 0 else math.nan

    def plan(self, *, kind: str = KIND_POWER, uncertainty: float = 0.0,
             fallback: float = math.nan) -> FlightPlan:
        """The mean held for ever (`fallback` while the window is empty), clipped at 0."""
        mean = self.mean if math.isfinite(self.mean) else fallback
        if not math.isfinite(mean):
            msg = 'no load in the window yet and no fallback load'
            raise ValueError(msg)
        return constant_load(max(mean, 0.0), kind, uncertainty=uncertainty,
                             name='recent_mean_load')


__all__ = ['KIND_CURRENT', 'KIND_POWER', 'LOAD_SIGMA', 'MonteCarloPredictor', 'Predictor',
           'RecentLoad', 'SocTrendPredictor', 'StateEstimate', 'UnscentedPredictor']
