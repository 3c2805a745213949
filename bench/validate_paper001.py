"""Paper 001's test condition on its two missions (not a unit test): docs/validation.md.

Paper 001 (section 3) starts its simulated battery at 95 % SOC and the estimators at 100 %, flies
a delivery and a facade-inspection mission, and compares Coulomb counting, an EKF and a UKF
(Tables 3-6: end SOC, MAX and RMSE of the SOC error). This script does the same with the
product's pieces:

    flight plan (config/missions/paper001_*.yaml) -> power per fine step -> truth simulation
    (power solved for the current at every step) -> sensor samples with noise -> CSV recording
    with soc_true -> `bhm_nodes.evaluation.offline.evaluate` (what
    `bhm-evaluate --compare cc,ekf,ukf --initial-soc 1.0` runs) for each estimator.

The EOD comparison of the paper (Tables 7-9) is bench/validate_paper001_eod.py, on these pieces.

Truths (the estimator always runs config/battery_paper001_uav.yaml):
- `same`: the battery file's own 2RC model (the paper's identical-model case);
- `q-5_r+20`, `q+5_r-20`: copies with 5 % less (more) capacity and every resistance 20 % higher
  (lower), capacitances unchanged (so the time constants move by the same 20 %);
- `rich`: `bhm_nodes.sim.truth.TruthCell`, a richer cell (resistances growing at low SOC, a
  Butler-Volmer overpotential, an OCV a few mV per cell off the nominal one, 3 % less capacity),
  sized so that at mid SOC and the mission's mean current its effective resistances are paper
  001's pack values.

Paper 001 states no sensor noise; the sensor here adds N(0, 10 mV) to the voltage and
N(0, 0.1 A) to the current at 10 Hz (the current averaged over each sensor period), seeded.

    PYTHONPATH=. .venv/bin/python bench/validate_paper001.py [--seeds 5] [--truths same,rich]
        [--missions delivery,facade] [--power-scale 1.0] [--csv-dir DIR]

`--csv-dir` keeps the CSVs, so any one case can be rerun with the command line tool:
`bhm-evaluate DIR/<case>.csv --battery config/battery_paper001_uav.yaml --output runs/x
--compare cc,ekf,ukf --initial-soc 1.0`.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.core.flight_plan import FlightPlan, load_flight_plan
from bhm_nodes.models import RcModel, simulate
from bhm_nodes.prognosis import PrognoserConfig
from bhm_nodes.core.tracker import TrackerConfig
from bhm_nodes.evaluation.offline import Evaluation, EvaluationConfig, evaluate
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.sim.truth import TruthCell, simulate_power, truth_ocv

FloatArray = NDArray[np.float64]

ROOT = Path(__file__).resolve().parents[1]
BATTERY_FILE = ROOT / 'config' / 'battery_paper001_uav.yaml'
MISSIONS = {'delivery': ROOT / 'config' / 'missions' / 'paper001_delivery.yaml',
            'facade': ROOT / 'config' / 'missions' / 'paper001_facade_inspection.yaml'}
TRUTHS = ('same', 'q-5_r+20', 'q+5_r-20', 'rich')
ESTIMATORS = ('cc', 'ekf', 'ukf')
TRUTH_SOC0 = 0.95          # paper 001 section 3
ESTIMATOR_SOC0 = 1.0
SIM_DT_S = 0.02
SENSOR_DT_S = 0.1
VOLTAGE_NOISE_V = 0.010
CURRENT_NOISE_A = 0.10
# Paper 001 Tables 3-6: (end SOC, (MAX, RMSE) per estimator), percent.
PAPER = {'delivery': (21.59, {'cc': (26.79, 5.02, 4.99), 'ekf': (19.07, 5.01, 1.76),
                              'ukf': (20.97, 3.02, 0.30)}),
         'facade': (54.06, {'cc': (59.06, 5.10, 5.01), 'ekf': (55.79, 5.01, 1.58),
                            'ukf': (54.29, 3.91, 0.24)})}


@dataclass(frozen=True)
class Truth:
    """A simulated truth at the fine step: time, terminal voltage, current, SOC."""

    t_s: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    soc: FloatArray


def mission_power(plan: FlightPlan, dt_s: float, scale: float) -> FloatArray:
    """The plan's power at the middle of each fine step over its duration, times `scale`."""
    n = int(round(plan.duration_s / dt_s))
    t = (np.arange(n) + 0.5) * dt_s
    kinds, values = plan.load_at(t)
    if set(kinds.tolist()) != {'power'}:
        msg = f'{plan.name}: expected power legs only, got {sorted(set(kinds.tolist()))}'
        raise ValueError(msg)
    return scale * values


