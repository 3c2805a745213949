"""Accuracy on PyBaMM missions (not a unit test): prints the figures of docs/validation.md.

A PyBaMM DFN cell (lumped thermal) runs its own HPPC test; `bhm-identify` turns it into an rc2
battery file for a `--series` x `--parallel` pack of that cell. `bhm-simulate --truth pybamm`
flies a mission of config/missions on that pack, with sensor noise and a current bias. Then,
through the same core as `bhm-evaluate` (`bhm_nodes.evaluation.offline.evaluate`):

(a) SOC: cc, ekf and ukf started 10 % below the true SOC; SOC RMSE over the flight
    (target <= 1 % for the ukf);
(b) EOD: the ukf with the mission's flight plan and the unscented predictor: EOD error of
    every prediction from lambda = 0.25 on (target <= 2 % of the true EOD), and how often the
    true EOD is inside the predicted bounds after the first minute (target >= 90 %).

To tell the error sources apart it also flies the plan open loop on the identified battery
file from the true initial SOC (model and identification error alone), and predicts with the
unscented method from the true SOC every period (the predictor's error without the estimator's).

    PYBAMM_DISABLE_TELEMETRY=1 .venv/bin/python bench/validate_pybamm_missions.py \\
        [--mission config/missions/paper001_delivery.yaml] [--series 7] [--parallel 195] \\
        [--set Ecker2015] [--seeds 0,1,2] [--plots DIR] [--work DIR]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

os.environ.setdefault('PYBAMM_DISABLE_TELEMETRY', '1')

from bhm_nodes.evaluation import metrics as pm  # noqa: E402
from bhm_nodes.core.battery import Battery, load_battery  # noqa: E402
from bhm_nodes.core.flight_plan import FlightPlan, load_flight_plan  # noqa: E402
from bhm_nodes.prognosis import Prognoser, PrognoserConfig  # noqa: E402
from bhm_nodes.core.tracker import TrackerConfig  # noqa: E402
from bhm_nodes.evaluation.offline import Evaluation, EvaluationConfig, evaluate  # noqa: E402
from bhm_nodes.recordings.recording import TRUTH_TOPIC, Recording, read_recording, typestore  # noqa: E402
from bhm_nodes.sim.mission import fly_battery  # noqa: E402
from bhm_nodes.sim.pybamm_cell import (  # noqa: E402
    DEFAULT_HEAT_TRANSFER_W_M2K, hppc_steps, pybamm_cell, run_experiment, slow_steps)
from bhm_nodes.tools import identify as identify_tool  # noqa: E402
from bhm_nodes.tools import simulate as simulate_tool  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SENSOR = {'voltage_noise_std': 0.05, 'current_noise_std': 0.5, 'current_bias': 0.5}


@dataclass(frozen=True)
class Setup:
    """What is flown: the cell, the pack, the mission and the sensor."""

    set_name: str
    series: int
    parallel: int
    mission: Path
    soc_error: float
    rate_hz: float
    v_eod_cell_v: float
    after_eod_s: float


def write_spec_csv(path: Path, rec: Recording) -> Path:
    """A CSV recording (discharge positive) of a PyBaMM record."""
    rows = ['time_s,voltage_v,current_a,temperature_c']
    temps = rec.temperature_c if rec.temperature_c is not None else np.full(len(rec), 25.0)
    rows += [f'{t:.3f},{v:.6f},{i:.6f},{c:.3f}'
             for t, v, i, c in zip(rec.time_s, rec.voltage_v, rec.current_a, temps)]
    path.write_text('\n'.join(rows) + '\n', encoding='utf-8')
    return path


def identify(setup: Setup, work: Path, *, with_ocv_file: bool) -> Path:
    """The cell's HPPC (and C/25 discharge), simulated, then `bhm-identify --model rc2`."""
    cell = pybamm_cell(setup.set_name)
    started = time.monotonic()
    hppc = run_experiment(cell, hppc_steps(cell.v_min_v, cell.v_max_v))
    csv = write_spec_csv(work / 'hppc.csv', hppc)
    out = work / ('identified_c25_ocv.yaml' if with_ocv_file else 'identified.yaml')
    print(f'== PyBaMM {setup.set_name} DFN + lumped thermal, h = {DEFAULT_HEAT_TRANSFER_W_M2K:g}'
          f' W/m2K: nominal {cell.nominal_capacity_ah:.4g} Ah, equilibrium capacity '
          f'{cell.capacity_ah:.4f} Ah, {cell.v_min_v}-{cell.v_max_v} V; HPPC {len(hppc)} samples '
          f'({hppc.time_s[-1] / 3600:.1f} h) in {time.monotonic() - started:.0f} s')
    argv = [str(csv), '--model', 'rc2', '--capacity-ah', f'{cell.nominal_capacity_ah}',
            '--output', str(out), '--series', str(setup.series), '--parallel',
            str(setup.parallel), '--v-eod', f'{setup.v_eod_cell_v:g}']
    if with_ocv_file:
        slow = run_experiment(cell, slow_steps(cell.v_min_v))
        argv += ['--ocv-file', str(write_spec_csv(work / 'c25.csv', slow))]
    print('  bhm-identify ' + ' '.join(argv[1:]))
    code = identify_tool.main(argv)
    if code != 0:
        msg = f'bhm-identify failed with status {code}'
        raise RuntimeError(msg)
    return out


