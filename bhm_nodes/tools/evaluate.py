"""`bhm-evaluate`: run the estimator and prognoser core over a recording, offline.

FLIGHT_FILE is a bag, a CSV, a PX4 ULog (.ulg) or an ArduPilot DataFlash log (.bin); --instance
picks the battery of a flight log. In a bag, the battery is /battery/state or, in a run recorded
in a namespace (bhm-demo's /b1), the one <namespace>/battery/state; the truth (the true SOC as
`percentage`) is the truth/battery_state beside it, or --truth-topic.

Writes DIR/estimates.csv, DIR/predictions.csv, DIR/metrics.json (with the prognostic metrics of
every method under "prognostics", against the alpha cone) and plots (soc.png, soc_error.png,
rul.png: RUL and EOD predictions with their bounds in the alpha cone). A CSV or a bag
is read in chunks and the estimates written as they come, so memory stays bounded on long
recordings; a plot that cannot be drawn is skipped with a warning. With --compare, runs each
estimator and prints one table (end SOC, MAX and RMSE of the SOC error), writing each run to
DIR/<estimator>/. A progress bar goes to stderr when it is a terminal (not with --quiet).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery, BatteryFileError, load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.core.flight_plan import load_flight_plan
from bhm_nodes.core.input_checks import InputLimits, check_recording
from bhm_nodes.prognosis import METHOD_NAMES, PrognoserConfig
from bhm_nodes.core.tracker import TrackerConfig
from bhm_nodes.core.tracker import SocEstimate
from bhm_nodes.evaluation.offline import Evaluation, EvaluationConfig, evaluate, point_eod_s
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.recordings.recording import (CURRENT_SIGNS, DEFAULT_TOPIC, Recording,
                                            RecordingError, iter_recording)
from bhm_nodes.tools.cli import add_progress_option, make_parser, progress_bar

FloatArray = NDArray[np.float64]


class EstimatesCsv:
    """`estimates.csv` written as the estimates come (an `EstimateSink` of `evaluate`): one
    row per used sample, with the filter state in the model's state names. Written aside
    (`.part`) and renamed by `close(complete=True)`: a run that fails leaves no half file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.part = path.with_name(path.name + '.part')
        self.handle = self.part.open('w', newline='', encoding='utf-8')
        self.out = csv.writer(self.handle)
        self.t0_s = 0.0

    def begin(self, t0_s: float, state_names: tuple[str, ...]) -> None:
        self.t0_s = t0_s
        self.out.writerow(['time_s', 'soc', 'soc_std', 'voltage_pred_v', 'voltage_v',
                           'current_a', 'innovation_v', 'soc_true', 'status', 'status_message']
                          + [f'state_{name}' for name in state_names])

    def add(self, e: SocEstimate, truth: float) -> None:
        self.out.writerow([f'{e.t_s - self.t0_s:.6f}', f'{e.soc:.6f}', f'{e.soc_std:.6f}',
                           f'{e.voltage_pred_v:.5f}', f'{e.voltage_v:.5f}', f'{e.current_a:.4f}',
                           f'{e.innovation_v:.5f}', '' if math.isnan(truth) else f'{truth:.6f}',
                           e.status, e.status_message] + [f'{v:.6g}' for v in e.state])

    def close(self, *, complete: bool) -> None:
        self.handle.close()
        if complete:
            self.part.replace(self.path)
        else:
            self.part.unlink(missing_ok=True)


def write_predictions(path: Path, ev: Evaluation) -> None:
    """One row per prediction; times from the first sample; inf where a bound was not reached."""
    with path.open('w', newline='', encoding='utf-8') as handle:
        out = csv.writer(handle)
        out.writerow(['time_s', 'method', 'criterion', 'eod_s', 'eod_lower_s', 'eod_upper_s',
                      'rul_s', 'rul_true_s', 'n_simulations', 'n_reached', 'future_power_w',
                      'eod_median_s'])
        for p in ev.predictions:
            t = p.t_s - ev.t0_s
            rul_true = ev.eod_true_s - t if math.isfinite(ev.eod_true_s) else math.nan
            out.writerow([f'{t:.3f}', p.method, p.criterion, f'{p.eod_mean_s - ev.t0_s:.3f}',
                          f'{p.eod_lower_s - ev.t0_s:.3f}', f'{p.eod_upper_s - ev.t0_s:.3f}',
                          f'{p.rul_mean_s:.3f}', f'{rul_true:.3f}', p.n_simulations,
                          p.n_reached, f'{p.future_power_w:.2f}',
                          f'{p.eod_median_s - ev.t0_s:.3f}'])


