"""End-of-discharge (EOD) and RUL prediction over a state estimate and a future load (docs/equations.md, EOD prediction).

Paper 002 (section 4.3, after Daigle et al. 2012): the state estimate `(x, P)` of any model on the
common interface is represented by its 2n+1 sigma points, the future load by the sigma points of
a load multiplier drawn from `U(1 - u, 1 + u)`, and the model is simulated forward from every
combination until EOD. The weighted EOD samples give the distribution (mean, median, bounds).

- `predict_unscented`: the unscented-transform predictor. The multiplier is one scalar shared by
  all legs (paper 002; 3 points for a uniform with kappa = 2: the mean, weight 2/3, and the two
  endpoints, 1/6 each), or, with `load_sigma='per_leg'`, one independent multiplier per leg of the
  plan (`uniform_multiplier_points`).
- `predict_monte_carlo`: N seeded samples of the state (Gaussian from x, P) and of the multiplier
  (uniform), the same simulation, the same result type.
- `predict_recent_mean_load`: paper 002's baseline, the future load held at the mean of the last
  100 s (`recent_mean_load_plan`), predicted with the unscented transform over the state.
  (Paper 001's SOC-slope extrapolation is `bhm_nodes.core.prognostics`.)

All samples are simulated together (rows are samples): one call per time step for all the rows
still discharging, whatever their number: the model's `step_and_observe`
(`models.SteppingModel`: the step, then the source, resistance and SOC of the new states, with
the values of `step`, `source_and_resistance` and `soc` and what they share computed once), or
those three calls for a model without it. Inside a current leg with fixed steps (no
`max_dt_s`) the steps go in runs instead, up to two steps before the leg's end: a few rows
(`_ROW_RUN_LIMIT`) each through the model's float kernel `run_to_bound`, which stops at the
row's EOD; more rows through `simulate_steps` (`_MAX_RUN` steps of all rows in one call, the EOD
searched for afterwards); without those methods, `step_and_observe` in a loop. A run gives what
single steps give (to rounding for the float kernels). A power leg is solved for the current at every step
(`i = P/v`, as `models.current_for_power`, from the `(e, r)` already computed for the voltage);
a current leg is applied as it is. EOD is the first time the terminal voltage reaches `v_eod_v`
or the SOC `soc_floor`, whichever comes first; the crossing is interpolated linearly inside the
step (a voltage jump at a leg change or at a re-solved power current ends the sample at the step's
end). A sample that reaches neither within the horizon has EOD `inf`, never a made-up number;
a power the battery cannot deliver at all (voltage collapse) is an EOD by voltage.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from statistics import NormalDist
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.core.estimators import guarded_cholesky, merwe_weights
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan, KIND_CURRENT, KIND_POWER
from bhm_nodes.models import BatteryModel
from bhm_nodes.models.eod import run_to_eod

FloatArray = NDArray[np.float64]

BOUNDS = ('std', 'quantile', 'sigma')
LOAD_SIGMA = ('shared', 'per_leg')
CRITERIA = ('none', 'voltage', 'soc')   # index = the code used inside the simulation loop
# --- Sigma points ------------------------------------------------------------------------------

def uniform_sigma_points(low: float, high: float, *,
                         kappa: float = 2.0) -> tuple[FloatArray, FloatArray]:
    """Sigma points and weights of a scalar `U(low, high)`: order mean, mean + s, mean - s.

    The symmetric unscented transform of a scalar of standard deviation `sigma` puts its points
    at `mean +/- sqrt(1 + kappa) sigma` with weights `kappa/(1 + kappa)` and `1/(2(1 + kappa))`.
    For a uniform, `sigma = (high - low)/sqrt(12)`, so kappa = 2 gives the two endpoints with
    weight 1/6 each and the mean with 2/3 (paper 002).
    """
    if not (math.isfinite(low) and math.isfinite(high) and high >= low):
        msg = f'need finite low <= high, got low={low!r}, high={high!r}'
        raise ValueError(msg)
    if not kappa > -1.0:
        msg = f'kappa must be > -1, got {kappa!r}'
        raise ValueError(msg)
    wm, _, c = merwe_weights(1, 1.0, 0.0, kappa)
    mean = 0.5 * (low + high)
    spread = math.sqrt(c) * (high - low) / math.sqrt(12.0)
    return np.array([mean, mean + spread, mean - spread]), wm


def uniform_multiplier_points(uncertainty: float,
                              n_legs: int) -> tuple[FloatArray, FloatArray]:
    """Sigma points of `n_legs` independent multipliers `U(1 - u, 1 + u)`: `(points, weights)`.

    Points have shape `(2 L + 1, L)` (the all-ones centre first), weights `(2 L + 1,)`. The
    symmetric set with `kappa = max(3 - L, 0)`: for L <= 3 the points are the endpoints
    `1 +/- u` of one leg at a time (L = 1 is `uniform_sigma_points`); for L > 3 kappa = 0 keeps
    every weight positive (1/(2L), centre 0) and the points spread to `1 +/- u sqrt(L/3)`, outside
    the uniform's support, which is the price of matching its variance with positive weights.
    A spread that would make a multiplier <= 0 is refused (use Monte Carlo for such plans).
    `u = 0` gives the single point of ones.
    """
    if not (math.isfinite(uncertainty) and 0.0 <= uncertainty < 1.0):
        msg = f'uncertainty must be in [0, 1), got {uncertainty!r}'
        raise ValueError(msg)
    if n_legs < 1:
        msg = f'n_legs must be >= 1, got {n_legs}'
        raise ValueError(msg)
    if uncertainty == 0.0:
        return np.ones((1, n_legs)), np.ones(1)
    kappa = max(3.0 - n_legs, 0.0)
    wm, _, c = merwe_weights(n_legs, 1.0, 0.0, kappa)
    spread = math.sqrt(c) * uncertainty / math.sqrt(3.0)
    if spread >= 1.0:
        msg = (f'per-leg unscented multipliers for {n_legs} legs with uncertainty {uncertainty} '
               f'reach 1 - {spread:.3f} <= 0: use predict_monte_carlo or fewer legs')
        raise ValueError(msg)
    eye = np.eye(n_legs)
    points = np.concatenate([np.ones((1, n_legs)), 1.0 + spread * eye, 1.0 - spread * eye])
    return points, wm


def _check_estimate(model: BatteryModel, x: ArrayLike,
                    p: ArrayLike) -> tuple[FloatArray, FloatArray]:
    n = model.n_states
    xa = np.asarray(x, dtype=float)
    pa = np.asarray(p, dtype=float)
    if xa.shape != (n,):
        msg = f'expected a state of shape ({n},) for model {model.name!r}, got {xa.shape}'
        raise ValueError(msg)
    if pa.shape != (n, n):
        msg = f'expected a covariance of shape ({n}, {n}), got {pa.shape}'
        raise ValueError(msg)
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(pa))):
        msg = 'the state and its covariance must be finite'
        raise ValueError(msg)
    return xa, 0.5 * (pa + pa.T)


def _state_kappa(n: int, kappa: float | None) -> float:
    """`kappa` of the state sigma points: Julier's `n + kappa = 3` where that keeps it >= 0."""
    return max(3.0 - n, 0.0) if kappa is None else float(kappa)