def simulate(setup: Setup, battery_file: Path, seed: int, work: Path) -> Path:
    """`bhm-simulate --truth pybamm` of the mission on the identified pack."""
    bag = work / f'flight_seed{seed}'
    argv = ['--flight-plan', str(setup.mission), '--battery', str(battery_file),
            '--truth', 'pybamm', '--pybamm-set', setup.set_name, '--output', str(bag),
            '--rate-hz', f'{setup.rate_hz:g}', '--seed', str(seed), '--overwrite',
            '--after-eod-s', f'{setup.after_eod_s:g}',
            '--voltage-noise-std', f'{SENSOR["voltage_noise_std"]}',
            '--current-noise-std', f'{SENSOR["current_noise_std"]}',
            '--current-bias', f'{SENSOR["current_bias"]}']
    print(f'  bhm-simulate {" ".join(argv)}')
    started = time.monotonic()
    code = simulate_tool.main(argv)
    if code != 0:
        msg = f'bhm-simulate failed with status {code}'
        raise RuntimeError(msg)
    print(f'  (simulated in {time.monotonic() - started:.0f} s)')
    return bag


def run_estimator(rec: Recording, battery: Battery, estimator: str, initial_soc: float,
                  plan: FlightPlan | None) -> Evaluation:
    """`bhm-evaluate --estimator E --initial-soc S [--flight-plan P --methods unscented]`."""
    methods = ('unscented',) if plan is not None else ('soc_slope_ema',)
    config = EvaluationConfig(
        tracker=TrackerConfig(estimator=estimator, initial_soc=initial_soc),
        prognoser=PrognoserConfig(methods=methods, flight_plan=plan))
    return evaluate(rec, battery, config)


@dataclass(frozen=True)
class EodFigures:
    """The EOD figures for one series of predictions."""

    n: int
    max_abs_error_from_025: float   # fraction of the true EOD
    mean_error_from_025: float      # signed
    at_lambda: dict[str, float]
    calibration_after_60s: float
    median_width_s: float           # of the bounded ones
    n_unbounded: int                # upper bound beyond the horizon


def eod_figures(t: np.ndarray, eod: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                eod_true: float) -> EodFigures:
    """Errors from lambda = 0.25 on; calibration of predictions after 60 s (before EOD)."""
    late = (t >= 0.25 * eod_true) & (t < eod_true)
    err = (eod[late] - eod_true) / eod_true
    after = t >= 60.0
    cal = pm.calibration(lo[after], hi[after], eod_true, t_pred_s=t[after])
    points = {}
    for lam in (0.25, 0.5, 0.75):
        k = np.flatnonzero(t <= lam * eod_true)
        points[f'{lam:g}'] = float((eod[k[-1]] - eod_true) / eod_true) if k.size else math.nan
    keep = after & (t < eod_true)
    bounded = keep & np.isfinite(hi)
    return EodFigures(n=int(late.sum()), max_abs_error_from_025=float(np.max(np.abs(err))),
                      mean_error_from_025=float(np.mean(err)), at_lambda=points,
                      calibration_after_60s=cal,
                      median_width_s=float(np.median(hi[bounded] - lo[bounded])),
                      n_unbounded=int(np.sum(keep & ~np.isfinite(hi))))


def predictions_of(ev: Evaluation, point: str = 'mean') -> tuple[np.ndarray, ...]:
    """Times, point predictions (`eod_mean_s` or `eod_median_s`) and bounds, from t0."""
    rows = [p for p in ev.predictions if p.method == 'unscented']
    t = np.array([p.t_s for p in rows]) - ev.t0_s
    return (t, np.array([getattr(p, f'eod_{point}_s') for p in rows]) - ev.t0_s,
            np.array([p.eod_lower_s for p in rows]) - ev.t0_s,
            np.array([p.eod_upper_s for p in rows]) - ev.t0_s)


