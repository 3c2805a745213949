"""`bhm-identify`: identify a battery model from an HPPC test and write a battery file.

    bhm-identify HPPC_FILE --model {thevenin,rc2} --capacity-ah Q --output battery.yaml
        [--ocv-file FILE] [--series N] [--parallel M] [--current-sign SIGN] [--plot PNG]
        [--v-eod V] [--v-max V] [--format FMT] [--ocv-model {table,polynomial}]
        [--instance N] ...

HPPC_FILE is a CSV recording (`time_s, voltage_v, current_a`), a rosbag2 with `BatteryState`, an Arbin
export (BTC `*_Wb_1.CSV`), detected from the header, or a PX4 ULog / ArduPilot DataFlash log,
detected from its first bytes (`--instance` picks the battery). The test is of one cell (or
whatever unit was tested); `--series`/`--parallel` say how many make the battery, and the file's
parameters stay per cell with the pack scaling in `pack`. `--v-eod`/`--v-max` are per cell. The
written file is loaded back with the product's loader and the model re-simulated over the whole
test; the fit report goes to stdout. Bad input exits with status 2 and one line on stderr.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bhm_nodes.core.battery import BatteryFileError, load_battery, write_battery_file
from bhm_nodes.identify.battery_file import battery_document
from bhm_nodes.core.input_checks import InputLimits, check_recording
from bhm_nodes.identify.hppc import (
    MODELS, OCV_MODELS, TAU_MODES, WINDOWS, IdentifyConfig, identify_hppc)
from bhm_nodes.identify.ocv_fit import slow_branch
from bhm_nodes.identify.readers import FORMATS, read_test_file
from bhm_nodes.identify.report import fit_report, validate
from bhm_nodes.identify.segment import HppcError, SegmentConfig
from bhm_nodes.recordings.recording import CURRENT_SIGNS, DEFAULT_TOPIC, RecordingError
from bhm_nodes.tools.cli import (add_progress_option, make_parser, progress_bar, run_cli,
                                summary_of)

PROG = 'bhm-identify'


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        msg = f'must be >= 1, got {value}'
        raise argparse.ArgumentTypeError(msg)
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        msg = f'must be >= 0, got {value}'
        raise argparse.ArgumentTypeError(msg)
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        msg = f'must be > 0, got {value}'
        raise argparse.ArgumentTypeError(msg)
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    parser = make_parser(PROG, summary_of(__doc__) + '\n\n' + __doc__.split('\n\n')[2])
    parser.add_argument('hppc_file', type=Path, metavar='HPPC_FILE',
                        help='HPPC test: CSV, bag, Arbin export, PX4 ULog or ArduPilot '
                        'DataFlash log')
    parser.add_argument('--model', choices=MODELS, required=True,
                        help='equivalent-circuit model to identify')
    parser.add_argument('--capacity-ah', type=_positive_float, required=True,
                        help='nominal capacity of the tested cell, Ah (the measured one is used '
                        'when the test runs from full charge to the cut-off)')
    parser.add_argument('--output', type=Path, required=True, help='battery file to write')
    parser.add_argument('--ocv-file', type=Path, default=None,
                        help='slow discharge / pseudo-OCV test to take the OCV shape from')
    parser.add_argument('--series', type=_positive_int, default=1,
                        help='cells (tested units) in series in the battery')
    parser.add_argument('--parallel', type=_positive_int, default=1,
                        help='cells (tested units) in parallel in the battery')
    parser.add_argument('--current-sign', choices=CURRENT_SIGNS, default=None,
                        help='sign of the files\' current (default: the format\'s own, '
                        'discharge-positive for CSV, discharge-negative for Arbin)')
    parser.add_argument('--format', dest='file_format', choices=FORMATS, default='auto',
                        help='format of HPPC_FILE (default: from its suffix and header)')
    parser.add_argument('--ocv-format', choices=FORMATS, default='auto',
                        help='format of the OCV file')
    parser.add_argument('--topic', default=DEFAULT_TOPIC, help='BatteryState topic of a bag')
    parser.add_argument('--instance', type=_non_negative_int, default=0,
                        help='battery instance in a flight log (both files): the '
                        'battery_status instance of a ULog, the BAT Inst of a DataFlash log '
                        '(default: %(default)s, the first battery)')
    parser.add_argument('--plot', type=Path, default=None, help='PNG to write')
    parser.add_argument('--v-eod', type=_positive_float, default=None,
                        help='cut-off voltage per cell (default: where the runs from full '
                        'charge to the cut-off ended, else the record\'s minimum)')
    parser.add_argument('--v-max', type=_positive_float, default=None,
                        help='maximum voltage per cell (default: the record\'s maximum)')
    parser.add_argument('--ocv-model', choices=OCV_MODELS, default='table',
                        help='OCV curve written: a table of points, or a polynomial')
    parser.add_argument('--tau-mode', choices=TAU_MODES, default='joint',
                        help='time constants shared by all SOC levels, or per level')
    parser.add_argument('--window', choices=WINDOWS, default='block',
                        help='what each level is fitted over: block = its pulses, their '
                        'relaxation, the following SOC step and rest; pulse = the pulses and '
                        'their relaxation only')
    parser.add_argument('--smoothing', type=float, default=1.0,
                        help='curvature penalty on the joint resistance tables (0 = none)')
    parser.add_argument('--cut-off-steps', action='store_true',
                        help='also fit the SOC step that ends at the cut-off (closer voltage at '
                        'the end of discharge, biased branches at the lowest level)')
    parser.add_argument('--initial-soc', type=float, default=None,
                        help='SOC at the first sample, for a record without a full charge')
    parser.add_argument('--max-pulse-s', type=_positive_float, default=60.0,
                        help='longest current step taken as a pulse, s')
    parser.add_argument('--ocv-rest-s', type=_positive_float, default=600.0,
                        help='shortest rest whose end voltage is an OCV point, s')
    parser.add_argument('--min-levels', type=_positive_int, default=3,
                        help='fewest SOC levels with pulses the test must have')
    parser.add_argument('--name', default=None, help='battery name (default: output file stem)')
    add_progress_option(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    """Identify, write, reload, re-simulate, report; raises on bad input."""
    config = IdentifyConfig(
        capacity_ah=args.capacity_ah, model=args.model, tau_mode=args.tau_mode,
        window=args.window, ocv_model=args.ocv_model, initial_soc=args.initial_soc,
        v_eod_v=args.v_eod, v_max_v=args.v_max, min_levels=args.min_levels,
        smoothing=args.smoothing, cut_off_steps=args.cut_off_steps,
        segment=SegmentConfig(max_pulse_s=args.max_pulse_s, ocv_rest_s=args.ocv_rest_s))
    record = read_test_file(args.hppc_file, file_format=args.file_format,
                            current_sign=args.current_sign, topic=args.topic,
                            instance=args.instance)
    check_recording(record, InputLimits.of_pack(capacity_ah=args.capacity_ah),
                    current_sign=args.current_sign)
    shape = None
    if args.ocv_file is not None:
        ocv_record = read_test_file(args.ocv_file, file_format=args.ocv_format,
                                    current_sign=args.current_sign, topic=args.topic,
                                    instance=args.instance)
        shape = slow_branch(ocv_record.time_s, ocv_record.voltage_v, ocv_record.current_a,
                            args.capacity_ah)
    with progress_bar(enabled=args.progress, total=config.ocv_iterations + 1,
                      desc='fit rounds', unit='round') as bar:
        ident = identify_hppc(record, config, ocv_shape=shape,
                              progress=lambda done, _total: bar.update(done - bar.n))
    document = battery_document(ident, series=args.series, parallel=args.parallel,
                                name=args.name or args.output.stem,
                                source=f'bhm-identify {args.hppc_file}'
                                + (f' with OCV from {args.ocv_file}' if args.ocv_file else ''))
    write_battery_file(document, args.output)
    battery = load_battery(args.output)
    sim = validate(ident, battery)
    print(fit_report(ident, sim))
    if shape is not None:
        print(f'  OCV file: {shape.branch} at {shape.current_a:.3g} A over {shape.duration_s:.0f} '
              f's, {shape.capacity_ah:.4f} Ah')
    print(f'wrote {args.output} ({battery.series}S{battery.parallel}P, {battery.model.name}, '
          f'{battery.capacity_ah:.4g} Ah)')
    if args.plot is not None:
        from bhm_nodes.identify.plot import plot_identification
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        print(f'wrote {plot_identification(ident, sim, args.plot)}')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `bhm-identify`; 0 on success, 2 on bad input (one line on stderr)."""
    errors = (HppcError, RecordingError, BatteryFileError, ValueError, OSError)
    return run_cli(PROG, build_parser(), run, errors, argv)


if __name__ == '__main__':
    sys.exit(main())
