"""Paper 000's claim, EKF against Ah counting, where it holds and where not (not a unit test):
docs/validation.md.

Paper 000 reports a lower SOC error for its EKF than for Ampere-hour (Coulomb) counting (RMSE
1.93e-4 against 7.21e-4, max 3.15e-4 against 1.34e-3) on its 6S 6 Ah pack, without saying what
made the count drift. A count is exact but for what it is given: its start and its current
sensor. This script flies a drone discharge on the paper's pack (config/battery_paper000_6s.yaml)
and runs the product's `cc` and `ekf` on it through `bhm_nodes.evaluation.offline.evaluate` (what
`bhm-evaluate --compare cc,ekf --initial-soc S` runs), in four cases:

- `exact`: the estimators start at the true SOC, the current sensor has noise only;
- `start-10%`: they start 10 % of SOC low (0.90 for a full pack);
- `bias+0.5A`: the current sensor reads 0.5 A more discharge than flows;
- `gain+3%`: the current sensor reads 3 % high.

The flight is the sample bag's mission (`bhm_nodes.tools.make_sample_bag.flight_legs`: a 4.2 kg
quadrotor, take-off, cruise legs, a payload drop, then a loiter) with 5 % turbulence, from a full
pack to the cut-off. Two truths:

- `rich`: `bhm_nodes.sim.truth.TruthCell` (SOC-dependent resistances, a Butler-Volmer term, an
  OCV a few mV per cell off the file's), with the file's capacity so that only the sensor and the
  start can make the count drift: the EKF's Thevenin model is then wrong by what any
  identified model misses;
- `same`: the battery file's own Thevenin model (the EKF's model is exact).

The sensor (bench/validate_paper001.py's, 10 Hz) adds N(0, 20 mV) to the voltage and
N(0, 0.25 A) to the current, seeded.

    PYTHONPATH=. .venv/bin/python bench/validate_paper000.py [--seeds 1] [--truths rich,same]
        [--polarization-noise V2_PER_S]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.models import simulate
from bhm_nodes.sim.flight import Multirotor, power_profile
from bhm_nodes.sim.truth import TruthCell, simulate_power
from bhm_nodes.tools.make_sample_bag import flight_legs

from validate_paper001 import SIM_DT_S, Truth, evaluations, sensor_csv

ROOT = Path(__file__).resolve().parents[1]
BATTERY_FILE = ROOT / 'config' / 'battery_paper000_6s.yaml'
TRUTHS = ('rich', 'same')
TRUTH_SOC0 = 1.0            # paper 000: every flight from a fully charged battery
VOLTAGE_NOISE_V = 0.020
CURRENT_NOISE_A = 0.25
FLIGHT_SEED = 0             # the turbulence; the sensor seeds are --seeds
# name: (estimators' start minus the true start, current bias A, current gain)
CASES = {'exact': (0.0, 0.0, 1.0), 'start-10%': (-0.10, 0.0, 1.0),
         'bias+0.5A': (0.0, 0.5, 1.0), 'gain+3%': (0.0, 0.0, 1.03)}
PAPER = {'ekf': (0.0193, 0.0315), 'cc': (0.0721, 0.134)}     # RMSE, MAX in % (paper 000)


def fly(kind: str, battery: Battery) -> Truth:
    """The mission on truth `kind` from a full pack, ended at the loaded voltage's cut-off."""
    power = power_profile(flight_legs(Multirotor()), SIM_DT_S, total_s=3000.0,
                          rng=np.random.default_rng(FLIGHT_SEED))
    if kind == 'rich':
        cell = TruthCell(ocv=battery.model.ocv, capacity_ah=battery.capacity_ah,
                         series=battery.series, initial_soc=TRUTH_SOC0)
        out = simulate_power(cell, power, SIM_DT_S)
        truth = Truth(out['t_s'], out['voltage_v'], out['current_a'], out['soc'])
    elif kind == 'same':
        model = battery.model
        res = simulate(model, model.initial_state(TRUTH_SOC0), SIM_DT_S, power_w=power)
        truth = Truth(res.time_s[:-1], res.voltage_v, res.current_a,
                      np.asarray(model.soc(res.states[:-1])))
    else:
        msg = f'unknown truth {kind!r}; expected one of {TRUTHS}'
        raise ValueError(msg)
    below = np.flatnonzero(~(truth.voltage_v > battery.v_eod_v))
    if not below.size:
        msg = f'truth {kind!r} did not reach the cut-off in {power.size * SIM_DT_S:.0f} s'
        raise RuntimeError(msg)
    end = below[0]
    return Truth(truth.t_s[:end], truth.voltage_v[:end], truth.current_a[:end], truth.soc[:end])