def oracle_predictions(ev: Evaluation, battery: Battery, plan: FlightPlan,
                       soc_true: np.ndarray) -> Evaluation:
    """The unscented predictor fed the true SOC (polarization and covariance from the ukf):
    what is left is the model's, the load's and the predictor's error."""
    prognoser = Prognoser(battery, PrognoserConfig(methods=('unscented',), flight_plan=plan))
    out = []
    for est, truth in zip(ev.estimates, soc_true):
        state = np.array(est.state, dtype=float)
        state[0] = truth                      # rc2 and thevenin: SOC is the first state
        fed = replace(est, soc=float(truth), state=state)
        out.extend(prognoser.update(fed))
    return replace(ev, predictions=out)


def true_voltage(bag: Path) -> np.ndarray:
    """The true voltage of a simulated bag (its `/truth/battery_state` topic)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == TRUTH_TOPIC]
        return np.array([reader.deserialize(raw, c.msgtype).voltage
                         for c, _, raw in reader.messages(connections=conns)])


def open_loop(battery: Battery, plan: FlightPlan, rec: Recording,
              bag: Path) -> tuple[float, float]:
    """The identified pack flown open loop on the plan from the true initial SOC: its EOD,
    and its voltage RMSE against the PyBaMM truth over the common time."""
    soc0 = float(rec.soc_true[0]) if rec.soc_true is not None else 1.0
    flight = fly_battery(battery, plan, initial_soc=soc0, rate_hz=10.0)
    t = rec.time_s - rec.time_s[0]
    grid = t[t <= min(t[-1], flight.time_s[-1])]
    v_model = np.interp(grid, flight.time_s, flight.voltage_v)
    v_true = np.interp(grid, t, true_voltage(bag))
    return flight.eod_s, float(np.sqrt(np.mean((v_model - v_true) ** 2)))


def plot(path: Path, evs: dict[str, Evaluation], preds: tuple[np.ndarray, ...],
         oracle: tuple[np.ndarray, ...], eod_true: float) -> None:
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 7), constrained_layout=True)
    for name, ev in evs.items():
        t = np.array([e.t_s for e in ev.estimates]) - ev.t0_s
        soc = np.array([e.soc for e in ev.estimates])
        top.plot(t, 100 * (soc - ev.soc_true), lw=1, label=name)
    top.axhline(0.0, color='k', lw=0.5)
    top.set(ylim=(-12, 4), ylabel='SOC error, %', title='estimate minus PyBaMM truth')
    top.legend()
    for (t, eod, lo, hi), label in ((preds, 'ukf + unscented'), (oracle, 'true SOC + unscented')):
        line, = bottom.plot(t, eod, '.-', ms=3, lw=1, label=label)
        bottom.fill_between(t, lo, np.minimum(hi, 2 * eod_true), color=line.get_color(),
                            alpha=0.15)
    bottom.axhline(eod_true, color='k', lw=1, label='true EOD')
    bottom.axhspan(0.98 * eod_true, 1.02 * eod_true, color='k', alpha=0.08, label='+/-2 %')
    bottom.axvline(0.25 * eod_true, color='k', ls=':', lw=1)
    bottom.set(xlabel='time, s', ylabel='predicted EOD, s', ylim=(0.6 * eod_true, 1.4 * eod_true))
    bottom.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_seed(setup: Setup, bag: Path, battery_file: Path, label: str,
             plots: Path | None) -> dict[str, float]:
    """The SOC and EOD figures for one simulated flight and one battery file."""
    battery = load_battery(battery_file)
    plan = load_flight_plan(setup.mission)
    rec = read_recording(bag)
    soc0 = float(rec.soc_true[0]) if rec.soc_true is not None else math.nan
    start = soc0 - setup.soc_error
    print(f'  -- battery file {battery_file.name} ({label})')
    evs = {}
    for name in ('cc', 'ekf', 'ukf'):
        started = time.monotonic()
        evs[name] = run_estimator(rec, battery, name, start, plan if name == 'ukf' else None)
        m = evs[name].metrics
        print(f'  (a) {name:4s} --initial-soc {start:.2f}: SOC RMSE '
              f'{100 * m["soc_rmse"]:5.2f} %, max {100 * m["soc_max_abs_error"]:5.2f} %, final '
              f'error {100 * (m["soc_final"] - m["soc_true_final"]):+5.2f} %, voltage RMSE '
              f'{1e3 * m["voltage_rmse_v"]:5.1f} mV ({time.monotonic() - started:.0f} s)')
    ukf = evs['ukf']
    eod_true = ukf.eod_true_s
    preds = predictions_of(ukf)
    fig = eod_figures(*preds, eod_true)
    oracle_ev = oracle_predictions(ukf, battery, plan, ukf.soc_true)
    oracle = predictions_of(oracle_ev)
    fig_oracle = eod_figures(*oracle, eod_true)
    fig_oracle_median = eod_figures(*predictions_of(oracle_ev, 'median'), eod_true)
    eod_model, v_rmse = open_loop(battery, plan, rec, bag)
    print(f'  (b) true EOD {eod_true:.1f} s (measured voltage at the cut-off); identified model '
          f'open loop from the true SOC: EOD {eod_model:.1f} s '
          f'({100 * (eod_model - eod_true) / eod_true:+.2f} %), voltage RMSE {1e3 * v_rmse:.0f} '
          'mV')
    fig_median = eod_figures(*predictions_of(ukf, 'median'), eod_true)
    for name, f in (('ukf + unscented', fig), ('  the same, median', fig_median),
                    ('true SOC + unscented', fig_oracle),
                    ('  the same, median', fig_oracle_median)):
        lam = ', '.join(f'{k}: {100 * v:+.2f} %' for k, v in f.at_lambda.items())
        print(f'      {name:21s}: {f.n} predictions from lambda 0.25: max |EOD error| '
              f'{100 * f.max_abs_error_from_025:.2f} % (mean {100 * f.mean_error_from_025:+.2f}'
              f' %); at lambda {lam}; true EOD inside the bounds after 60 s: '
              f'{100 * f.calibration_after_60s:.0f} % (median width {f.median_width_s:.0f} s, '
              f'{f.n_unbounded} with no upper bound within the horizon)')
    if plots is not None:
        plot(plots / f'pybamm_mission_{bag.name}_{battery_file.stem}.png', evs, preds, oracle,
             eod_true)
    return {'ukf_rmse': evs['ukf'].metrics['soc_rmse'], 'ekf_rmse': evs['ekf'].metrics['soc_rmse'],
            'cc_rmse': evs['cc'].metrics['soc_rmse'], 'eod_max': fig.max_abs_error_from_025,
            'eod_max_median': fig_median.max_abs_error_from_025,
            'calibration': fig.calibration_after_60s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--set', default='Ecker2015', help='PyBaMM parameter set')
    parser.add_argument('--mission', type=Path,
                        default=ROOT / 'config' / 'missions' / 'paper001_delivery.yaml')
    parser.add_argument('--series', type=int, default=7)
    parser.add_argument('--parallel', type=int, default=195,
                        help='cells in parallel (195 x 0.171 Ah: paper 001\'s 33.4 Ah pack)')
    parser.add_argument('--seeds', default='0', help='comma-separated sensor-noise seeds')
    parser.add_argument('--soc-error', type=float, default=0.10)
    parser.add_argument('--rate-hz', type=float, default=10.0)
    parser.add_argument('--v-eod', type=float, default=2.6,
                        help='cut-off per cell, V: 0.1 V above the set\'s own 2.5 V, so that the '
                        'truth flies on past it (--after-eod-s) and the noisy measured voltage '
                        'crosses it, as the true EOD of bhm-evaluate needs')
    parser.add_argument('--after-eod-s', type=float, default=5.0)
    parser.add_argument('--with-ocv-file', action='store_true',
                        help='also identify with the OCV of a simulated C/25 discharge')
    parser.add_argument('--plots', type=Path, default=None, help='directory for figures')
    parser.add_argument('--work', type=Path, default=None,
                        help='directory for the files (default: a temporary one)')
    args = parser.parse_args(argv)
    setup = Setup(set_name=args.set, series=args.series, parallel=args.parallel,
                  mission=args.mission, soc_error=args.soc_error, rate_hz=args.rate_hz,
                  v_eod_cell_v=args.v_eod, after_eod_s=args.after_eod_s)
    if args.plots is not None:
        args.plots.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        hppc_file = identify(setup, work, with_ocv_file=False)
        files = {'bhm-identify defaults': hppc_file}
        if args.with_ocv_file:
            files['OCV from a C/25 discharge (--ocv-file)'] = identify(setup, work,
                                                                       with_ocv_file=True)
        results: dict[str, list[dict[str, float]]] = {label: [] for label in files}
        for seed in (int(s) for s in args.seeds.split(',')):
            print(f'== seed {seed}: {setup.mission.name} on {setup.series}S{setup.parallel}P, '
                  f'sensor {SENSOR}')
            bag = simulate(setup, next(iter(files.values())), seed, work)
            for label, battery_file in files.items():
                results[label].append(run_seed(setup, bag, battery_file, label, args.plots))
    for label, rows in results.items():
        if len(rows) < 2:
            continue
        print(f'== over {len(rows)} seeds, {label}:')
        for key in rows[0]:
            values = np.array([r[key] for r in rows])
            worst = values.min() if key == 'calibration' else values.max()
            print(f'  {key}: mean {100 * values.mean():.2f} %, worst {100 * worst:.2f} %')
    return 0


if __name__ == '__main__':
    sys.exit(main())
