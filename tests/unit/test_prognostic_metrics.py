"""Prognostic metrics on hand-made prediction series (Saxena et al. 2010; docs/equations.md)."""
from __future__ import annotations

from collections.abc import Callable
import math

import numpy as np
import pytest

from bhm_nodes.evaluation.metrics import (
    alpha_lambda_accuracy, assess, calibration, prognostic_horizon, relative_accuracy,
    within_alpha)

# True EOD 1000 s; predictions every 200 s converging on it (the last one made at EOD).
T = np.array([0.0, 200.0, 400.0, 600.0, 800.0, 1000.0])
EOD = np.array([1500.0, 1250.0, 1100.0, 1050.0, 1010.0, 1000.0])
LOWER = np.array([900.0, 1100.0, 950.0, 1000.0, 990.0, 1000.0])
UPPER = np.array([1600.0, 1400.0, 1200.0, 1100.0, 1020.0, 1000.0])
# |EOD - EOD*| = 500, 250, 100, 50, 10, 0 against RUL* = 1000, 800, 600, 400, 200, 0.


def test_relative_accuracy_by_hand() -> None:
    ra = relative_accuracy(T, EOD, 1000.0)
    assert ra[:5] == pytest.approx([0.5, 1 - 250 / 800, 1 - 100 / 600, 0.875, 0.95])
    assert math.isnan(ra[5])            # no RUL left to judge


def test_within_the_alpha_cone_by_hand() -> None:
    assert within_alpha(T, EOD, 1000.0, alpha=0.3).tolist() == [
        False, False, True, True, True, False]
    # 250 s off with 800 s left: inside a 0.35 cone, not a 0.3 one.
    assert within_alpha(T, EOD, 1000.0, alpha=0.35)[1]


def test_alpha_lambda_accuracy_by_hand() -> None:
    half = alpha_lambda_accuracy(T, EOD, 1000.0, lam=0.5)
    assert half.t_lambda_s == 500.0 and half.t_pred_s == 400.0     # the last one made by then
    assert half.rul_pred_s == 700.0 and half.rul_true_s == 600.0
    assert half.within and half.relative_error == pytest.approx(1 / 6)
    quarter = alpha_lambda_accuracy(T, EOD, 1000.0, lam=0.25)
    assert quarter.t_pred_s == 200.0 and not quarter.within
    assert quarter.relative_error == pytest.approx(250 / 800)
    late_start = alpha_lambda_accuracy(T + 300.0, EOD + 300.0, 1300.0, lam=0.1, t0_s=0.0)
    assert math.isnan(late_start.t_pred_s) and not late_start.within    # nothing by t_lambda


def test_prognostic_horizon_by_hand() -> None:
    cone = prognostic_horizon(T, EOD, 1000.0, alpha=0.3, bounds='cone')
    assert cone.t_start_s == 400.0 and cone.horizon_s == 600.0
    constant = prognostic_horizon(T, EOD, 1000.0, alpha=0.3, bounds='constant')
    assert constant.t_start_s == 200.0 and constant.horizon_s == 800.0    # 250 <= 0.3 x 1000
    # A prediction that leaves the bounds again restarts the horizon after it.
    wobble = EOD.copy()
    wobble[3] = 1300.0
    assert prognostic_horizon(T, wobble, 1000.0, bounds='cone').t_start_s == 800.0
    # The last prediction outside (beyond the horizon, inf): no prognostic horizon.
    lost = EOD.copy()
    lost[4] = math.inf
    ph = prognostic_horizon(T, lost, 1000.0, bounds='cone')
    assert math.isnan(ph.t_start_s) and math.isnan(ph.horizon_s)


def test_calibration_by_hand() -> None:
    # Bounds hold the truth at 0, 400, 600, 800 s, miss it at 200 s; 1000 s is at EOD.
    assert calibration(LOWER, UPPER, 1000.0, t_pred_s=T) == pytest.approx(4 / 5)
    assert calibration(LOWER, UPPER, 1000.0) == pytest.approx(5 / 6)
    assert calibration(LOWER, np.full(6, math.inf), 1000.0) == pytest.approx(5 / 6)
    assert math.isnan(calibration(LOWER[:1], UPPER[:1], 1000.0, t_pred_s=[2000.0]))


def test_assess_gathers_everything() -> None:
    a = assess(T, EOD, 1000.0, eod_lower_s=LOWER, eod_upper_s=UPPER, horizon_bounds='cone')
    assert a.n_predictions == 5
    assert a.fraction_within_alpha == pytest.approx(3 / 5)
    assert a.cumulative_relative_accuracy == pytest.approx(
        np.mean([0.5, 1 - 250 / 800, 1 - 100 / 600, 0.875, 0.95]))
    assert [p.within for p in a.alpha_lambda] == [False, True, True]    # 0.25, 0.5, 0.75
    assert a.horizon.horizon_s == 600.0 and a.calibration == pytest.approx(0.8)
    assert math.isnan(assess(T, EOD, 1000.0).calibration)


def test_a_prediction_beyond_the_horizon_is_never_accurate() -> None:
    eod = EOD.copy()
    eod[2] = math.inf
    assert relative_accuracy(T, eod, 1000.0)[2] == -math.inf
    assert not within_alpha(T, eod, 1000.0)[2]


@pytest.mark.parametrize('call, match', [
    (lambda: relative_accuracy(T, EOD[:3], 1000.0), 'same length'),
    (lambda: relative_accuracy(T[::-1], EOD, 1000.0), 'increasing order'),
    (lambda: relative_accuracy(T, np.full(6, np.nan), 1000.0), 'must not be NaN'),
    (lambda: within_alpha(T, EOD, 1000.0, alpha=1.5), r'alpha must be in \(0, 1\)'),
    (lambda: alpha_lambda_accuracy(T, EOD, 1000.0, lam=1.0), r'lam must be in \[0, 1\)'),
    (lambda: prognostic_horizon(T, EOD, 1000.0, bounds='band'), 'bounds must be one of'),
    (lambda: calibration(UPPER, LOWER, 1000.0), 'lower <= upper'),
    (lambda: relative_accuracy(T, EOD, math.inf), 'eod_true_s must be finite'),
])
def test_invalid_inputs(call: Callable[[], object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()