def main(argv: list[str] | None = None) -> int:
    """Run every truth x case x seed and print one table per truth."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=1, help='sensor-noise seeds 0..N-1')
    parser.add_argument('--truths', default=','.join(TRUTHS))
    parser.add_argument('--battery', type=Path, default=BATTERY_FILE)
    parser.add_argument('--polarization-noise', type=float, default=None,
                        help="the EKF's polarization process noise, V^2/s (default: the "
                             "battery file's; paper 000's eq 15 gives 5e-3)")
    args = parser.parse_args(argv)
    battery = load_battery(args.battery)
    if args.polarization_noise is not None:
        if not args.polarization_noise >= 0 or len(battery.tuning.process_noise_density) != 2:
            print('validate_paper000: --polarization-noise needs a value >= 0 and a Thevenin '
                  'battery', file=sys.stderr)
            return 2
        q_soc = battery.tuning.process_noise_density[0]
        battery = replace(battery, tuning=replace(
            battery.tuning, process_noise_density=(q_soc, args.polarization_noise)))
    truths = args.truths.split(',')
    bad = [t for t in truths if t not in TRUTHS]
    if bad or args.seeds < 1:
        print(f'validate_paper000: unknown truth {bad} (or --seeds < 1)', file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        for kind in truths:
            started = time.perf_counter()
            truth = fly(kind, battery)
            print(f'\ntruth {kind}, process noise {battery.tuning.process_noise_density}: '
                  f'{truth.t_s[-1]:.0f} s to the cut-off, mean current '
                  f'{truth.current_a.mean():.1f} A, SOC {truth.soc[0]:.3f} -> '
                  f'{truth.soc[-1]:.3f}; {args.seeds} seeds, SOC error in %')
            print(f'  {"case":10} {"CC RMSE":>8} {"CC MAX":>7} {"EKF RMSE":>9} {"EKF MAX":>8}'
                  '   lower RMSE')
            for case, (offset, bias_a, gain) in CASES.items():
                rows = []
                for seed in range(args.seeds):
                    path = Path(tmp) / f'{kind}_{case}_{seed}.csv'
                    sensor_csv(truth, path, np.random.default_rng(seed),
                               voltage_noise_v=VOLTAGE_NOISE_V, current_noise_a=CURRENT_NOISE_A,
                               current_bias_a=bias_a, current_gain=gain)
                    results = evaluations(path, battery, ('cc', 'ekf'),
                                          initial_soc=TRUTH_SOC0 + offset)
                    rows.append([100.0 * results[name].metrics[key] for name in ('cc', 'ekf')
                                 for key in ('soc_rmse', 'soc_max_abs_error')])
                cc_rmse, cc_max, ekf_rmse, ekf_max = np.mean(rows, axis=0)
                better = 'EKF' if ekf_rmse < cc_rmse else 'CC'
                print(f'  {case:10} {cc_rmse:8.3f} {cc_max:7.3f} {ekf_rmse:9.3f} {ekf_max:8.3f}'
                      f'   {better}')
            print(f'  ({time.perf_counter() - started:.0f} s)')
    print(f'\npaper 000: CC RMSE {PAPER["cc"][0]} %, MAX {PAPER["cc"][1]} %; '
          f'EKF RMSE {PAPER["ekf"][0]} %, MAX {PAPER["ekf"][1]} %')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
