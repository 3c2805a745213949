"""Accuracy metrics of SOC estimates and EOD predictions (paper 001 eqs 2.5-2.6, docs/equations.md)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

LAMBDAS = (0.25, 0.5, 0.75)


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
