"""`bhm-evaluate`: run the estimator and prognoser core over a recording, offline.

FLIGHT_FILE is a bag, a CSV, a PX4 ULog (.ulg) or an ArduPilot DataFlash log (.bin); --instance
picks the battery of a flight log. In a bag, the battery is /battery/state or, in a run recorded
in a namespace (bhm-demo's /b1), the one <namespace>/battery/state; the truth (the true SOC as
`percentage`) is the truth/battery_state beside it, or --truth-topic.

Writes DIR/estimates.csv, DIR/predictions.csv, DIR/metrics.json (with the prognostic metrics of
every method under "prognostics", against the alpha cone) and plots (soc.png, soc_error.png,
rul.png: RUL and EOD predictions with their bounds in the alpha cone). With --compare, runs
each estimator and prints one table (end SOC, MAX and RMSE of the SOC error), writing each run
to DIR/<estimator>/. A progress bar goes to stderr when it is a terminal (not with --quiet).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bhm_nodes.core.battery import Battery, BatteryFileError, load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.core.flight_plan import load_flight_plan
from bhm_nodes.core.input_checks import InputLimits, check_recording
from bhm_nodes.prognosis import METHOD_NAMES, PrognoserConfig
from bhm_nodes.core.tracker import TrackerConfig
from bhm_nodes.evaluation.offline import Evaluation, EvaluationConfig, evaluate, point_eod_s
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.recordings.recording import (CURRENT_SIGNS, DEFAULT_TOPIC, Recording,
                                            RecordingError, read_recording)
from bhm_nodes.tools.cli import add_progress_option, make_parser, progress_bar


def write_estimates(path: Path, ev: Evaluation, state_names: tuple[str, ...]) -> None:
    """One row per used sample, with the filter state in the model's state names."""
    with path.open('w', newline='', encoding='utf-8') as handle:
        out = csv.writer(handle)
        out.writerow(['time_s', 'soc', 'soc_std', 'voltage_pred_v', 'voltage_v', 'current_a',
                      'innovation_v', 'soc_true', 'status', 'status_message']
                     + [f'state_{name}' for name in state_names])
        for e, truth in zip(ev.estimates, ev.soc_true):
            out.writerow([f'{e.t_s - ev.t0_s:.6f}', f'{e.soc:.6f}', f'{e.soc_std:.6f}',
                          f'{e.voltage_pred_v:.5f}', f'{e.voltage_v:.5f}', f'{e.current_a:.4f}',
                          f'{e.innovation_v:.5f}', '' if math.isnan(truth) else f'{truth:.6f}',
                          e.status, e.status_message] + [f'{v:.6g}' for v in e.state])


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
        # A small shift per method keeps the error bars of methods predicting together apart.
        tp = np.array([p.t_s - ev.t0_s for p in rows]) + 0.004 * t_end * (k - len(methods) / 2)
        eod = np.array([point_eod_s(p) for p in rows]) - ev.t0_s
        lo = np.minimum(np.array([p.eod_lower_s for p in rows]) - ev.t0_s, eod_top)
        hi = np.minimum(np.array([p.eod_upper_s for p in rows]) - ev.t0_s, eod_top)
        rul = np.minimum(eod - tp, rul_top)
        eod = np.minimum(eod, eod_top)
        for ax, centre, low, high in ((ax_rul, rul, np.minimum(lo - tp, rul), hi - tp),
                                      (ax_eod, eod, lo, hi)):
            ax.errorbar(tp, centre, yerr=[centre - low, high - centre], fmt='o', ms=3,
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


def plot(out_dir: Path, ev: Evaluation, alpha: float = 0.3) -> list[Path]:
    """SOC against the truth, its error, and RUL against the truth with the alpha cone."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = np.array([e.t_s for e in ev.estimates]) - ev.t0_s
    soc = np.array([e.soc for e in ev.estimates])
    std = np.array([e.soc_std for e in ev.estimates])
    files = []
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.fill_between(t, 100 * (soc - 2 * std), 100 * (soc + 2 * std), alpha=0.3, label='±2σ')
    ax.plot(t, 100 * soc, label=f'estimate ({ev.metrics["estimator"]})')
    if np.isfinite(ev.soc_true).any():
        ax.plot(t, 100 * ev.soc_true, 'k--', label='truth')
    ax.set(xlabel='time (s)', ylabel='SOC (%)', title='State of charge')
    ax.legend()
    files.append(out_dir / 'soc.png')
    fig.savefig(files[-1], dpi=110, bbox_inches='tight')
    plt.close(fig)
    if np.isfinite(ev.soc_true).any():
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot(t, 100 * (soc - ev.soc_true))
        ax.fill_between(t, -200 * std, 200 * std, alpha=0.2, label='±2σ')
        ax.axhline(0.0, color='k', lw=0.5)
        ax.set(xlabel='time (s)', ylabel='SOC error (%)', title='Estimate minus truth')
        ax.legend()
        files.append(out_dir / 'soc_error.png')
        fig.savefig(files[-1], dpi=110, bbox_inches='tight')
        plt.close(fig)
    if ev.predictions:
        fig, (ax_rul, ax_eod) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        plot_rul(ax_rul, ax_eod, ev, alpha)
        files.append(out_dir / 'rul.png')
        fig.savefig(files[-1], dpi=110, bbox_inches='tight')
        plt.close(fig)
    return files


def run_one(recording: Recording, battery: Battery, config: EvaluationConfig, out_dir: Path,
            *, show_progress: bool) -> Evaluation:
    """Evaluate, then write the CSVs, the metrics and the plots into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with progress_bar(enabled=show_progress, total=len(recording), unit='sample',
                      desc=config.tracker.estimator) as bar:
        ev = evaluate(recording, battery, config, progress=bar.update)
    write_estimates(out_dir / 'estimates.csv', ev, ev.state_names)
    write_predictions(out_dir / 'predictions.csv', ev)
    (out_dir / 'metrics.json').write_text(json.dumps(ev.metrics, indent=2) + '\n',
                                          encoding='utf-8')
    plot(out_dir, ev, alpha=config.alpha)
    return ev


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
        recording = read_recording(args.flight, topic=args.topic,
                                   truth_topic=args.truth_topic,
                                   current_sign=args.current_sign, instance=args.instance)
        for warning in recording.warnings:
            print(f'bhm-evaluate: warning: {warning}', file=sys.stderr)
        check_recording(recording, InputLimits.of_battery(battery),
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
            results[name] = run_one(recording, battery, config, out_dir,
                                    show_progress=args.progress)
    except (BatteryFileError, RecordingError, ValueError) as err:
        print(f'bhm-evaluate: {err}', file=sys.stderr)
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