def state_sigma_scale(n: int, alpha: float = 1.0, kappa: float | None = None) -> float:
    """How many standard deviations `state_sigma_points` puts its points from the mean."""
    return alpha * math.sqrt(n + _state_kappa(n, kappa))


def state_sigma_points(model: BatteryModel, x: ArrayLike, p: ArrayLike, *, alpha: float = 1.0,
                       kappa: float | None = None) -> tuple[FloatArray, FloatArray]:
    """The 2n+1 scaled sigma points of `(x, P)` (`merwe_weights` with beta = 0) and weights.

    Rows are points, the mean first; each is clamped to the model's SOC range. `kappa` defaults
    to `max(3 - n, 0)` (Julier's `n + kappa = 3` where that keeps the weights >= 0). Weights must
    be non-negative: they are the probabilities of the EOD samples (median, quantiles). With
    beta = 0 the covariance weights equal the mean weights.
    """
    xa, pa = _check_estimate(model, x, p)
    n = model.n_states
    k = _state_kappa(n, kappa)
    if not 0.0 < alpha <= 1.0:
        msg = f'alpha must be in (0, 1], got {alpha!r}'
        raise ValueError(msg)
    if n + k <= 0:
        msg = f'n + kappa must be > 0, got n={n}, kappa={k}'
        raise ValueError(msg)
    wm, _, c = merwe_weights(n, alpha, 0.0, k)
    if np.any(wm < 0):
        msg = (f'alpha={alpha}, kappa={k} give a negative centre weight {wm[0]:.3g}; the EOD '
               'samples need weights >= 0 (raise kappa or alpha)')
        raise ValueError(msg)
    if np.any(pa):
        root, _ = guarded_cholesky(pa)
        offsets = math.sqrt(c) * root.T
    else:
        offsets = np.zeros((n, n))
    points = np.concatenate([xa[None], xa + offsets, xa - offsets])
    return model.clamp(points), wm


