"""`bhm-simulate`: fly a flight plan on a simulated battery and write a recording.

    bhm-simulate --flight-plan PLAN.yaml --battery BATTERY.yaml --output PATH
        [--truth {battery,pybamm}] [--pybamm-set Ecker2015] [--series N] [--parallel M]
        [--initial-soc 1.0] [--rate-hz 10] [--voltage-noise-std 0] [--current-noise-std 0]
        [--current-bias 0] [--seed 0] [--v-eod V] [--format {mcap-bag,csv}]
        [--thermal-h 25] [--max-duration-s 14400] [--after-eod-s 1] [--overwrite]

The truth flies the plan from t = 0 until its loaded voltage reaches the cut-off, and
`--after-eod-s` past it (or to the end of the plan when `after_last_leg` is `rest`, or
`--max-duration-s`): the battery file's own model (`--truth battery`),
or a PyBaMM DFN cell with a lumped thermal model scaled to a `--series` x `--parallel` pack
(`--truth pybamm`; topology and cut-off default to the battery file's, when one is given).
PATH is a new rosbag2 MCAP directory with `/battery/state` (measured: noise and bias) and
`/truth/battery_state` (`percentage` = true SOC), or a CSV recording with `soc_true`; both replay
with `sensor_replay` and evaluate with `bhm-evaluate`. A summary goes to stdout. Bad input
exits with status 2 and one line on stderr.
"""
from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

from bhm_nodes.core.battery import Battery, BatteryFileError, load_battery
from bhm_nodes.core.flight_plan import FlightPlan, FlightPlanError, load_flight_plan
from bhm_nodes.sim.mission import SimulationError, TruthFlight, fly_battery, measure
from bhm_nodes.sim.output import write_bag, write_csv
from bhm_nodes.tools.cli import (add_progress_option, make_parser, progress_bar, run_cli,
                                summary_of)

PROG = 'bhm-simulate'
TRUTHS = ('battery', 'pybamm')
FORMATS = ('mcap-bag', 'csv')


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        msg = f'must be >= 1, got {value}'
        raise argparse.ArgumentTypeError(msg)
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        msg = f'must be a number > 0, got {text}'
        raise argparse.ArgumentTypeError(msg)
    return value


