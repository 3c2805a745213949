"""Offline evaluation of a recording: the nodes' core run over a whole file.

`evaluate(recording, battery, config)` runs `SocTracker` and `Prognoser` over the samples in
order, exactly as the estimator and prognoser nodes do (the prognoser at time t sees only data up
to t), and computes the accuracy metrics (SOC and voltage RMSE, EOD and RUL errors at lambda),
and per prediction method the prognostic metrics (`metrics`: alpha-lambda accuracy,
prognostic horizon, relative accuracy, calibration) under `metrics['prognostics']`. No ROS.
Definitions: docs/equations.md, Accuracy and prognostic metrics; the keys of `metrics.json`:
docs/formats.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.evaluation import metrics
from bhm_nodes.core.battery import Battery
from bhm_nodes.prognosis import EodDistribution, Prognoser, PrognoserConfig
from bhm_nodes.core.tracker import SocEstimate, SocTracker, TrackerConfig
from bhm_nodes.recordings.recording import Recording

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EvaluationConfig:
    """What to run: the tracker's and the prognoser's options."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    prognoser: PrognoserConfig = field(default_factory=PrognoserConfig)
    alpha: float = 0.3    # half-width of the accuracy cone of the prognostic metrics

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha) and 0.0 < self.alpha < 1.0):
            msg = f'alpha must be in (0, 1), got {self.alpha!r}'
            raise ValueError(msg)


@dataclass
class Evaluation:
    """Estimates and predictions over a recording, with their metrics."""

    t0_s: float
    estimates: list[SocEstimate]
    soc_true: FloatArray               # per estimate, NaN where unknown
    predictions: list[EodDistribution]
    skipped: list[tuple[float, str]]
    eod_true_s: float                  # from t0; NaN when the recording never reaches the cut-off
    v_eod_v: float
    metrics: dict[str, Any]
    state_names: tuple[str, ...] = ()   # of the filtered model (a joint estimator adds r0_scale)


def point_eod_s(prediction: EodDistribution) -> float:
    """The point prediction scored by the metrics: the EOD median.

    For the sampled methods the mean is the expectation over the load multiplier, and since EOD
    goes as 1/load a symmetric load uncertainty makes it later than the EOD at the expected load
    (by about u^2/3 of the RUL: +3 % for u = 0.3); the median is the EOD of the nominal state and
    load, the value paper 002's Fig. 13 draws. The other methods' median is their mean.
    """
    return prediction.eod_median_s


def _lambda_errors(predictions: list[EodDistribution], method: str, t0: float,
                   eod_true: float) -> tuple[dict[str, float | None], dict[str, float | None]]:
    rows = [p for p in predictions if p.method == method]
    points = metrics.at_lambdas([p.t_s - t0 for p in rows], [point_eod_s(p) - t0 for p in rows],
                                eod_true)
    eod = {str(lam): (None if pt is None or not math.isfinite(pt.eod_rel_error)
                      else pt.eod_rel_error) for lam, pt in points.items()}
    rul = {str(lam): (None if pt is None or not math.isfinite(pt.rul_rel_error)
                      else pt.rul_rel_error) for lam, pt in points.items()}
    return eod, rul


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def prognostic_summary(predictions: list[EodDistribution], method: str, *, t0_s: float,
                       eod_true_s: float, alpha: float = 0.3) -> dict[str, Any]:
    """The prognostic metrics of `method`'s predictions, as `metrics.json` holds them.

    `eod_true_s` is measured from `t0_s`, the first sample (prediction times are shifted to the
    same origin). The point prediction is the EOD median (`point_eod_s`); the bounds are
    `[eod_lower_s, eod_upper_s]`. Values that do not exist (no prediction yet, an EOD beyond
    the horizon in a mean) are None. Keys: `alpha`, `n_predictions` (made before the true EOD),
    `alpha_lambda` (per lambda key: `within`, `t_lambda_s`, `t_pred_s`, `rul_pred_s`,
    `rul_true_s`, `relative_error`), `relative_accuracy` (per lambda key),
    `cumulative_relative_accuracy`, `fraction_within_alpha` (inside the `(1 +/- alpha) RUL*`
    cone), `prognostic_horizon_s` and `prognostic_horizon_start_s` (Saxena's constant alpha
    bounds), `prognostic_horizon_cone_s` (the cone), `calibration` (fraction of the
    predictions whose bounds hold the true EOD).
    """
    rows = [p for p in predictions if p.method == method]
    t = np.array([p.t_s - t0_s for p in rows])
    eod = np.array([point_eod_s(p) - t0_s for p in rows])
    result = metrics.assess(
        t, eod, eod_true_s, eod_lower_s=[p.eod_lower_s - t0_s for p in rows],
        eod_upper_s=[p.eod_upper_s - t0_s for p in rows], alpha=alpha,
        lambdas=metrics.LAMBDAS)
    cone = metrics.prognostic_horizon(t, eod, eod_true_s, alpha=alpha, bounds='cone')
    points = {str(pt.lam): pt for pt in result.alpha_lambda}
    return {
        'alpha': alpha,
        'n_predictions': result.n_predictions,
        'alpha_lambda': {key: {
            'within': pt.within, 't_lambda_s': pt.t_lambda_s,
            't_pred_s': _finite_or_none(pt.t_pred_s),
            'rul_pred_s': _finite_or_none(pt.rul_pred_s),
            'rul_true_s': _finite_or_none(pt.rul_true_s),
            'relative_error': _finite_or_none(pt.relative_error)} for key, pt in points.items()},
        'relative_accuracy': {key: _finite_or_none(1.0 - abs(pt.relative_error))
                              for key, pt in points.items()},
        'cumulative_relative_accuracy': _finite_or_none(result.cumulative_relative_accuracy),
        'fraction_within_alpha': _finite_or_none(result.fraction_within_alpha),
        'prognostic_horizon_s': _finite_or_none(result.horizon.horizon_s),
        'prognostic_horizon_start_s': _finite_or_none(result.horizon.t_start_s),
        'prognostic_horizon_cone_s': _finite_or_none(cone.horizon_s),
        'calibration': _finite_or_none(result.calibration),
    }