# --- The simulation ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class EodSimulation:
    """Time to EOD of each simulated sample: `inf` where none was reached within the horizon."""

    time_to_eod_s: FloatArray
    criteria: tuple[str, ...]
    n_steps: int

    @property
    def reached(self) -> NDArray[np.bool_]:
        """True for the samples that reached EOD within the horizon."""
        return np.isfinite(self.time_to_eod_s)


def simulate_plan_to_eod(model: BatteryModel, x0: ArrayLike, plan: FlightPlan, *,
                         multipliers: ArrayLike | None = None, v_eod_v: float,
                         soc_floor: float = 0.0, dt_s: float = 1.0, horizon_s: float = 3600.0,
                         max_dt_s: float | None = None) -> EodSimulation:
    """Simulate every state of `x0` under `plan` (from its t = 0) until EOD, all rows at once.

    Parameters
    ----------
    model
        Any `BatteryModel`.
    x0
        States, shape `(m, n)` (rows are samples).
    plan
        The future load from now (`FlightPlan.remaining(t)` for a prediction at `t`).
    multipliers
        Load multipliers, shape `(m,)` (one for all legs of a row) or `(m, C)`: column `j` for
        leg `j`, the last column for the legs after it (default: all ones).
    v_eod_v, soc_floor
        The cut-off voltage and the SOC floor: EOD is whichever is reached first.
    dt_s
        Step length. Steps end on leg boundaries, so no step mixes two legs.
    horizon_s
        How far to simulate, s.
    max_dt_s
        None (default): fixed steps of `dt_s`. A number > `dt_s`: adaptive steps of up to
        `max_dt_s` while every row is far from EOD, back to `dt_s` near it (see the constants
        `_ADAPTIVE_*`); faster, and within about a second of the fixed-step EOD.

    Returns
    -------
    EodSimulation
        Time to EOD of each row, s from the plan's start (`inf`: not within the horizon), the
        criterion that ended it ('voltage', 'soc' or 'none') and the number of steps.
    """
    x = np.array(x0, dtype=float, ndmin=2)
    if x.ndim != 2 or x.shape[1] != model.n_states:
        msg = f'expected states of shape (m, {model.n_states}), got {np.shape(x0)}'
        raise ValueError(msg)
    m = x.shape[0]
    mult = (np.ones((m, 1)) if multipliers is None
            else np.array(multipliers, dtype=float, ndmin=1))
    if mult.ndim == 1:
        mult = mult[:, None]
    if mult.ndim != 2 or mult.shape[0] != m or mult.shape[1] < 1:
        msg = f'multipliers must have shape ({m},) or ({m}, C), got {mult.shape}'
        raise ValueError(msg)
    if not np.all(np.isfinite(mult) & (mult >= 0)):
        msg = 'multipliers must be finite and >= 0'
        raise ValueError(msg)
    for label, value in (('dt_s', dt_s), ('horizon_s', horizon_s)):
        if not (math.isfinite(value) and value > 0):
            msg = f'{label} must be a positive number, got {value!r}'
            raise ValueError(msg)
    if max_dt_s is not None and not (math.isfinite(max_dt_s) and max_dt_s >= dt_s):
        msg = f'max_dt_s must be None or a number >= dt_s ({dt_s}), got {max_dt_s!r}'
        raise ValueError(msg)
    params = getattr(model, 'params', None)
    if params is None:
        msg = f'the model {model.name!r} is not compiled (it has no params)'
        raise TypeError(msg)
    time_to_eod = np.empty(m)
    code = np.empty(m, dtype=np.int64)
    n_legs = len(plan.legs)
    ends = np.ascontiguousarray(plan.ends_s, dtype=float)
    if ends.size == 0:
        ends = np.array([math.inf])
    n_steps = run_to_eod(
        params, np.ascontiguousarray(x), ends,
        np.ascontiguousarray(plan.values, dtype=float), np.ascontiguousarray(plan.is_power),
        n_legs, plan.after_last_leg == 'repeat', np.ascontiguousarray(mult), float(v_eod_v),
        float(soc_floor), float(dt_s), float(horizon_s),
        float(max_dt_s) if max_dt_s is not None else float(dt_s), time_to_eod, code)
    return EodSimulation(time_to_eod_s=time_to_eod,
                         criteria=tuple(CRITERIA[c] for c in code), n_steps=int(n_steps))


