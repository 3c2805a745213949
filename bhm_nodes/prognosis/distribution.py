"""The one result of every EOD predictor: `EodDistribution`, and the weighted statistics that make it.

Times are seconds on the clock of the estimate (`t_s`). A sample that reaches no EOD within the
horizon has EOD `inf` ("not reached"), in the samples, the statistics, the messages and the
metrics alike, never NaN or a made-up number.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from statistics import NormalDist

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

BOUNDS = ('std', 'quantile', 'sigma')
CRITERIA = ('none', 'voltage', 'soc')   # index = the code used inside the simulation loop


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

    What every predictor returns (`bhm_nodes.prognosis.predictors`). Mean and standard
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

    `eod` holds the samples of `UnscentedPredictor`, row `i * n_l + j` for state point `i` and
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
                msg = "bounds='sigma' needs the sigma-point bounds (the unscented predictor makes them)"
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
