"""Paper 001's EOD comparison (Tables 7-9) on its two missions (not a unit test):
docs/validation.md.

Paper 001 (section 3.2) predicts the end of discharge, the SOC floor of 20 %, by extrapolating
each estimator's SOC along its recent slope, smoothed by an exponential moving average (its
eq 2.7), and compares the prediction with a reference: the time at which the battery, drawing
the mission's mean current from its start at 95 %, reaches 20 %. Table 7 predicts at the end of
the delivery mission; Table 8 at the end of the facade inspection; Table 9 ("corrected") at
614.6 s, before the facade's landing, whose falling current delayed every Table 8 prediction.

This script flies the same cases as bench/validate_paper001.py (its truth simulation, sensor and
`bhm_nodes.evaluation.offline.evaluate`, imported from it) and reads the product's
`soc_slope_ema` prediction (`bhm_nodes.prognosis.prognoser`) of each estimator at the paper's
instants. Columns:

- reference: the paper's, `(0.95 - floor) T / (0.95 - SOC(T))` for a mission of length T (the
  truth's own mean discharge rate held: the constant mean current the paper assumes);
- flown on: when the truth reaches the floor if it keeps the mission's last load after the
  plan (the files' `after_last_leg: repeat`), the EOD a pilot would meet;
- per estimator, the EOD predicted and its deviation from the reference and from the flown-on
  EOD, mean over the seeds; the paper's EOD, the deviation it prints, and that deviation
  recomputed against its reference.

By default each mission's power is scaled as its file says reproduces the paper's mean current
(delivery x 1.15, facade x 1.10): the EOD reference depends on the mission's current, the SOC
tables much less. The estimator starts at 100 %, the truth at 95 %, as in the paper.

    PYTHONPATH=. .venv/bin/python bench/validate_paper001_eod.py [--seeds 1] [--truths same]
        [--missions delivery,facade] [--power-scale S] [--ema-tau-s 30.0]
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES
from bhm_nodes.core.flight_plan import load_flight_plan
from bhm_nodes.evaluation.offline import Evaluation, point_eod_s
from bhm_nodes.prognosis import PrognoserConfig
from bhm_nodes.sim.truth import simulate_power

from validate_paper001 import (BATTERY_FILE, ESTIMATORS, MISSIONS, SIM_DT_S, TRUTH_SOC0, TRUTHS,
                               Truth, evaluations, mission_power, rich_cell, sensor_csv,
                               simulate_truth)

# The power scale that gives the paper's mean current (the mission files' assumptions).
PAPER_POWER_SCALE = {'delivery': 1.15, 'facade': 1.10}
# Paper 001 Tables 7-9: the instant of the prediction (None: the end of the mission), the
# reference EOD (s) and per estimator the predicted EOD (s) and the deviation the paper prints
# (%). Tables 8 and 9 divide by the predicted EOD, Table 7 by the reference.
PAPER = {
    'delivery': [('end (Table 7)', None, 1028.2,
                  {'cc': (1183.8, 15.13), 'ekf': (1036.7, 0.82), 'ukf': (1030.1, 0.18)})],
    'facade': [('end (Table 8)', None, 1133.8,
                {'cc': (1485.9, 23.69), 'ekf': (1442.7, 21.41), 'ukf': (1386.7, 18.24)}),
               ('614.6 s (Table 9)', 614.6, 1133.8,
                {'cc': (1179.1, 3.84), 'ekf': (1115.1, 1.68), 'ukf': (1145.4, 1.01)})],
}


def reference_eod_s(truth: Truth, duration_s: float, soc_floor: float) -> float:
    """The paper's reference: the floor reached at the mission's mean discharge rate held."""
    soc_end = float(np.interp(duration_s, truth.t_s, truth.soc))
    return (TRUTH_SOC0 - soc_floor) * duration_s / (TRUTH_SOC0 - soc_end)


def flown_on_eod_s(kind: str, battery: Battery, power_w: np.ndarray, truth: Truth,
                   soc_floor: float) -> float:
    """When the truth reaches the floor keeping the mission's last power after the plan.

    The plan is flown on for the time the last current would take to the floor, plus 10 s: the
    current grows as the voltage falls, so the floor comes sooner (and well below the floor
    the power can no longer be delivered). The richer truth is the mission's own cell (sized by
    the identical model's mean current over the mission, not over the longer flight).
    """
    need_s = (truth.soc[-1] - soc_floor) * 3600.0 * battery.capacity_ah / truth.current_a[-1]
    extra = np.full(int(round((max(need_s, 0.0) + 10.0) / SIM_DT_S)), power_w[-1])
    longer = np.concatenate([power_w, extra])
    if kind == 'rich':
        mission_mean_a = float(np.mean(simulate_truth('same', battery, power_w).current_a))
        out = simulate_power(rich_cell(battery, mission_mean_a), longer, SIM_DT_S)
        t_s, soc = out['t_s'], out['soc']
    else:
        flown = simulate_truth(kind, battery, longer)
        t_s, soc = flown.t_s, flown.soc
    below = np.flatnonzero(soc <= soc_floor)
    return float(t_s[below[0]]) if below.size else math.inf


def predicted_eod_s(result: Evaluation, at_s: float) -> float:
    """The last `soc_slope_ema` point prediction made at or before `at_s`."""
    rows = [p for p in result.predictions if p.method == 'soc_slope_ema' and p.t_s <= at_s + 1e-9]
    if not rows:
        msg = f'no soc_slope_ema prediction by {at_s:.1f} s'
        raise RuntimeError(msg)
    return point_eod_s(rows[-1])


def report(mission: str, truth: str, duration_s: float, ref_s: float, flown_s: float,
           mean_current_a: float, eods: list[dict[str, dict[str, float]]]) -> None:
    """Per prediction instant: ours (mean, spread over the seeds) beside the paper's."""
    print(f'\n{mission}, truth {truth}: {len(eods)} seeds, mission {duration_s:.1f} s, '
          f'mean current {mean_current_a:.1f} A; reference EOD {ref_s:.1f} s, '
          f'flown on {flown_s:.1f} s')
    for label, at, paper_ref, paper in PAPER[mission]:
        print(f'  predicted at {label}: paper reference {paper_ref:.1f} s')
        print(f'    {"method":6} {"EOD s":>14} {"dev. from ref":>14} {"from flown on":>14}   '
              f'{"paper: EOD s / dev. %":>22}   {"paper dev. from its ref":>23}')
        for name in eods[0][label]:
            eod = np.array([e[label][name] for e in eods])
            dev = 100.0 * (eod - ref_s) / ref_s
            dev_flown = 100.0 * (eod - flown_s) / flown_s
            ref = ''
            if name in paper:
                p_eod, p_dev = paper[name]
                ref = (f'{p_eod:8.1f} / {p_dev:5.2f}      '
                       f'{100.0 * (p_eod - paper_ref) / paper_ref:+7.2f} %')
            print(f'    {name:6} {eod.mean():8.1f}±{eod.std():<5.1f} {dev.mean():+8.2f} %     '
                  f'{dev_flown.mean():+8.2f} %     {ref}')