# --- The result --------------------------------------------------------------------------------

def weighted_quantile(values: ArrayLike, weights: ArrayLike, q: float) -> float:
    """Inverse of the weighted empirical CDF: the smallest value whose cumulative weight >= q.

    `values` may hold `inf` (samples beyond the horizon); weights are normalized.
    """
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    if v.shape != w.shape or v.ndim != 1 or v.size == 0:
        msg = f'values and weights must be 1-D of the same length, got {v.shape}, {w.shape}'
        raise ValueError(msg)
    if np.any(np.isnan(v)) or np.any(w < 0) or not w.sum() > 0:
        msg = 'values must not be NaN; weights must be >= 0 with a positive sum'
        raise ValueError(msg)
    if not 0.0 <= q <= 1.0:
        msg = f'q must be in [0, 1], got {q!r}'
        raise ValueError(msg)
    order = np.argsort(v, kind='stable')
    cum = np.cumsum(w[order]) / w.sum()
    k = int(np.searchsorted(cum, q - 1e-12, side='left'))
    return float(v[order][min(k, v.size - 1)])


@dataclass(frozen=True)
class EodDistribution:
    """A predicted EOD distribution; times in s on the clock of `t_s` (inf: beyond the horizon).

    The field names shared with `prognostics.EodPrediction` mean the same. Mean and standard
    deviation are the weighted moments of the samples (the unscented transform's estimate for
    the UT predictor). Bounds (`bounds`, of probability `bounds_probability` p):
    `'std'`: `mean +/- z std` with `z` the two-sided normal quantile of p (1.96 for 0.95), the
    lower bound clipped at `t_s`; `'quantile'`: the weighted `(1 - p)/2` and `(1 + p)/2`
    quantiles of the samples; `'sigma'` (unscented predictions only): each input's sigma points
    scaled to the p-interval of that input, one-sided, combined as root-sum-square
    (`sigma_point_bounds`), so a skewed EOD keeps a skewed interval. The median is the weighted
    0.5 quantile. When some samples reach no EOD within the horizon, the mean, std and upper
    bound are inf and the median and lower bound are the weighted quantiles with those samples
    at inf, for every `bounds`.
    `criterion` is what ends the nominal sample (mean state, mean load).
    """

    t_s: float
    method: str
    criterion: str
    eod_mean_s: float
    eod_median_s: float
    eod_lower_s: float
    eod_upper_s: float
    eod_std_s: float
    n_simulations: int
    n_reached: int
    reached_probability: float
    horizon_s: float
    bounds: str
    bounds_probability: float
    future_power_w: float = math.nan
    future_current_a: float = math.nan
    n_steps: int = 0
    eod_samples_s: FloatArray = field(default_factory=lambda: np.zeros(0), compare=False,
                                      repr=False)
    weights: FloatArray = field(default_factory=lambda: np.zeros(0), compare=False, repr=False)
    sample_criteria: tuple[str, ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        for label in ('t_s', 'eod_mean_s', 'eod_median_s', 'eod_lower_s', 'eod_upper_s',
                      'eod_std_s', 'reached_probability', 'horizon_s'):
            if math.isnan(getattr(self, label)):
                msg = f'{label} must not be NaN'
                raise ValueError(msg)
        if self.criterion not in CRITERIA:
            msg = f'criterion must be one of {CRITERIA}, got {self.criterion!r}'
            raise ValueError(msg)
        if self.bounds not in BOUNDS:
            msg = f'bounds must be one of {BOUNDS}, got {self.bounds!r}'
            raise ValueError(msg)
        if not self.t_s <= self.eod_lower_s <= self.eod_upper_s:
            msg = (f'need t_s <= eod_lower_s <= eod_upper_s, got {self.t_s}, '
                   f'{self.eod_lower_s}, {self.eod_upper_s}')
            raise ValueError(msg)
        if not 0 <= self.n_reached <= self.n_simulations:
            msg = (f'need 0 <= n_reached <= n_simulations, got {self.n_reached}, '
                   f'{self.n_simulations}')
            raise ValueError(msg)
        if not 0.0 <= self.reached_probability <= 1.0 + 1e-9:
            msg = f'reached_probability must be in [0, 1], got {self.reached_probability}'
            raise ValueError(msg)
        if not len(self.eod_samples_s) == len(self.weights) == len(self.sample_criteria):
            msg = 'eod_samples_s, weights and sample_criteria must have the same length'
            raise ValueError(msg)

    @property
    def rul_mean_s(self) -> float:
        """Remaining useful life at the mean, s."""
        return self.eod_mean_s - self.t_s

    @property
    def rul_median_s(self) -> float:
        """Remaining useful life at the median, s."""
        return self.eod_median_s - self.t_s

    @property
    def rul_lower_s(self) -> float:
        """Lower bound of the remaining useful life, s."""
        return self.eod_lower_s - self.t_s

    @property
    def rul_upper_s(self) -> float:
        """Upper bound of the remaining useful life, s."""
        return self.eod_upper_s - self.t_s

    @property
    def horizon_reached(self) -> bool:
        """True when at least one sample reached EOD within the horizon."""
        return self.n_reached > 0


def sigma_point_bounds(eod: FloatArray, n_state_points: int, state_scale: float,
                       load_scale: float) -> tuple[float, float]:
    """Lower and upper bound of unscented EOD samples, input by input.

    `eod` holds the samples of `predict_unscented`, row `i * n_l + j` for state point `i` and
    load point `j` (both with the centre first, then the `+` points, then the `-` points). For
    each input, the EOD change from the centre sample at its two points, taken along that input
    alone (the other at its centre), is scaled to that input's p-interval (`state_scale`,
    `load_scale`: the interval's half-width over the sigma point's offset); the largest rise and
    the largest fall of each input add up as root-sum-square. Exact for a linear response to a
    Gaussian state; follows the skew of a nonlinear one (a high load ends early by the voltage,
    a low one late by the SOC floor), which `mean +/- z std` cannot.
    """
    grid = eod.reshape(n_state_points, -1)
    centre = grid[0, 0]
    rise = fall = 0.0
    for pair, scale in ((_pairs(grid[:, 0]), state_scale), (_pairs(grid[0, :]), load_scale)):
        for up, down in pair:
            d = np.array([up, down]) - centre
            rise += (scale * max(float(d.max()), 0.0)) ** 2
            fall += (scale * max(float(-d.min()), 0.0)) ** 2
    return centre - math.sqrt(fall), centre + math.sqrt(rise)


def _pairs(points: FloatArray) -> list[tuple[float, float]]:
    """(plus, minus) values of each dimension of a symmetric sigma-point set, centre first."""
    n = (len(points) - 1) // 2
    return [(float(points[1 + k]), float(points[1 + n + k])) for k in range(n)]


def summarize_eod(t_s: float, time_to_eod_s: ArrayLike, weights: ArrayLike,
                  criteria: tuple[str, ...], *, method: str, criterion: str, horizon_s: float,
                  bounds: str = 'std', bounds_probability: float = 0.95,
                  sigma_bounds: tuple[float, float] | None = None,
                  n_simulations: int | None = None, n_steps: int = 0,
                  future_power_w: float = math.nan,
                  future_current_a: float = math.nan) -> EodDistribution:
    """Weighted statistics of EOD samples (`t_s + time_to_eod_s`), as `EodDistribution` says."""
    if bounds not in BOUNDS:
        msg = f'bounds must be one of {BOUNDS}, got {bounds!r}'
        raise ValueError(msg)
    if not 0.0 < bounds_probability < 1.0:
        msg = f'bounds_probability must be in (0, 1), got {bounds_probability!r}'
        raise ValueError(msg)
    tte = np.asarray(time_to_eod_s, dtype=float)
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    eod = t_s + tte
    reached = np.isfinite(eod)
    lo_q, hi_q = 0.5 * (1.0 - bounds_probability), 0.5 * (1.0 + bounds_probability)
    median = weighted_quantile(eod, w, 0.5)
    if reached.all():
        mean = float(w @ eod)
        std = float(np.sqrt(max(float(w @ (eod - mean) ** 2), 0.0)))
        if bounds == 'std':
            z = NormalDist().inv_cdf(hi_q)
            lower, upper = max(mean - z * std, t_s), mean + z * std
        elif bounds == 'sigma':
            if sigma_bounds is None:
                msg = "bounds='sigma' needs the sigma-point bounds (predict_unscented makes them)"
                raise ValueError(msg)
            # Kept around the weighted mean and median (which the centre sample need not be).
            lower = min(t_s + sigma_bounds[0], mean, median)
            upper = max(t_s + sigma_bounds[1], mean, median)
        else:
            lower, upper = weighted_quantile(eod, w, lo_q), weighted_quantile(eod, w, hi_q)
    else:
        mean = std = upper = math.inf
        lower = weighted_quantile(eod, w, lo_q)
    return EodDistribution(
        t_s=t_s, method=method, criterion=criterion, eod_mean_s=mean, eod_median_s=median,
        eod_lower_s=max(lower, t_s), eod_upper_s=max(upper, lower, t_s), eod_std_s=std,
        n_simulations=len(tte) if n_simulations is None else n_simulations,
        n_reached=int(reached.sum()), reached_probability=float(w[reached].sum()),
        horizon_s=horizon_s, bounds=bounds, bounds_probability=bounds_probability,
        future_power_w=future_power_w, future_current_a=future_current_a, n_steps=n_steps,
        eod_samples_s=eod, weights=w, sample_criteria=tuple(criteria))


# --- The predictors ----------------------------------------------------------------------------

def _plan_from(plan: FlightPlan, t_s: float, plan_time_s: float | None) -> FlightPlan:
    if not math.isfinite(t_s):
        msg = f't_s must be finite, got {t_s!r}'
        raise ValueError(msg)
    return plan.remaining(t_s if plan_time_s is None else plan_time_s)


def _relevant_legs(plan: FlightPlan, horizon_s: float) -> int:
    """Legs that start within the horizon (their multipliers matter), at least 1."""
    return max(1, int(np.count_nonzero(plan.starts_s < horizon_s)))


def _future_load(plan: FlightPlan) -> dict[str, float]:
    leg = plan.legs[0]
    key = 'future_power_w' if leg.kind == KIND_POWER else 'future_current_a'
    return {key: leg.value}


def _uncertainty(plan: FlightPlan, uncertainty: float | None) -> float:
    u = plan.uncertainty if uncertainty is None else float(uncertainty)
    if not (math.isfinite(u) and 0.0 <= u < 1.0):
        msg = f'uncertainty must be in [0, 1), got {u!r}'
        raise ValueError(msg)
    return u


def _check_choice(label: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        msg = f'{label} must be one of {choices}, got {value!r}'
        raise ValueError(msg)


def predict_unscented(model: BatteryModel, x: ArrayLike, p: ArrayLike, plan: FlightPlan, *,
                      t_s: float, v_eod_v: float, soc_floor: float = 0.0,
                      plan_time_s: float | None = None, uncertainty: float | None = None,
                      load_sigma: str = 'shared', alpha: float = 1.0,
                      kappa: float | None = None, dt_s: float = 1.0, horizon_s: float = 3600.0,
                      max_dt_s: float | None = None, bounds: str = 'sigma',
                      bounds_probability: float = 0.95,
                      method: str = 'unscented') -> EodDistribution:
    """Paper 002's prediction: state sigma points x load sigma points, simulated to EOD.

    Parameters
    ----------
    model, x, p
        The model and the state estimate at `t_s`: mean `(n,)`, covariance `(n, n)`.
    plan
        The flight plan on its own clock (t = 0 at the flight's first sample).
    t_s
        Time of the estimate; the EODs are on this clock.
    plan_time_s
        The same instant on the plan's clock (default `t_s`): the load is read from there on.
    uncertainty
        Half-width `u` of the load multiplier `U(1 - u, 1 + u)` (default: the plan's).
    load_sigma
        `'shared'`: one multiplier for all legs (paper 002), 3 points (1 if u = 0).
        `'per_leg'`: independent multipliers for the legs that start within the horizon,
        `uniform_multiplier_points`; the last leg's multiplier holds after it.
    alpha, kappa
        Scaling of the state sigma points (`state_sigma_points`).
    dt_s, horizon_s, max_dt_s
        Steps and horizon of the simulation (`simulate_plan_to_eod`).
    bounds, bounds_probability
        How the bounds are made (`EodDistribution`).

    Returns
    -------
    EodDistribution
        With `(2n+1) x (number of load points)` samples; `criterion` from the mean state under
        the mean load (the first sample).
    """
    _check_choice('load_sigma', load_sigma, LOAD_SIGMA)
    future = _plan_from(plan, t_s, plan_time_s)
    u = _uncertainty(plan, uncertainty)
    states, w_state = state_sigma_points(model, x, p, alpha=alpha, kappa=kappa)
    n_cols = _relevant_legs(future, horizon_s) if load_sigma == 'per_leg' else 1
    load_points, w_load = uniform_multiplier_points(u, n_cols)
    n_s, n_l = len(states), len(load_points)
    rows_x = np.repeat(states, n_l, axis=0)              # row = i * n_l + j
    rows_m = np.tile(load_points, (n_s, 1))
    weights = np.outer(w_state, w_load).ravel()
    sim = simulate_plan_to_eod(model, rows_x, future, multipliers=rows_m, v_eod_v=v_eod_v,
                               soc_floor=soc_floor, dt_s=dt_s, horizon_s=horizon_s,
                               max_dt_s=max_dt_s)
    sigma_bounds = None
    if bounds == 'sigma' and np.all(np.isfinite(sim.time_to_eod_s)):
        c_state = state_sigma_scale(model.n_states, alpha, kappa)
        z = NormalDist().inv_cdf(0.5 * (1.0 + bounds_probability))
        spread = abs(float(load_points[1, 0]) - 1.0) if n_l > 1 else 0.0
        load_scale = bounds_probability * u / spread if spread > 0 else 0.0
        sigma_bounds = sigma_point_bounds(sim.time_to_eod_s, n_s, z / c_state, load_scale)
    return summarize_eod(t_s, sim.time_to_eod_s, weights, sim.criteria, method=method,
                         criterion=sim.criteria[0], horizon_s=horizon_s, bounds=bounds,
                         bounds_probability=bounds_probability, sigma_bounds=sigma_bounds,
                         n_steps=sim.n_steps, **_future_load(future))


def predict_monte_carlo(model: BatteryModel, x: ArrayLike, p: ArrayLike, plan: FlightPlan, *,
                        t_s: float, v_eod_v: float, soc_floor: float = 0.0,
                        n_samples: int = 1000, rng: np.random.Generator | int = 0,
                        plan_time_s: float | None = None, uncertainty: float | None = None,
                        load_sigma: str = 'shared', dt_s: float = 1.0,
                        horizon_s: float = 3600.0, max_dt_s: float | None = None,
                        bounds: str = 'quantile',
                        bounds_probability: float = 0.95) -> EodDistribution:
    """Monte Carlo prediction: `n_samples` states `N(x, P)` (clamped) x uniform multipliers.

    The same simulation as `predict_unscented`, with equal weights. `rng` is a generator or a
    seed (default 0: reproducible). One more row, the mean state under the mean load, is
    simulated for `criterion` and is not part of the statistics (`n_simulations` counts it).
    `load_sigma='per_leg'` draws one multiplier per leg starting within the horizon.
    """
    _check_choice('load_sigma', load_sigma, LOAD_SIGMA)
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
            or n_samples < 1:
        msg = f'n_samples must be a whole number >= 1, got {n_samples!r}'
        raise ValueError(msg)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    xa, pa = _check_estimate(model, x, p)
    future = _plan_from(plan, t_s, plan_time_s)
    u = _uncertainty(plan, uncertainty)
    n_cols = _relevant_legs(future, horizon_s) if load_sigma == 'per_leg' else 1
    root = guarded_cholesky(pa)[0] if np.any(pa) else np.zeros_like(pa)
    states = model.clamp(xa + gen.standard_normal((n_samples, len(xa))) @ root.T)
    mult = gen.uniform(1.0 - u, 1.0 + u, size=(n_samples, n_cols))
    rows_x = np.concatenate([states, model.clamp(xa[None])])
    rows_m = np.concatenate([mult, np.ones((1, n_cols))])
    sim = simulate_plan_to_eod(model, rows_x, future, multipliers=rows_m, v_eod_v=v_eod_v,
                               soc_floor=soc_floor, dt_s=dt_s, horizon_s=horizon_s,
                               max_dt_s=max_dt_s)
    return summarize_eod(t_s, sim.time_to_eod_s[:-1], np.full(n_samples, 1.0 / n_samples),
                         sim.criteria[:-1], method='monte_carlo', criterion=sim.criteria[-1],
                         horizon_s=horizon_s, bounds=bounds,
                         bounds_probability=bounds_probability, n_simulations=n_samples + 1,
                         n_steps=sim.n_steps, **_future_load(future))


def recent_mean_load_plan(time_s: ArrayLike, load: ArrayLike, *, t_s: float,
                          window_s: float = 100.0, kind: str = KIND_CURRENT,
                          uncertainty: float = 0.0) -> FlightPlan:
    """A one-leg plan holding the time-weighted mean load of `(t_s - window_s, t_s]` (paper 002).

    `time_s`, `load` are the history (increasing times; load in A or W as `kind` says,
    discharge positive). The mean is the trapezoidal integral over the window divided by the
    span it covers (the plain mean of a single sample). Paper 002's baseline uses the current
    over 100 s; it lags throttle changes by about half a window.
    """
    if kind not in (KIND_CURRENT, KIND_POWER):
        msg = f"kind must be '{KIND_CURRENT}' or '{KIND_POWER}', got {kind!r}"
        raise ValueError(msg)
    if not (math.isfinite(window_s) and window_s > 0):
        msg = f'window_s must be a positive number, got {window_s!r}'
        raise ValueError(msg)
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(load, dtype=float)
    if t.shape != y.shape or t.ndim != 1:
        msg = f'time_s and load must be 1-D of the same length, got {t.shape}, {y.shape}'
        raise ValueError(msg)
    sel = (t > t_s - window_s) & (t <= t_s) & np.isfinite(y)
    if not sel.any():
        msg = f'no load sample in the window ({t_s - window_s}, {t_s}]'
        raise ValueError(msg)
    ts, ys = t[sel], y[sel]
    span = float(ts[-1] - ts[0])
    mean = float(np.trapezoid(ys, ts) / span) if span > 0 else float(np.mean(ys))
    leg = FlightLeg(duration_s=window_s, kind=kind, value=max(mean, 0.0),
                    name='recent_mean', note=f'mean {kind} over the last {window_s:g} s')
    return FlightPlan(legs=(leg,), uncertainty=uncertainty, after_last_leg='repeat',
                      name='recent_mean_load')


def predict_recent_mean_load(model: BatteryModel, x: ArrayLike, p: ArrayLike, *, t_s: float,
                             history_time_s: ArrayLike, history_load: ArrayLike,
                             v_eod_v: float, soc_floor: float = 0.0, kind: str = KIND_CURRENT,
                             window_s: float = 100.0, uncertainty: float = 0.0,
                             dt_s: float = 1.0, horizon_s: float = 3600.0,
                             max_dt_s: float | None = None, bounds: str = 'std',
                             bounds_probability: float = 0.95) -> EodDistribution:
    """Paper 002's baseline: the mean load of the last `window_s` held until EOD.

    The state's sigma points are simulated under that constant load (times the shared
    multiplier's points when `uncertainty` > 0), as `predict_unscented` does.
    """
    plan = recent_mean_load_plan(history_time_s, history_load, t_s=t_s, window_s=window_s,
                                 kind=kind, uncertainty=uncertainty)
    return predict_unscented(model, x, p, plan, t_s=t_s, plan_time_s=0.0, v_eod_v=v_eod_v,
                             soc_floor=soc_floor, dt_s=dt_s, horizon_s=horizon_s,
                             max_dt_s=max_dt_s, bounds=bounds,
                             bounds_probability=bounds_probability, method='recent_mean_load')