def _bar_lengths(centre: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Error bar lengths below and above `centre` (none where a bound is missing or on the
    wrong side: a bar is never drawn through its point)."""
    below = np.nan_to_num(centre - low, nan=0.0, posinf=0.0, neginf=0.0)
    above = np.nan_to_num(high - centre, nan=0.0, posinf=0.0, neginf=0.0)
    return np.maximum(np.vstack([below, above]), 0.0)


def plot_rul(ax_rul: Any, ax_eod: Any, ev: Evaluation, alpha: float) -> None:
    """RUL and EOD predictions with their bounds against the truth (paper 002's Fig. 13).

    Each method's point prediction (the median, `point_eod_s`) with error bars from its lower
    to its upper bound; the true RUL with the
    `(1 +/- alpha) RUL*` cone, and the true EOD. An unbounded upper bound (a sample beyond the
    horizon) is drawn to the top of the axes.
    """
    eod_true = ev.eod_true_s if math.isfinite(ev.eod_true_s) else math.nan
    t_end = max(p.t_s for p in ev.predictions) - ev.t0_s
    finite_rul = [point_eod_s(p) - p.t_s for p in ev.predictions
                  if math.isfinite(point_eod_s(p))]
    rul_top = 1.3 * max(finite_rul + [eod_true if math.isfinite(eod_true) else 1.0, 1.0])
    eod_top = rul_top + t_end
    methods = list(dict.fromkeys(p.method for p in ev.predictions))
    for k, method in enumerate(methods):
        rows = [p for p in ev.predictions if p.method == method]
        t = np.array([p.t_s - ev.t0_s for p in rows])
        eod = np.array([point_eod_s(p) for p in rows]) - ev.t0_s
        lo = np.minimum(np.array([p.eod_lower_s for p in rows]) - ev.t0_s, eod_top)
        hi = np.minimum(np.array([p.eod_upper_s for p in rows]) - ev.t0_s, eod_top)
        # The RUL from the prediction's own time; a not-reached EOD (inf) sits at the top.
        rul = np.minimum(eod - t, rul_top)
        eod = np.minimum(eod, eod_top)
        # A small shift per method keeps the error bars of methods predicting together apart.
        tp = t + 0.004 * t_end * (k - len(methods) / 2)
        for ax, centre, low, high in ((ax_rul, rul, lo - t, hi - t), (ax_eod, eod, lo, hi)):
            ax.errorbar(tp, centre, yerr=_bar_lengths(centre, low, high), fmt='o', ms=3,
                        capsize=2, lw=1, color=f'C{k}', label=method)
    if math.isfinite(eod_true):
        tt = np.array([0.0, eod_true])
        true_rul = eod_true - tt
        ax_rul.plot(tt, true_rul, 'k--', label='true RUL')
        ax_rul.fill_between(tt, (1 - alpha) * true_rul, (1 + alpha) * true_rul, color='k',
                            alpha=0.1, label=f'α = {alpha:g} cone')
        ax_eod.axhline(eod_true, color='k', ls='--', label='true EOD')
        ax_eod.fill_between(tt, eod_true - alpha * true_rul, eod_true + alpha * true_rul,
                            color='k', alpha=0.1)
    ax_rul.set(ylabel='RUL (s)', ylim=(0.0, rul_top),
               title='Remaining useful life and end of discharge (bars: lower to upper bound)')
    ax_eod.set(xlabel='time (s)', ylabel='EOD (s from the start)', ylim=(0.0, eod_top))
    ax_rul.legend(fontsize=8)
    ax_eod.legend(fontsize=8)


def _plot_soc(ax: Any, ev: Evaluation) -> None:
    t, soc, std, truth = ev.series.arrays()
    t = t - ev.t0_s
    ax.fill_between(t, 100 * (soc - 2 * std), 100 * (soc + 2 * std), alpha=0.3, label='±2σ')
    ax.plot(t, 100 * soc, label=f'estimate ({ev.metrics["estimator"]})')
    if np.isfinite(truth).any():
        ax.plot(t, 100 * truth, 'k--', label='truth')
    ax.set(xlabel='time (s)', ylabel='SOC (%)', title='State of charge')
    ax.legend()


def _plot_soc_error(ax: Any, ev: Evaluation) -> None:
    t, soc, std, truth = ev.series.arrays()
    t = t - ev.t0_s
    ax.plot(t, 100 * (soc - truth))
    ax.fill_between(t, -200 * std, 200 * std, alpha=0.2, label='±2σ')
    ax.axhline(0.0, color='k', lw=0.5)
    ax.set(xlabel='time (s)', ylabel='SOC error (%)', title='Estimate minus truth')
    ax.legend()


def plot(out_dir: Path, ev: Evaluation, alpha: float = 0.3) -> list[Path]:
    """SOC against the truth, its error, and RUL against the truth with the alpha cone.

    Drawn from `ev.series` (at most its limit of points). A plot that cannot be drawn is
    skipped with one warning line on stderr: the CSVs and the metrics are written before.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    has_truth = bool(np.isfinite(ev.series.arrays()[3]).any())
    wanted = [('soc.png', (8, 4), lambda fig: _plot_soc(fig.subplots(), ev))]
    if has_truth:
        wanted.append(('soc_error.png', (8, 3), lambda fig: _plot_soc_error(fig.subplots(), ev)))
    if ev.predictions:
        wanted.append(('rul.png', (8, 7), lambda fig: plot_rul(
            *fig.subplots(2, 1, sharex=True), ev, alpha)))
    files = []
    for name, size, draw in wanted:
        fig = plt.figure(figsize=size)
        try:
            draw(fig)
            fig.savefig(out_dir / name, dpi=110, bbox_inches='tight')
            files.append(out_dir / name)
        except Exception as err:  # a plot is a view: it never fails the evaluation
            print(f'bhm-evaluate: warning: {name} not drawn: {type(err).__name__}: {err}',
                  file=sys.stderr)
        finally:
            plt.close(fig)
    return files


def run_one(chunks: Iterable[Recording], battery: Battery, config: EvaluationConfig,
            out_dir: Path, *, show_progress: bool) -> Evaluation:
    """Evaluate, writing the estimates as they come, then the predictions, the metrics and the
    plots into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sink = EstimatesCsv(out_dir / 'estimates.csv')
    try:
        with progress_bar(enabled=show_progress, total=None, unit='sample',
                          desc=config.tracker.estimator) as bar:
            ev = evaluate(chunks, battery, config, progress=bar.update, sink=sink,
                          keep_estimates=False)
    except BaseException:   # a bad row in the middle of the file: no half estimates.csv
        sink.close(complete=False)
        raise
    sink.close(complete=True)
    write_predictions(out_dir / 'predictions.csv', ev)
    (out_dir / 'metrics.json').write_text(json.dumps(ev.metrics, indent=2) + '\n',
                                          encoding='utf-8')
    plot(out_dir, ev, alpha=config.alpha)
    return ev


def _said(chunks: Iterable[Recording], seen: set[str]) -> Iterator[Recording]:
    """The chunks, their warnings said on stderr once each."""
    for chunk in chunks:
        for warning in chunk.warnings:
            if warning not in seen:
                seen.add(warning)
                print(f'bhm-evaluate: warning: {warning}', file=sys.stderr)
        yield chunk


def _pct(value: float | None, signed: bool = False) -> str:
    if value is None or not math.isfinite(value):
        return '-'
    return f'{100 * value:+.2f}' if signed else f'{100 * value:.2f}'


def _instance(text: str) -> int:
    """An argparse type: a battery instance, an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        msg = f'must be an integer >= 0, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return value


def main(argv: list[str] | None = None) -> int:
    """Console script `bhm-evaluate`; 2 on bad input, with one line on stderr."""
    parser = make_parser('bhm-evaluate', '\n\n'.join(__doc__.split('\n\n')[:2]))
    parser.add_argument('flight', type=Path, metavar='FLIGHT_FILE',
                        help='recording: bag (dir, .mcap, .db3), CSV, PX4 ULog (.ulg) or '
                             'ArduPilot DataFlash log (.bin), recognised from its first bytes')
    parser.add_argument('--battery', type=Path, default=None,
                        help='battery file (default: the packaged battery_paper000_6s.yaml)')
    parser.add_argument('--output', type=Path, required=True, help='output directory')
    parser.add_argument('--estimator', default='ekf', choices=ESTIMATOR_NAMES,
                        help='estimation method')
    parser.add_argument('--compare', default=None,
                        help=f'comma-separated estimators to compare, from {ESTIMATOR_NAMES}')
    parser.add_argument('--initial-soc', type=float, default=None,
                        help='SOC at the first sample (default: from the first voltage)')
    parser.add_argument('--v-eod', type=float, default=None,
                        help="cut-off voltage (V, pack; default: the battery file's)")
    parser.add_argument('--flight-plan', type=Path, default=None,
                        help='flight plan YAML (default: forecast from the recent load)')
    parser.add_argument('--current-sign', default='discharge-positive', choices=CURRENT_SIGNS,
                        help='sign of the current column of a CSV')
    parser.add_argument('--topic', default=None,
                        help=f'BatteryState topic in a bag (default: {DEFAULT_TOPIC}, or the '
                             'one <namespace>/battery/state of a bag recorded in a namespace)')
    parser.add_argument('--truth-topic', default=None,
                        help='BatteryState topic of the true SOC (percentage) in a bag '
                             '(default: truth/battery_state beside --topic, if the bag has it)')
    parser.add_argument('--instance', type=_instance, default=0,
                        help='battery instance in a flight log: the battery_status instance of '
                             'a ULog, the BAT Inst of a DataFlash log (BAT/BAT2 before '
                             'ArduPilot 4.0) (default: %(default)s, the first battery)')
    parser.add_argument('--period-s', type=float, default=10.0, help='prediction period (s)')
    parser.add_argument('--methods', default='unscented,voltage_sim_mean_power,soc_slope_ema',
                        help=f'comma-separated prognostic methods from {", ".join(METHOD_NAMES)};'
                             ' the first is the one scored')
    parser.add_argument('--alpha', type=float, default=0.3,
                        help='half-width of the accuracy cone of the prognostic metrics and of '
                             'rul.png, a fraction of the true RUL')
    add_progress_option(parser)
    args = parser.parse_args(argv)
    try:
        battery = load_battery(args.battery or packaged_battery_file())
        seen: set[str] = set()

        def chunks() -> Iterator[Recording]:
            """The recording read anew for each run, in chunks."""
            return _said(iter_recording(
                args.flight, topic=args.topic, truth_topic=args.truth_topic,
                current_sign=args.current_sign, instance=args.instance), seen)
        # Order, units and current sign judged on the first chunk, before anything is written.
        first = next(chunks(), None)
        if first is not None:
            check_recording(first, InputLimits.of_battery(battery),
                            current_sign=args.current_sign)
        plan = load_flight_plan(args.flight_plan) if args.flight_plan else None
        base = EvaluationConfig(
            tracker=TrackerConfig(estimator=args.estimator, initial_soc=args.initial_soc),
            prognoser=PrognoserConfig(methods=tuple(args.methods.split(',')),
                                      period_s=args.period_s, v_eod_v=args.v_eod,
                                      flight_plan=plan),
            alpha=args.alpha)
        names = args.compare.split(',') if args.compare else [args.estimator]
        unknown = [n for n in names if n not in ESTIMATOR_NAMES]
        if unknown:
            msg = f'--compare: unknown estimators {unknown}; expected {ESTIMATOR_NAMES}'
            raise ValueError(msg)
        results = {}
        for name in names:
            config = replace(base, tracker=replace(base.tracker, estimator=name))
            out_dir = args.output / name if args.compare else args.output
            results[name] = run_one(chunks(), battery, config, out_dir,
                                    show_progress=args.progress)
    except (BatteryFileError, RecordingError, ValueError) as err:
        print(f'bhm-evaluate: {err}', file=sys.stderr)
        return 2
    except OSError as err:
        print(f'bhm-evaluate: cannot write the results: {err.strerror}: {err.filename}',
              file=sys.stderr)
        return 2
    if args.compare:
        true_end = next(iter(results.values())).metrics['soc_true_final']
        print(f'{"method":9} {"end SOC %":>10} {"MAX %":>8} {"RMSE %":>8}   (true end SOC '
              f'{_pct(true_end)} %)')
        for name, ev in results.items():
            m = ev.metrics
            print(f'{name:9} {_pct(m["soc_final"]):>10} {_pct(m["soc_max_abs_error"]):>8} '
                  f'{_pct(m["soc_rmse"]):>8}')
    else:
        m = results[names[0]].metrics
        print(f'{names[0]}: SOC RMSE {_pct(m["soc_rmse"])} %, max {_pct(m["soc_max_abs_error"])} %'
              f', voltage RMSE {1000 * (m["voltage_rmse_v"] or math.nan):.1f} mV; EOD true '
              f'{m["eod_true_s"]} s, EOD error at lambda 0.25/0.5/0.75: '
              + ' / '.join(_pct(m['eod_rel_error'][k], True) for k in ('0.25', '0.5', '0.75'))
              + ' %')
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