def evaluate(recording: Recording, battery: Battery, config: EvaluationConfig, *,
             progress: Callable[[int], None] | None = None) -> Evaluation:
    """Run the estimator and the prognoser over `recording`; `progress(n)` per 1000 samples."""
    tracker = SocTracker(battery, config.tracker)
    prognoser = Prognoser(battery, config.prognoser)
    estimates: list[SocEstimate] = []
    truth: list[float] = []
    predictions: list[EodDistribution] = []
    skipped: list[tuple[float, str]] = []
    soc_true = recording.soc_true
    for k, sample in enumerate(recording.samples()):
        result = tracker.update(sample)
        if isinstance(result, SocEstimate):
            estimates.append(result)
            truth.append(float(soc_true[k]) if soc_true is not None else math.nan)
            predictions.extend(prognoser.update(result))
        else:
            skipped.append((result.t_s, result.reason))
        if progress is not None and k % 1000 == 999:
            progress(1000)
    if progress is not None:
        progress(len(recording) % 1000)
    if not estimates:
        msg = f'{recording.source}: no usable sample (first problem: {skipped[0][1]})'
        raise ValueError(msg)
    t0 = estimates[0].t_s
    t = np.array([e.t_s for e in estimates])
    v = np.array([e.voltage_v for e in estimates])
    eod_true = metrics.first_crossing(t, v, prognoser.v_eod_v) - t0
    soc = np.array([e.soc for e in estimates])
    true = np.array(truth)
    result_metrics: dict[str, Any] = {
        'samples': len(recording), 'estimates': len(estimates), 'skipped': len(skipped),
        'estimator': config.tracker.estimator, 'battery': battery.name,
        'voltage_rmse_v': metrics.rmse([e.voltage_pred_v for e in estimates], v),
        'soc_rmse': metrics.rmse(soc, true),
        'soc_max_abs_error': metrics.max_abs_error(soc, true),
        'soc_final': float(soc[-1]),
        'soc_true_final': float(true[-1]) if np.isfinite(true[-1]) else None,
        'eod_true_s': eod_true if math.isfinite(eod_true) else None,
        'v_eod_v': prognoser.v_eod_v,
        'reinitializations': tracker.reinitializations,
    }
    for key in ('soc_rmse', 'soc_max_abs_error', 'voltage_rmse_v'):
        if not math.isfinite(result_metrics[key]):
            result_metrics[key] = None
    methods = config.prognoser.methods
    if math.isfinite(eod_true) and eod_true > 0:
        per_method = {m: _lambda_errors(predictions, m, t0, eod_true) for m in methods}
        result_metrics['eod_rel_error'] = per_method[methods[0]][0]
        result_metrics['rul_rel_error'] = per_method[methods[0]][1]
        result_metrics['by_method'] = {m: {'eod_rel_error': e, 'rul_rel_error': r}
                                       for m, (e, r) in per_method.items()}
        result_metrics['prognostics'] = {
            m: prognostic_summary(predictions, m, t0_s=t0, eod_true_s=eod_true,
                                  alpha=config.alpha) for m in methods}
    else:
        empty = {str(lam): None for lam in metrics.LAMBDAS}
        result_metrics['eod_rel_error'] = dict(empty)
        result_metrics['rul_rel_error'] = dict(empty)
        result_metrics['prognostics'] = {}
    result_metrics['alpha'] = config.alpha
    result_metrics['method'] = methods[0]
    return Evaluation(t0_s=t0, estimates=estimates, soc_true=true, predictions=predictions,
                      skipped=skipped, eod_true_s=eod_true, v_eod_v=prognoser.v_eod_v,
                      metrics=result_metrics, state_names=tracker.model.state_names)