def perturbed(model: RcModel, *, capacity: float, resistance: float) -> RcModel:
    """`model` with its capacity and every resistance scaled (capacitances unchanged)."""
    def times(values: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(resistance * v for v in values)
    return replace(model, capacity_ah=capacity * model.capacity_ah, r0_ohm=times(model.r0_ohm),
                   r_ohm=tuple(times(r) for r in model.r_ohm))


def rich_cell(battery: Battery, mean_current_a: float) -> TruthCell:
    """A `TruthCell` whose effective resistances at SOC 0.5 and `mean_current_a` are the file's.

    The exchange current of the Butler-Volmer term scales with the capacity from the truth's
    default (40 A for a 6 Ah pack): the same current density.
    """
    model = battery.model
    if not isinstance(model, RcModel) or model.n_branches != 2:
        msg = f'the rich truth needs an rc2 battery, got {model.name!r}'
        raise ValueError(msg)
    base = TruthCell(ocv=model.ocv, capacity_ah=0.97 * model.capacity_ah, series=battery.series,
                     initial_soc=TRUTH_SOC0)
    i0 = base.exchange_current_a * model.capacity_ah / 6.0
    low = 0.5 ** 3
    bv_ohm = (battery.series * 2.0 * 8.314462618 * 298.15 / 96485.33212
              * math.asinh(mean_current_a / (2.0 * i0)) / mean_current_a)
    tau1, tau2 = model.time_constants_s(0.5)
    return replace(
        base, exchange_current_a=i0,
        r0_ohm=(float(model.resistance_ohm(0.5)) - bv_ohm) / (1.0 + base.r0_low_soc_gain * low),
        r1_ohm=model.r_ohm[0][0] / (1.0 + 0.8 * low), tau1_s=float(tau1),
        r2_ohm=model.r_ohm[1][0] / (1.0 + 0.5 * low), tau2_s=float(tau2))


def simulate_truth(kind: str, battery: Battery, power_w: FloatArray) -> Truth:
    """Run the mission's power through the truth `kind` from SOC 0.95, at the fine step."""
    model = battery.model
    if not isinstance(model, RcModel) or model.n_branches != 2:
        msg = f'{BATTERY_FILE.name}: expected an rc2 model, got {model.name!r}'
        raise ValueError(msg)
    if kind == 'rich':
        # The mean current of the identical model sizes the rich cell's resistances.
        probe = simulate_truth('same', battery, power_w)
        cell = rich_cell(battery, float(np.mean(probe.current_a)))
        out = simulate_power(cell, power_w, SIM_DT_S)
        if len(out['t_s']) < len(power_w):
            msg = 'the rich truth could not deliver the mission power'
            raise RuntimeError(msg)
        return Truth(out['t_s'], out['voltage_v'], out['current_a'], out['soc'])
    scales = {'same': (1.0, 1.0), 'q-5_r+20': (0.95, 1.2), 'q+5_r-20': (1.05, 0.8)}
    if kind not in scales:
        msg = f'unknown truth {kind!r}; expected one of {TRUTHS}'
        raise ValueError(msg)
    capacity, resistance = scales[kind]
    truth_model = perturbed(model, capacity=capacity, resistance=resistance)
    res = simulate(truth_model, truth_model.initial_state(TRUTH_SOC0), SIM_DT_S, power_w=power_w)
    if not np.all(np.isfinite(res.current_a)):
        msg = f'truth {kind!r} could not deliver the mission power'
        raise RuntimeError(msg)
    return Truth(res.time_s[:-1], res.voltage_v, res.current_a,
                 np.asarray(truth_model.soc(res.states[:-1])))


def sensor_csv(truth: Truth, path: Path, rng: np.random.Generator, *,
               voltage_noise_v: float = VOLTAGE_NOISE_V, current_noise_a: float = CURRENT_NOISE_A,
               current_bias_a: float = 0.0, current_gain: float = 1.0) -> None:
    """Write the 10 Hz measurement of `truth` with noise as a CSV recording with soc_true.

    Each sample is taken at the end of a sensor period: the voltage at that instant, the
    current averaged over the period (a sensor's anti-alias filter), read by a sensor with
    `current_gain` and `current_bias_a` (discharge positive: above 1 and 0 it reads more
    discharge than flows).
    """
    step = int(round(SENSOR_DT_S / SIM_DT_S))
    n = len(truth.t_s) // step
    idx = np.arange(n) * step + step - 1
    current = truth.current_a[:n * step].reshape(n, step).mean(axis=1)
    voltage = truth.voltage_v[idx] + rng.normal(0.0, voltage_noise_v, n)
    current = current_gain * current + current_bias_a + rng.normal(0.0, current_noise_a, n)
    with path.open('w', newline='', encoding='utf-8') as handle:
        out = csv.writer(handle)
        out.writerow(['time_s', 'voltage_v', 'current_a', 'soc_true'])
        for k in range(n):
            out.writerow([f'{truth.t_s[idx[k]]:.3f}', f'{voltage[k]:.5f}', f'{current[k]:.4f}',
                          f'{truth.soc[idx[k]]:.6f}'])


def evaluations(path: Path, battery: Battery, estimators: tuple[str, ...] = ESTIMATORS, *,
                initial_soc: float = ESTIMATOR_SOC0,
                prognoser: PrognoserConfig | None = None) -> dict[str, Evaluation]:
    """`evaluate` (what `bhm-evaluate` runs) on the recording at `path`, per estimator, started
    at `initial_soc`; `prognoser` None: `soc_slope_ema` every 10 s."""
    recording = read_recording(path)
    if prognoser is None:
        prognoser = PrognoserConfig(methods=('soc_slope_ema',), period_s=10.0)
    return {name: evaluate(recording, battery, EvaluationConfig(
        tracker=TrackerConfig(estimator=name, initial_soc=initial_soc), prognoser=prognoser))
        for name in estimators}


def run_estimators(path: Path, battery: Battery,
                   estimators: tuple[str, ...] = ESTIMATORS) -> dict[str, tuple[float, ...]]:
    """Per estimator: (end SOC, MAX, RMSE, true end SOC), fractions, as `bhm-evaluate` gives."""
    rows = {}
    for name, result in evaluations(path, battery, estimators).items():
        m = result.metrics
        rows[name] = (m['soc_final'], m['soc_max_abs_error'], m['soc_rmse'], m['soc_true_final'])
    return rows


def report(mission: str, truth: str, results: list[dict[str, tuple[float, ...]]]) -> None:
    """One table per mission and truth: mean and spread over the seeds, beside the paper's."""
    names = tuple(results[0])
    true_end = np.array([r[names[0]][3] for r in results]) * 100
    paper_end, paper = PAPER[mission]
    print(f'\n{mission}, truth {truth}: {len(results)} seeds, true end SOC '
          f'{true_end.mean():.2f} % (paper {paper_end:.2f} %)')
    print(f'  {"method":6} {"end SOC %":>10} {"MAX %":>13} {"RMSE %":>15}   '
          f'{"paper: end / MAX / RMSE %":>26}')
    for name in names:
        arr = np.array([r[name][:3] for r in results]) * 100
        end, mx, rm = arr.mean(axis=0)
        ref = (f'{paper[name][0]:6.2f} / {paper[name][1]:.2f} / {paper[name][2]:.2f}'
               if name in paper else '')
        print(f'  {name:9} {end:10.2f} {mx:7.2f}±{arr[:, 1].std():<5.2f} '
              f'{rm:7.3f}±{arr[:, 2].std():<6.3f} (max {arr[:, 2].max():.3f})   {ref}')


def main(argv: list[str] | None = None) -> int:
    """Run every mission x truth x seed and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=5, help='sensor-noise seeds 0..N-1')
    parser.add_argument('--truths', default=','.join(TRUTHS))
    parser.add_argument('--missions', default=','.join(MISSIONS))
    parser.add_argument('--power-scale', type=float, default=1.0,
                        help='multiply the plans\' power (1.15 / 1.10 reproduce the paper\'s mean '
                             'currents, see the mission files)')
    parser.add_argument('--battery', type=Path, default=BATTERY_FILE)
    parser.add_argument('--estimators', default=','.join(ESTIMATORS),
                        help=f'comma-separated, of {", ".join(ESTIMATOR_NAMES)}')
    parser.add_argument('--csv-dir', type=Path, default=None, help='keep the CSVs here')
    args = parser.parse_args(argv)
    battery = load_battery(args.battery)
    truths = args.truths.split(',')
    missions = args.missions.split(',')
    estimators = tuple(args.estimators.split(','))
    bad = ([t for t in truths if t not in TRUTHS] + [m for m in missions if m not in MISSIONS]
           + [e for e in estimators if e not in ESTIMATOR_NAMES])
    if bad or args.seeds < 1:
        print(f'validate_paper001: unknown truth, mission or estimator {bad} (or --seeds < 1)',
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.csv_dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for mission in missions:
            power = mission_power(load_flight_plan(MISSIONS[mission]), SIM_DT_S,
                                  args.power_scale)
            for truth_kind in truths:
                started = time.perf_counter()
                truth = simulate_truth(truth_kind, battery, power)
                results = []
                for seed in range(args.seeds):
                    path = folder / f'{mission}_{truth_kind}_seed{seed}.csv'
                    sensor_csv(truth, path, np.random.default_rng(seed))
                    results.append(run_estimators(path, battery, estimators))
                report(mission, truth_kind, results)
                print(f'  (mean current {truth.current_a.mean():.1f} A, '
                      f'{time.perf_counter() - started:.0f} s)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