def _nonnegative_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        msg = f'must be a number >= 0, got {text}'
        raise argparse.ArgumentTypeError(msg)
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    parser = make_parser(PROG, summary_of(__doc__) + '\n\n' + __doc__.split('\n\n')[2])
    parser.add_argument('--flight-plan', type=Path, required=True, help='flight plan YAML')
    parser.add_argument('--battery', type=Path, default=None,
                        help='battery file: the truth with --truth battery (required); with '
                        '--truth pybamm the default pack topology and cut-off')
    parser.add_argument('--output', type=Path, required=True,
                        help='bag directory (mcap-bag) or CSV file (csv) to create')
    parser.add_argument('--truth', choices=TRUTHS, default='battery',
                        help="what flies the plan: the battery file's model, or a PyBaMM cell")
    parser.add_argument('--pybamm-set', default='Ecker2015',
                        help='PyBaMM parameter set (one that holds the plan\'s rate)')
    parser.add_argument('--series', type=_positive_int, default=None,
                        help='PyBaMM cells in series (default: the battery file\'s, else 1)')
    parser.add_argument('--parallel', type=_positive_int, default=None,
                        help='PyBaMM cells in parallel (default: the battery file\'s, else 1)')
    parser.add_argument('--initial-soc', type=_positive_float, default=1.0,
                        help='true SOC at t = 0, rested (0 < SOC <= 1)')
    parser.add_argument('--rate-hz', type=_positive_float, default=10.0,
                        help='sample rate, Hz')
    parser.add_argument('--voltage-noise-std', type=_nonnegative_float, default=0.0,
                        help='sensor voltage noise, V (pack)')
    parser.add_argument('--current-noise-std', type=_nonnegative_float, default=0.0,
                        help='sensor current noise, A (pack)')
    parser.add_argument('--current-bias', type=float, default=0.0,
                        help='sensor current bias, A (pack, discharge positive)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the sensor noise')
    parser.add_argument('--v-eod', type=_positive_float, default=None,
                        help='cut-off voltage of the pack, V (default: the battery file\'s; '
                        'PyBaMM without a battery file: series x the set\'s lower limit)')
    parser.add_argument('--format', dest='out_format', choices=FORMATS, default='mcap-bag',
                        help='a rosbag2 MCAP directory or a CSV file')
    parser.add_argument('--thermal-h', type=_positive_float, default=25.0,
                        help='PyBaMM heat transfer coefficient, W/m2K (lumped thermal model)')
    parser.add_argument('--max-duration-s', type=_positive_float, default=14400.0,
                        help='longest flight simulated when the cut-off is not reached, s')
    parser.add_argument('--after-eod-s', type=_nonnegative_float, default=1.0,
                        help='keep flying this long after the truth reaches the cut-off, so that '
                        'a noisy measured voltage crosses it too (PyBaMM: not below the set\'s '
                        'own lower voltage limit)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    add_progress_option(parser)
    return parser


def _fly_pybamm(args: argparse.Namespace, plan: FlightPlan,
                battery: Battery | None) -> tuple[TruthFlight, str]:
    from bhm_nodes.sim.pybamm_cell import Pack, fly_pybamm, pybamm_cell

    cell = pybamm_cell(args.pybamm_set, heat_transfer_w_m2k=args.thermal_h)
    series = args.series or (battery.series if battery else 1)
    parallel = args.parallel or (battery.parallel if battery else 1)
    v_eod = args.v_eod or (battery.v_eod_v if battery else series * cell.v_min_v)
    with progress_bar(enabled=args.progress, total=None, desc='PyBaMM', unit='leg') as bar:
        def advance(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        truth = fly_pybamm(cell, plan, Pack(series, parallel, v_eod),
                           initial_soc=args.initial_soc, rate_hz=args.rate_hz,
                           max_duration_s=args.max_duration_s, after_eod_s=args.after_eod_s,
                           progress=advance)
    label = (f'PyBaMM {cell.set_name} DFN, lumped thermal (h = {cell.heat_transfer_w_m2k:g} '
             f'W/m2K), {series}S{parallel}P of {cell.capacity_ah:.4g} Ah cells (nominal '
             f'{cell.nominal_capacity_ah:.4g} Ah); SOC counted against the equilibrium capacity')
    return truth, label


def _end_line(truth: TruthFlight) -> str:
    reason, cut = truth.end_reason, f'{truth.v_eod_v:.4g} V'
    if reason == 'cut-off':
        past = float(truth.time_s[-1]) - truth.eod_s
        return (f'true EOD (loaded voltage reaches {cut}) at {truth.eod_s:.1f} s (flown '
                f'{past:.1f} s past it)')
    if reason == 'empty':
        return (f'true EOD: the model\'s SOC reached 0 at {truth.eod_s:.1f} s, before the '
                f'loaded voltage reached {cut} (its OCV is clamped at SOC 0)')
    if reason == 'collapse':
        return (f'true EOD: at {truth.eod_s:.1f} s the battery can no longer deliver the leg\'s '
                'power (voltage collapse)')
    return f'true EOD: not reached (cut-off {cut}; the flight ended: {reason})'


def _summary(truth: TruthFlight, label: str, args: argparse.Namespace) -> str:
    duration = float(truth.time_s[-1])
    lines = [f'truth: {label}',
             f'flight {duration:.1f} s, {len(truth.time_s)} samples at {args.rate_hz:g} Hz '
             f'(plan legs {truth.plan_end_s:.1f} s)']
    lines.append(_end_line(truth))
    mean_i = truth.delivered_ah * 3600.0 / duration if duration > 0 else math.nan
    lines.append(f'true SOC {truth.soc[0]:.4f} -> {truth.soc[-1]:.4f}; delivered '
                 f'{truth.delivered_ah:.3f} Ah ({100 * truth.delivered_ah / truth.capacity_ah:.1f}'
                 f' % of {truth.capacity_ah:.3f} Ah), {truth.delivered_wh:.1f} Wh; mean current '
                 f'{mean_i:.2f} A; voltage {truth.voltage_v.min():.3f}-{truth.voltage_v.max():.3f}'
                 ' V')
    if args.truth == 'pybamm':
        lines.append(f'cell temperature {truth.temperature_c.min():.2f}-'
                     f'{truth.temperature_c.max():.2f} degC (peak '
                     f'{truth.temperature_c.max():.2f} degC)')
        if math.isfinite(truth.eod_s) and truth.delivered_ah < 0.5 * truth.capacity_ah * (
                truth.soc[0]):
            lines.append('note: the cell delivered less than half of its charge before the '
                         'cut-off: this set cannot hold the plan\'s rate (pick one that holds it, '
                         'not Chen2020)')
    return '\n'.join(lines)


def _check_output(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        msg = f'output {str(path)!r} exists (use --overwrite to replace it)'
        raise ValueError(msg)


def _replace_output(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)


def run(args: argparse.Namespace) -> int:
    """Load, fly, measure, write, summarize; raises on bad input."""
    plan = load_flight_plan(args.flight_plan)
    if args.truth == 'battery' and args.battery is None:
        msg = '--truth battery needs --battery (the battery file whose model is the truth)'
        raise ValueError(msg)
    if args.truth == 'battery' and (args.series or args.parallel):
        msg = '--series/--parallel apply to --truth pybamm (a battery file has its own pack)'
        raise ValueError(msg)
    battery = load_battery(args.battery) if args.battery is not None else None
    _check_output(args.output, args.overwrite)
    if args.truth == 'battery' and battery is not None:
        truth = fly_battery(battery, plan, initial_soc=args.initial_soc, v_eod_v=args.v_eod,
                            rate_hz=args.rate_hz, max_duration_s=args.max_duration_s,
                            after_eod_s=args.after_eod_s)
        label = f'battery file {str(args.battery)!r} ({battery.name}, {battery.model.name})'
    else:
        truth, label = _fly_pybamm(args, plan, battery)
    recording = measure(truth, voltage_noise_std_v=args.voltage_noise_std,
                        current_noise_std_a=args.current_noise_std,
                        current_bias_a=args.current_bias, seed=args.seed)
    _replace_output(args.output)
    if args.out_format == 'csv':
        write_csv(args.output, recording)
    else:
        write_bag(args.output, recording,
                  technology='lion' if args.truth == 'pybamm' else 'lipo')
    print(_summary(truth, label, args))
    noise = (f'voltage noise {args.voltage_noise_std:g} V, current noise '
             f'{args.current_noise_std:g} A, bias {args.current_bias:+g} A, seed {args.seed}')
    print(f'sensor: {noise}')
    print(f'wrote {args.output} ({args.out_format})')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `bhm-simulate`; 0 on success, 2 on bad input (one line on stderr)."""
    errors = (FlightPlanError, BatteryFileError, SimulationError, ValueError, OSError)
    return run_cli(PROG, build_parser(), run, errors, argv)


if __name__ == '__main__':
    sys.exit(main())
