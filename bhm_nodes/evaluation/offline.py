"""Offline evaluation of a recording: the nodes' core run over a whole file.

`evaluate(recording, battery, config)` runs `SocTracker` and `Prognoser` over the samples in
order (of a `Recording`, or of its chunks as `iter_recording` reads them, in bounded memory),
exactly as the estimator and prognoser nodes do (the prognoser at time t sees only data up to
t), and computes the accuracy metrics (SOC and voltage RMSE, EOD and RUL errors at lambda),
and per prediction method the prognostic metrics (`metrics`: alpha-lambda accuracy,
prognostic horizon, relative accuracy, calibration) under `metrics['prognostics']`. No ROS.
Definitions: docs/equations.md, Accuracy and prognostic metrics; the keys of `metrics.json`:
docs/formats.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Protocol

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


class EstimateSink(Protocol):
    """Where `evaluate` hands every estimate as it is made (the estimates CSV of bhm-evaluate)."""

    def begin(self, t0_s: float, state_names: tuple[str, ...]) -> None:
        """Before the first estimate: its time, and the names of the filter state."""

    def add(self, estimate: SocEstimate, soc_true: float) -> None:
        """One estimate and the true SOC at its sample (NaN if unknown)."""


@dataclass
class EstimateSeries:
    """The estimates thinned to at most `limit` points, evenly in sample order (for plots).

    Every `stride`-th estimate is kept; when `limit` is passed, every other kept point goes
    and the stride doubles, so a long recording is drawn from a bounded number of points.
    """

    limit: int = 20000
    stride: int = 1
    t_s: FloatArray = field(default_factory=lambda: np.empty(0))
    soc: FloatArray = field(default_factory=lambda: np.empty(0))
    soc_std: FloatArray = field(default_factory=lambda: np.empty(0))
    soc_true: FloatArray = field(default_factory=lambda: np.empty(0))
    seen: int = 0

    def add(self, t_s: FloatArray, soc: FloatArray, soc_std: FloatArray,
            soc_true: FloatArray) -> None:
        """Offer the next estimates, in order (those on the stride are kept)."""
        keep = np.flatnonzero((self.seen + np.arange(len(t_s))) % self.stride == 0)
        self.seen += len(t_s)
        self.t_s = np.concatenate([self.t_s, t_s[keep]])
        self.soc = np.concatenate([self.soc, soc[keep]])
        self.soc_std = np.concatenate([self.soc_std, soc_std[keep]])
        self.soc_true = np.concatenate([self.soc_true, soc_true[keep]])
        while len(self.t_s) > self.limit:   # the kept points are multiples of the stride from 0
            self.t_s, self.soc = self.t_s[::2], self.soc[::2]
            self.soc_std, self.soc_true = self.soc_std[::2], self.soc_true[::2]
            self.stride *= 2

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """`(t_s, soc, soc_std, soc_true)` as arrays."""
        return self.t_s, self.soc, self.soc_std, self.soc_true


class _Accumulated:
    """What the metrics need of the estimates, accumulated a block of estimates at a time
    (vectorized: the per-sample loop only appends a tuple): the running sums of the SOC and
    voltage errors over the pairs where both are finite, the first cut-off crossing, the series
    for the plots."""

    BLOCK = 4096

    def __init__(self, v_eod_v: float, series: EstimateSeries) -> None:
        self.v_eod_v = v_eod_v
        self.series = series
        self.soc_n = self.v_n = 0
        self.soc_sq = self.soc_max = self.v_sq = 0.0
        self.eod_crossing_s = math.nan   # stamp of the first estimate at or below the cut-off

    def add(self, rows: list[tuple[float, float, float, float, float, float]]) -> None:
        """Rows of `(t_s, soc, soc_std, voltage_pred_v, voltage_v, soc_true)`."""
        if not rows:
            return
        t, soc, std, v_pred, v, truth = np.array(rows, dtype=float).T
        d = (soc - truth)[np.isfinite(soc - truth)]
        if d.size:
            self.soc_n += d.size
            self.soc_sq += float(np.sum(d * d))
            self.soc_max = max(self.soc_max, float(np.max(np.abs(d))))
        d = (v_pred - v)[np.isfinite(v_pred - v)]
        self.v_n += d.size
        self.v_sq += float(np.sum(d * d))
        if math.isnan(self.eod_crossing_s):
            below = np.flatnonzero(v <= self.v_eod_v)
            if below.size:
                self.eod_crossing_s = float(t[below[0]])
        self.series.add(t, soc, std, truth)


@dataclass
class Evaluation:
    """Estimates and predictions over a recording, with their metrics."""

    t0_s: float
    estimates: list[SocEstimate]       # empty unless kept (`evaluate`'s keep_estimates)
    soc_true: FloatArray               # per kept estimate, NaN where unknown
    predictions: list[EodDistribution]
    skipped: list[tuple[float, str]]   # the first MAX_SKIPPED_LISTED (metrics: how many)
    eod_true_s: float                  # from t0; NaN when the recording never reaches the cut-off
    v_eod_v: float
    metrics: dict[str, Any]
    state_names: tuple[str, ...] = ()   # of the filtered model (a joint estimator adds r0_scale)
    series: EstimateSeries = field(default_factory=EstimateSeries)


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


def _rmse(sum_sq: float, n: int) -> float | None:
    return math.sqrt(sum_sq / n) if n else None


# Skipped samples listed in an Evaluation (all are counted): the first ones tell the story.
MAX_SKIPPED_LISTED = 1000


def evaluate(recording: Recording | Iterable[Recording], battery: Battery,
             config: EvaluationConfig, *, progress: Callable[[int], None] | None = None,
             sink: EstimateSink | None = None, keep_estimates: bool = True,
             series_points: int = 20000) -> Evaluation:
    """Run the estimator and the prognoser over `recording`; `progress(n)` per 1000 samples.

    `recording` is a `Recording` or its chunks in order (`iter_recording`): the samples are
    processed as they come, so memory stays bounded when the estimates go to `sink` and are not
    kept (`keep_estimates=False`; `Evaluation.estimates` and `soc_true` are then empty). The
    metrics are accumulated as the estimates come; `Evaluation.series` holds at most
    `series_points` of them for plots; the predictions (one per method and period) are kept.
    """
    chunks = [recording] if isinstance(recording, Recording) else recording
    tracker = SocTracker(battery, config.tracker)
    prognoser = Prognoser(battery, config.prognoser)
    v_eod = prognoser.v_eod_v
    estimates: list[SocEstimate] = []
    truth: list[float] = []
    predictions: list[EodDistribution] = []
    skipped: list[tuple[float, str]] = []
    series = EstimateSeries(limit=series_points)
    accumulated = _Accumulated(v_eod, series)
    rows: list[tuple[float, float, float, float, float, float]] = []
    n_samples = n_estimates = n_skipped = 0
    t0 = math.nan
    last: SocEstimate | None = None
    last_truth = math.nan
    source = ''
    for chunk in chunks:
        source = source or chunk.source
        soc_true = chunk.soc_true
        for k, sample in enumerate(chunk.samples()):
            result = tracker.update(sample)
            if isinstance(result, SocEstimate):
                last_truth = float(soc_true[k]) if soc_true is not None else math.nan
                if last is None:
                    t0 = result.t_s
                    if sink is not None:
                        sink.begin(t0, tracker.model.state_names)
                last = result
                n_estimates += 1
                rows.append((result.t_s, result.soc, result.soc_std, result.voltage_pred_v,
                             result.voltage_v, last_truth))
                if len(rows) == accumulated.BLOCK:
                    accumulated.add(rows)
                    rows = []
                if sink is not None:
                    sink.add(result, last_truth)
                if keep_estimates:
                    estimates.append(result)
                    truth.append(last_truth)
                predictions.extend(prognoser.update(result))
            else:
                n_skipped += 1
                if len(skipped) < MAX_SKIPPED_LISTED:
                    skipped.append((result.t_s, result.reason))
            n_samples += 1
            if progress is not None and n_samples % 1000 == 0:
                progress(1000)
    accumulated.add(rows)
    eod_true = accumulated.eod_crossing_s - t0
    if progress is not None:
        progress(n_samples % 1000)
    if last is None:
        first = skipped[0][1] if skipped else 'the recording is empty'
        msg = f'{source}: no usable sample (first problem: {first})'
        raise ValueError(msg)
    result_metrics: dict[str, Any] = {
        'samples': n_samples, 'estimates': n_estimates, 'skipped': n_skipped,
        'estimator': config.tracker.estimator, 'battery': battery.name,
        'voltage_rmse_v': _rmse(accumulated.v_sq, accumulated.v_n),
        'soc_rmse': _rmse(accumulated.soc_sq, accumulated.soc_n),
        'soc_max_abs_error': accumulated.soc_max if accumulated.soc_n else None,
        'soc_final': float(last.soc),
        'soc_true_final': last_truth if math.isfinite(last_truth) else None,
        'eod_true_s': eod_true if math.isfinite(eod_true) else None,
        'v_eod_v': v_eod,
        'reinitializations': tracker.reinitializations,
    }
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
    return Evaluation(t0_s=t0, estimates=estimates, soc_true=np.array(truth),
                      predictions=predictions, skipped=skipped, eod_true_s=eod_true,
                      v_eod_v=v_eod, metrics=result_metrics,
                      state_names=tracker.model.state_names, series=series)
