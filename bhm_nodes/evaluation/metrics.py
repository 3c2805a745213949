"""Accuracy and prognostic metrics of SOC estimates and EOD predictions (docs/equations.md,
Accuracy and prognostic metrics).

Accuracy: RMSE and maximum error of the SOC (paper 001 eqs 2.5-2.6), and the EOD error of the
prediction made at lambda of the flight (`at_lambdas`).

Prognostic metrics of a series of EOD predictions against the true EOD, after Saxena et al. ("Metrics for offline evaluation of prognostic performance", 2010), as
paper 002 section 5 applies them. A prediction made at `t` of EOD `e` has the RUL `e - t`; the
true RUL at `t` is `RUL*(t) = EOD* - t`. Only predictions made before the true EOD are judged
(the RUL is not defined after it). Times are seconds on one clock, `t0_s` the start of the
flight. A prediction beyond the horizon (EOD `inf`) is a valid input: it is never accurate.

- Relative accuracy: `RA = 1 - |RUL*(t) - RUL(t)| / RUL*(t)`; its mean over the predictions is
  the cumulative relative accuracy.
- alpha-lambda accuracy: at `t_lambda = t0 + lambda (EOD* - t0)`, is the RUL of the last
  prediction made at or before `t_lambda` within `(1 +/- alpha) RUL*` (judged at the time it was
  made, as `at_lambdas` picks it)?
- Prognostic horizon: `EOD* - t_start`, with `t_start` the earliest prediction time from which
  every later prediction stays within the alpha bounds: either the constant band
  `RUL* +/- alpha (EOD* - t0)` (`bounds='constant'`, Saxena's alpha bounds, a fraction of the
  true life) or the shrinking cone `(1 +/- alpha) RUL*` (`bounds='cone'`, paper 002's Fig. 13).
- Calibration: the fraction of predictions whose bounds `[lower, upper]` contain the true EOD.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

LAMBDAS = (0.25, 0.5, 0.75)
FloatArray = NDArray[np.float64]


def rmse(estimate: ArrayLike, truth: ArrayLike) -> float:
    """Root-mean-square error over the pairs where both are finite (NaN if there are none)."""
    e, t = np.asarray(estimate, dtype=float), np.asarray(truth, dtype=float)
    ok = np.isfinite(e) & np.isfinite(t)
    return float(np.sqrt(np.mean((e[ok] - t[ok]) ** 2))) if ok.any() else math.nan


def max_abs_error(estimate: ArrayLike, truth: ArrayLike) -> float:
    """Largest absolute error over the pairs where both are finite (NaN if there are none)."""
    e, t = np.asarray(estimate, dtype=float), np.asarray(truth, dtype=float)
    ok = np.isfinite(e) & np.isfinite(t)
    return float(np.max(np.abs(e[ok] - t[ok]))) if ok.any() else math.nan


def first_crossing(time_s: ArrayLike, value: ArrayLike, level: float) -> float:
    """First time `value` falls to `level` or below (NaN if it never does)."""
    t, v = np.asarray(time_s, dtype=float), np.asarray(value, dtype=float)
    below = np.flatnonzero(v <= level)
    return float(t[below[0]]) if below.size else math.nan


@dataclass(frozen=True)
class LambdaPoint:
    """The prediction assessed at one lambda of the flight (times from the recording's start)."""

    lam: float
    t_pred_s: float         # when the assessed prediction was made
    eod_pred_s: float
    eod_true_s: float

    @property
    def eod_rel_error(self) -> float:
        """(EOD predicted - EOD true) / EOD true."""
        return (self.eod_pred_s - self.eod_true_s) / self.eod_true_s

    @property
    def rul_rel_error(self) -> float:
        """(RUL predicted - RUL true) / RUL true, RUL measured from the prediction time."""
        rul_true = self.eod_true_s - self.t_pred_s
        return (self.eod_pred_s - self.eod_true_s) / rul_true if rul_true > 0 else math.nan


def at_lambdas(pred_time_s: ArrayLike, pred_eod_s: ArrayLike, eod_true_s: float,
               lambdas: tuple[float, ...] = LAMBDAS) -> dict[float, LambdaPoint | None]:
    """The last prediction made at or before `lam * eod_true_s`, for each lambda.

    Times are seconds from the recording's start. None where no prediction was made yet.
    """
    t, eod = np.asarray(pred_time_s, dtype=float), np.asarray(pred_eod_s, dtype=float)
    out: dict[float, LambdaPoint | None] = {}
    for lam in lambdas:
        idx = np.flatnonzero(t <= lam * eod_true_s)
        out[lam] = (LambdaPoint(lam, float(t[idx[-1]]), float(eod[idx[-1]]), eod_true_s)
                    if idx.size else None)
    return out


HORIZON_BOUNDS = ('constant', 'cone')


def _series(t_pred_s: ArrayLike, eod_pred_s: ArrayLike,
            eod_true_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Validated prediction times and EODs, and the true RUL at each prediction."""
    t = np.asarray(t_pred_s, dtype=float)
    e = np.asarray(eod_pred_s, dtype=float)
    if t.ndim != 1 or t.shape != e.shape:
        msg = f't_pred_s and eod_pred_s must be 1-D of the same length, got {t.shape}, {e.shape}'
        raise ValueError(msg)
    if not np.all(np.isfinite(t)):
        msg = 'prediction times must be finite'
        raise ValueError(msg)
    if np.any(np.diff(t) < 0):
        msg = 'prediction times must be in increasing order'
        raise ValueError(msg)
    if np.any(np.isnan(e)):
        msg = 'predicted EODs must not be NaN (use inf for beyond the horizon)'
        raise ValueError(msg)
    if not math.isfinite(eod_true_s):
        msg = f'eod_true_s must be finite, got {eod_true_s!r}'
        raise ValueError(msg)
    return t, e, eod_true_s - t


def _check_alpha(alpha: float) -> None:
    if not (math.isfinite(alpha) and 0 < alpha < 1):
        msg = f'alpha must be in (0, 1), got {alpha!r}'
        raise ValueError(msg)


def relative_accuracy(t_pred_s: ArrayLike, eod_pred_s: ArrayLike,
                      eod_true_s: float) -> FloatArray:
    """`1 - |RUL* - RUL| / RUL*` of each prediction; NaN at or after the true EOD."""
    t, e, rul_true = _series(t_pred_s, eod_pred_s, eod_true_s)
    before = rul_true > 0
    out = np.full(t.shape, np.nan)
    out[before] = 1.0 - np.abs(e[before] - eod_true_s) / rul_true[before]
    return out


def within_alpha(t_pred_s: ArrayLike, eod_pred_s: ArrayLike, eod_true_s: float, *,
                 alpha: float = 0.3) -> NDArray[np.bool_]:
    """True where the predicted RUL is within `(1 +/- alpha) RUL*` (False at or after EOD*)."""
    _check_alpha(alpha)
    t, e, rul_true = _series(t_pred_s, eod_pred_s, eod_true_s)
    before = rul_true > 0
    out = np.zeros(t.shape, dtype=bool)
    out[before] = np.abs(e[before] - eod_true_s) <= alpha * rul_true[before]
    return out


@dataclass(frozen=True)
class AlphaLambdaPoint:
    """The alpha-lambda test at one lambda; NaN times where no prediction was made by then."""

    lam: float
    alpha: float
    t_lambda_s: float
    t_pred_s: float
    rul_pred_s: float
    rul_true_s: float

    @property
    def within(self) -> bool:
        """True when the RUL is within `(1 +/- alpha) RUL*` (False without a prediction)."""
        if math.isnan(self.t_pred_s) or not self.rul_true_s > 0:
            return False
        return abs(self.rul_pred_s - self.rul_true_s) <= self.alpha * self.rul_true_s

    @property
    def relative_error(self) -> float:
        """`(RUL - RUL*) / RUL*`; NaN without a prediction."""
        if math.isnan(self.t_pred_s) or not self.rul_true_s > 0:
            return math.nan
        return (self.rul_pred_s - self.rul_true_s) / self.rul_true_s


def alpha_lambda_accuracy(t_pred_s: ArrayLike, eod_pred_s: ArrayLike, eod_true_s: float, *,
                          lam: float, alpha: float = 0.3, t0_s: float = 0.0) -> AlphaLambdaPoint:
    """The alpha-lambda test at `t_lambda = t0 + lam (EOD* - t0)` (see the module docstring)."""
    _check_alpha(alpha)
    if not (math.isfinite(lam) and 0 <= lam < 1):
        msg = f'lam must be in [0, 1), got {lam!r}'
        raise ValueError(msg)
    t, e, _ = _series(t_pred_s, eod_pred_s, eod_true_s)
    if not eod_true_s > t0_s:
        msg = f'eod_true_s ({eod_true_s}) must be after t0_s ({t0_s})'
        raise ValueError(msg)
    t_lambda = t0_s + lam * (eod_true_s - t0_s)
    idx = np.flatnonzero(t <= t_lambda + 1e-9)
    if not idx.size:
        return AlphaLambdaPoint(lam, alpha, t_lambda, math.nan, math.nan, math.nan)
    k = int(idx[-1])
    return AlphaLambdaPoint(lam, alpha, t_lambda, float(t[k]), float(e[k] - t[k]),
                            float(eod_true_s - t[k]))


@dataclass(frozen=True)
class PrognosticHorizon:
    """Start and length of the prognostic horizon; NaN when the last prediction is outside."""

    t_start_s: float
    horizon_s: float
    bounds: str
    alpha: float


def prognostic_horizon(t_pred_s: ArrayLike, eod_pred_s: ArrayLike, eod_true_s: float, *,
                       alpha: float = 0.3, bounds: str = 'constant',
                       t0_s: float = 0.0) -> PrognosticHorizon:
    """Earliest time from which every prediction stays in the alpha bounds, and EOD* minus it.

    `bounds`: 'constant' (`|EOD - EOD*| <= alpha (EOD* - t0)`) or 'cone'
    (`|EOD - EOD*| <= alpha RUL*(t)`). Predictions at or after EOD* are ignored.
    """
    _check_alpha(alpha)
    if bounds not in HORIZON_BOUNDS:
        msg = f'bounds must be one of {HORIZON_BOUNDS}, got {bounds!r}'
        raise ValueError(msg)
    t, e, rul_true = _series(t_pred_s, eod_pred_s, eod_true_s)
    if not eod_true_s > t0_s:
        msg = f'eod_true_s ({eod_true_s}) must be after t0_s ({t0_s})'
        raise ValueError(msg)
    before = rul_true > 0
    t, e, rul_true = t[before], e[before], rul_true[before]
    half = alpha * (eod_true_s - t0_s) if bounds == 'constant' else alpha * rul_true
    ok = np.abs(e - eod_true_s) <= half
    if not ok.size or not ok[-1]:
        return PrognosticHorizon(math.nan, math.nan, bounds, alpha)
    bad = np.flatnonzero(~ok)
    first = int(bad[-1]) + 1 if bad.size else 0
    return PrognosticHorizon(float(t[first]), float(eod_true_s - t[first]), bounds, alpha)


def calibration(eod_lower_s: ArrayLike, eod_upper_s: ArrayLike, eod_true_s: float, *,
                t_pred_s: ArrayLike | None = None) -> float:
    """Fraction of predictions whose `[lower, upper]` holds the true EOD (NaN if none).

    With `t_pred_s`, only predictions made before the true EOD count.
    """
    lo = np.asarray(eod_lower_s, dtype=float)
    hi = np.asarray(eod_upper_s, dtype=float)
    if lo.ndim != 1 or lo.shape != hi.shape:
        msg = (f'eod_lower_s and eod_upper_s must be 1-D of the same length, got {lo.shape}, '
               f'{hi.shape}')
        raise ValueError(msg)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        msg = 'bounds must not be NaN and need lower <= upper'
        raise ValueError(msg)
    if not math.isfinite(eod_true_s):
        msg = f'eod_true_s must be finite, got {eod_true_s!r}'
        raise ValueError(msg)
    keep = np.ones(lo.shape, dtype=bool)
    if t_pred_s is not None:
        t = np.asarray(t_pred_s, dtype=float)
        if t.shape != lo.shape:
            msg = f't_pred_s must have the shape of the bounds {lo.shape}, got {t.shape}'
            raise ValueError(msg)
        keep = t < eod_true_s
    if not keep.any():
        return math.nan
    return float(np.mean((lo[keep] <= eod_true_s) & (eod_true_s <= hi[keep])))


@dataclass(frozen=True)
class PrognosticAssessment:
    """Every metric of a series of predictions against one true EOD."""

    eod_true_s: float
    alpha: float
    n_predictions: int                  # made before the true EOD
    fraction_within_alpha: float        # inside the (1 +/- alpha) RUL* cone
    cumulative_relative_accuracy: float
    alpha_lambda: tuple[AlphaLambdaPoint, ...]
    horizon: PrognosticHorizon
    calibration: float                  # NaN without bounds


def assess(t_pred_s: ArrayLike, eod_pred_s: ArrayLike, eod_true_s: float, *,
           eod_lower_s: ArrayLike | None = None, eod_upper_s: ArrayLike | None = None,
           alpha: float = 0.3, lambdas: tuple[float, ...] = (0.25, 0.5, 0.75),
           t0_s: float = 0.0, horizon_bounds: str = 'constant') -> PrognosticAssessment:
    """All the metrics of this module for one flight (point predictions `eod_pred_s`)."""
    t, _, rul_true = _series(t_pred_s, eod_pred_s, eod_true_s)
    before = rul_true > 0
    ra = relative_accuracy(t_pred_s, eod_pred_s, eod_true_s)[before]
    inside = within_alpha(t_pred_s, eod_pred_s, eod_true_s, alpha=alpha)[before]
    if (eod_lower_s is None) != (eod_upper_s is None):
        msg = 'give both eod_lower_s and eod_upper_s, or neither'
        raise ValueError(msg)
    cal = (math.nan if eod_lower_s is None or eod_upper_s is None
           else calibration(eod_lower_s, eod_upper_s, eod_true_s, t_pred_s=t))
    return PrognosticAssessment(
        eod_true_s=eod_true_s, alpha=alpha, n_predictions=int(before.sum()),
        fraction_within_alpha=float(inside.mean()) if inside.size else math.nan,
        cumulative_relative_accuracy=float(ra.mean()) if ra.size else math.nan,
        alpha_lambda=tuple(alpha_lambda_accuracy(t_pred_s, eod_pred_s, eod_true_s, lam=lam,
                                                 alpha=alpha, t0_s=t0_s) for lam in lambdas),
        horizon=prognostic_horizon(t_pred_s, eod_pred_s, eod_true_s, alpha=alpha,
                                   bounds=horizon_bounds, t0_s=t0_s),
        calibration=cal)
