"""Sigma points of the state estimate and of the future-load multipliers (docs/equations.md, EOD
prediction): the unscented transform's inputs, rows are points."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.core.estimators import guarded_cholesky, merwe_weights
from bhm_nodes.models import BatteryModel

FloatArray = NDArray[np.float64]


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
               f'reach 1 - {spread:.3f} <= 0: use the Monte Carlo predictor or fewer legs')
        raise ValueError(msg)
    eye = np.eye(n_legs)
    points = np.concatenate([np.ones((1, n_legs)), 1.0 + spread * eye, 1.0 - spread * eye])
    return points, wm


def check_estimate(model: BatteryModel, x: ArrayLike,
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
    xa, pa = check_estimate(model, x, p)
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
