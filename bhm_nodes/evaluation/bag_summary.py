"""Summary of a recorded run: SOC accuracy against the truth and EOD predictions against the
true EOD, read from the bag the recorder wrote (no ROS needed).

The true EOD is the first time the measured voltage falls to the cut-off; times are measured from
the first sample of the recording, as papers 001 and 002 report them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhm_nodes.evaluation import metrics
from bhm_nodes.recordings.bags import BagReader
from bhm_nodes.recordings.recording import RecordingError, stamp_to_s, typestore


@dataclass
class RunSummary:
    """What a run produced and how accurate it was."""

    n_samples: int
    n_estimates: int
    n_predictions: int
    n_diagnostics: int
    duration_s: float
    estimator: str
    soc_rmse: float
    soc_max_abs_error: float
    soc_final_error: float
    eod_true_s: float
    # method -> list of (t_s, eod_s, lower_s, upper_s), times from the recording's start
    predictions: dict[str, list[tuple[float, float, float, float]]] = field(default_factory=dict)

    def lambda_points(self, method: str) -> dict[float, metrics.LambdaPoint | None]:
        """The prediction of `method` assessed at lambda = 0.25, 0.5, 0.75."""
        rows = self.predictions.get(method, [])
        return metrics.at_lambdas([r[0] for r in rows], [r[1] for r in rows], self.eod_true_s)

    def format(self) -> str:
        """A short human-readable report."""
        lines = [
            f'samples {self.n_samples}, estimates {self.n_estimates} ({self.estimator}), '
            f'EOD predictions {self.n_predictions}, diagnostics {self.n_diagnostics}, '
            f'flight {self.duration_s:.1f} s',
            f'SOC RMSE {100 * self.soc_rmse:.2f} %, max error {100 * self.soc_max_abs_error:.2f} %,'
            f' final SOC error {100 * self.soc_final_error:+.2f} %',
            f'true EOD (voltage reaches the cut-off) at {self.eod_true_s:.1f} s',
        ]
        for method, rows in self.predictions.items():
            lines.append(f'{method}:')
            for lam, point in self.lambda_points(method).items():
                if point is None:
                    lines.append(f'  lambda {lam:.2f}: no prediction yet')
                    continue
                lines.append(
                    f'  lambda {lam:.2f} (predicted at {point.t_pred_s:6.1f} s): EOD '
                    f'{point.eod_pred_s:7.1f} s, error {point.eod_pred_s - point.eod_true_s:+7.1f} s '
                    f'({100 * point.eod_rel_error:+.1f} % of EOD, '
                    f'{100 * point.rul_rel_error:+.1f} % of RUL)')
        return '\n'.join(lines)


def summarize_bag(path: str | Path, *, namespace: str = '', v_eod_v: float) -> RunSummary:
    """Summarize the run recorded in bag `path` for the battery in `namespace` (a bag its
    recorder never closed: up to its last flushed chunk)."""
    path = Path(path)
    ns = namespace.rstrip('/')
    names = {f'{ns}/battery/state': 'sensor', f'{ns}/truth/battery_state': 'truth',
             f'{ns}/bhm/soc': 'socs', f'{ns}/bhm/eod': 'eods', '/diagnostics': 'diags'}
    found: dict[str, list[Any]] = {kind: [] for kind in names.values()}
    try:
        with BagReader(path, store=typestore()) as reader:
            for topic, _, msg in reader.messages(names):
                found[names[topic]].append(msg)
    except Exception as err:
        msg = f'cannot read run bag {str(path)!r}: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    sensor, truth, socs, eods, diags = (found[k] for k in ('sensor', 'truth', 'socs', 'eods',
                                                           'diags'))
    if not sensor or not socs:
        msg = (f'{path}: the run has {len(sensor)} samples and {len(socs)} SOC estimates under '
               f'{ns or "/"}; nothing to summarize')
        raise RecordingError(msg)
    t_sensor = np.array([stamp_to_s(m.header.stamp) for m in sensor])
    order = np.argsort(t_sensor, kind='stable')
    t_sensor = t_sensor[order]
    v_sensor = np.array([m.voltage for m in sensor])[order]
    t0 = float(t_sensor[0])
    truth_by_t = {stamp_to_s(m.header.stamp): float(m.percentage) for m in truth}
    t_est = np.array([stamp_to_s(m.header.stamp) for m in socs])
    soc_est = np.array([m.soc for m in socs])
    soc_true = np.array([truth_by_t.get(t, math.nan) for t in t_est])
    err = soc_est - soc_true
    finite = np.flatnonzero(np.isfinite(err))
    predictions: dict[str, list[tuple[float, float, float, float]]] = {}
    for m in eods:
        predictions.setdefault(m.method, []).append(
            (stamp_to_s(m.header.stamp) - t0, m.eod_median_s - t0, m.eod_lower_s - t0,
             m.eod_upper_s - t0))
    return RunSummary(
        n_samples=len(sensor), n_estimates=len(socs), n_predictions=len(eods),
        n_diagnostics=len(diags), duration_s=float(t_sensor[-1] - t0),
        estimator=str(socs[-1].estimator),
        soc_rmse=metrics.rmse(soc_est, soc_true),
        soc_max_abs_error=metrics.max_abs_error(soc_est, soc_true),
        soc_final_error=float(err[finite[-1]]) if finite.size else math.nan,
        eod_true_s=metrics.first_crossing(t_sensor, v_sensor, v_eod_v) - t0,
        predictions=predictions)