def main(argv: list[str] | None = None) -> int:
    """Run every mission x truth x seed and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=1, help='sensor-noise seeds 0..N-1')
    parser.add_argument('--truths', default='same',
                        help=f'comma-separated, of {", ".join(TRUTHS)} (same: the paper\'s case)')
    parser.add_argument('--missions', default=','.join(MISSIONS))
    parser.add_argument('--power-scale', type=float, default=None,
                        help='multiply the plans\' power (default: delivery 1.15, facade 1.10, '
                             'the paper\'s mean currents)')
    parser.add_argument('--ema-tau-s', type=float, default=PrognoserConfig().ema_tau_s,
                        help='time constant of the SOC slope\'s moving average (the prognoser\'s)')
    parser.add_argument('--battery', type=Path, default=BATTERY_FILE)
    parser.add_argument('--estimators', default=','.join(ESTIMATORS),
                        help=f'comma-separated, of {", ".join(ESTIMATOR_NAMES)}')
    args = parser.parse_args(argv)
    battery = load_battery(args.battery)
    truths = args.truths.split(',')
    missions = args.missions.split(',')
    estimators = tuple(args.estimators.split(','))
    bad = ([t for t in truths if t not in TRUTHS] + [m for m in missions if m not in MISSIONS]
           + [e for e in estimators if e not in ESTIMATOR_NAMES])
    if bad or args.seeds < 1 or not args.ema_tau_s > 0:
        print(f'validate_paper001_eod: unknown truth, mission or estimator {bad} '
              '(or --seeds < 1, --ema-tau-s <= 0)', file=sys.stderr)
        return 2
    prognoser = PrognoserConfig(methods=('soc_slope_ema',), period_s=1.0,
                                ema_tau_s=args.ema_tau_s)
    with tempfile.TemporaryDirectory() as tmp:
        for mission in missions:
            plan = load_flight_plan(MISSIONS[mission])
            scale = PAPER_POWER_SCALE[mission] if args.power_scale is None else args.power_scale
            power = mission_power(plan, SIM_DT_S, scale)
            for kind in truths:
                started = time.perf_counter()
                truth = simulate_truth(kind, battery, power)
                ref = reference_eod_s(truth, plan.duration_s, battery.soc_floor)
                flown = flown_on_eod_s(kind, battery, power, truth, battery.soc_floor)
                eods = []
                for seed in range(args.seeds):
                    path = Path(tmp) / f'{mission}_{kind}_seed{seed}.csv'
                    sensor_csv(truth, path, np.random.default_rng(seed))
                    results = evaluations(path, battery, estimators, prognoser=prognoser)
                    eods.append({label: {name: predicted_eod_s(r, plan.duration_s
                                                               if at is None else at)
                                         for name, r in results.items()}
                                 for label, at, _, _ in PAPER[mission]})
                report(mission, kind, plan.duration_s, ref, flown,
                       float(truth.current_a.mean()), eods)
                print(f'  (scale {scale:.2f}, {time.perf_counter() - started:.0f} s)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
