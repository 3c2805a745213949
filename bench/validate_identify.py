"""Validation of `bhm-identify` (not a unit test): prints the figures in docs/validation.md.

(a) PyBaMM truth: a DFN cell with a lumped thermal model runs an HPPC test; an rc2 model is
    identified from it (through the same code as `bhm-identify`, battery file written and
    loaded back), then predicts open-loop the voltage of a separate drone-like constant-power
    discharge of the same cell, driven by its current. Variants measure what each option buys.
(b) The real LG HG2 HPPC tests in ../shared/data (5, 25 and 45 degC): identified parameters,
    measured capacity and the whole-test voltage RMSE of the re-simulated battery file; at
    25 degC also with the C/25 pseudo-OCV file.

    .venv/bin/python bench/validate_identify.py [--part pybamm|lg|all] [--set Ecker2015]
        [--plots DIR]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
import numpy as np

from bhm_nodes.core.battery import Battery, load_battery, write_battery_file
from bhm_nodes.identify.battery_file import battery_document
from bhm_nodes.identify.hppc import IdentifyConfig, Identification, identify_hppc
from bhm_nodes.identify.report import fit_report, simulate_battery, validate
from bhm_nodes.identify.ocv_fit import OcvShape, slow_branch
from bhm_nodes.identify.plot import plot_identification
from bhm_nodes.identify.readers import read_arbin, read_test_file
from bhm_nodes.recordings.recording import Recording
from bhm_nodes.sim.pybamm_cell import (
    PybammCell, delivered_ah, drone_steps, hppc_steps, pybamm_cell, run_experiment, slow_steps)

DATA = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / \
    'lg_hg2_btc_oxford_brookes'
HEAT_TRANSFER_W_M2K = 25.0   # forced air on a flying drone's pack: set deliberately


def write_and_load(ident: Identification, folder: Path, name: str) -> Battery:
    """The product's one path: battery file written, then loaded by `load_battery`."""
    path = folder / f'{name}.yaml'
    write_battery_file(battery_document(ident, name=name), path)
    return load_battery(path)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


# --- (a) PyBaMM ----------------------------------------------------------------------------------

def predict(battery: Battery, rec: Recording) -> np.ndarray:
    return simulate_battery(battery, rec.time_s, rec.current_a, soc0=1.0)


def plot_drone(drone: Recording, predicted: np.ndarray, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True,
                                      constrained_layout=True)
    top.plot(drone.time_s / 60, drone.voltage_v, lw=1, label='PyBaMM DFN')
    top.plot(drone.time_s / 60, predicted, lw=1, label='rc2 identified from the HPPC test')
    top.set_ylabel('cell voltage, V')
    top.legend()
    bottom.plot(drone.time_s / 60, 1e3 * (drone.voltage_v - predicted), lw=1, color='C3')
    bottom.set_ylabel('error, mV')
    bottom.set_xlabel('time, min')
    bottom.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def part_pybamm(set_name: str, plots: Path | None) -> None:
    cell: PybammCell = pybamm_cell(set_name, heat_transfer_w_m2k=HEAT_TRANSFER_W_M2K)
    capacity, v_min, v_max = cell.nominal_capacity_ah, cell.v_min_v, cell.v_max_v
    print(f'== (a) PyBaMM {set_name}: DFN + lumped thermal, h = {HEAT_TRANSFER_W_M2K:g} W/m2K, '
          f'nominal {capacity:.4g} Ah, {v_min}-{v_max} V')
    for c in (0.5, 1.0, 3.0):
        print(f'  delivered at {c:g}C: {delivered_ah(cell, c):.4f} Ah')
    started = time.monotonic()
    hppc = run_experiment(cell, hppc_steps(v_min, v_max))
    drone = run_experiment(cell, drone_steps(capacity, v_min))
    slow = run_experiment(cell, slow_steps(v_min))
    q = np.concatenate([[0.0], np.cumsum(np.diff(drone.time_s) * drone.current_a[1:])]) / 3600
    temp = drone.temperature_c if drone.temperature_c is not None else np.full(1, np.nan)
    mean_c = float(np.mean(drone.current_a[drone.current_a > 0])) / capacity
    print(f'  simulated in {time.monotonic() - started:.0f} s: HPPC {len(hppc)} samples '
          f'({hppc.time_s[-1] / 3600:.1f} h), drone {len(drone)} samples '
          f'({drone.time_s[-1] / 60:.1f} min, mean {mean_c:.2f}C, '
          f'delivered {q[-1]:.4f} Ah, cell {np.min(temp):.1f}-{np.max(temp):.1f} degC)')
    shape = slow_branch(slow.time_s, slow.voltage_v, slow.current_a, capacity)
    variants: list[tuple[str, IdentifyConfig, OcvShape | None]] = [
        ('rc2, joint tau, block windows (default)', IdentifyConfig(capacity_ah=capacity), None),
        ('rc2, per-level tau', IdentifyConfig(capacity_ah=capacity, tau_mode='per-level'), None),
        ('rc2, pulse windows only', IdentifyConfig(capacity_ah=capacity, window='pulse'), None),
        ('rc2, OCV from a C/25 discharge', IdentifyConfig(capacity_ah=capacity), shape),
        ('rc2, degree-6 OCV polynomial',
         IdentifyConfig(capacity_ah=capacity, ocv_model='polynomial'), None),
        ('thevenin, joint tau', IdentifyConfig(capacity_ah=capacity, model='thevenin'), None),
        ('rc2, --cut-off-steps', IdentifyConfig(capacity_ah=capacity, cut_off_steps=True),
         None),
    ] + [(f'rc2, smoothing {sm:g}', IdentifyConfig(capacity_ah=capacity, smoothing=sm), None)
         for sm in (0.0, 0.3, 3.0)]
    with tempfile.TemporaryDirectory() as tmp:
        for n, (label, cfg, ocv_shape) in enumerate(variants):
            try:
                ident = identify_hppc(hppc, cfg, ocv_shape=ocv_shape)
            except ValueError as err:
                print(f'  {label}: failed: {err}')
                continue
            battery = write_and_load(ident, Path(tmp), f'v{n}')
            sim = validate(ident, battery)
            pred = predict(battery, drone)
            err = drone.voltage_v - pred
            print(f'  {label:42s} drone open-loop RMSE {1e3 * rmse(drone.voltage_v, pred):6.2f} '
                  f'mV (max {1e3 * np.abs(err).max():5.1f}); HPPC re-sim {1e3 * sim.rmse_v:5.2f}'
                  f' mV')
            if n == 0:
                print('\n'.join('    ' + line for line in fit_report(ident, sim).splitlines()))
                if plots is not None:
                    plot_identification(ident, sim, plots / f'pybamm_{set_name}_hppc.png')
                    plot_drone(drone, pred, plots / f'pybamm_{set_name}_drone.png')


# --- (b) LG HG2 ----------------------------------------------------------------------------------

def lg_files() -> dict[str, Path]:
    out = {}
    for label, prefix in (('5 degC', '220126'), ('25 degC', '220124'), ('45 degC', '220304')):
        found = sorted((DATA / 'hppc').glob(f'{prefix}*/*_Wb_1.CSV'))
        if found:
            out[label] = found[0]
    return out


def phase_rmse(ident: Identification, residual: np.ndarray) -> str:
    i = ident.record.current_a
    parts = []
    for name, mask in (('discharge', i > ident.rest_current_a),
                       ('charge', i < -ident.rest_current_a),
                       ('rest', np.abs(i) <= ident.rest_current_a)):
        parts.append(f'{name} {1e3 * float(np.sqrt(np.mean(residual[mask] ** 2))):.1f}')
    return ', '.join(parts)


def summarize_levels(ident: Identification) -> str:
    tables = ident.breakpoints()
    socs = (0.1, 0.3, 0.5, 0.7, 0.9)
    lines = ['        SOC      ' + ''.join(f'{s:>9.1f}' for s in socs)]
    rows = [('R0 mOhm', 'r0_ohm', 1e3)]
    for j in range(ident.config.n_branches):
        rows += [(f'R{j + 1} mOhm', f'r{j + 1}_ohm', 1e3), (f'tau{j + 1} s', f'tau{j + 1}', 1.0)]
    for label, key, scale in rows:
        if key.startswith('tau'):
            n = key[-1]
            values = np.array(tables[f'r{n}_ohm']) * np.array(tables[f'c{n}_f'])
        else:
            values = np.array(tables[key])
        got = np.interp(socs, tables['soc'], values) * scale
        lines.append(f'        {label:9s}' + ''.join(f'{x:9.2f}' for x in got))
    return '\n'.join(lines)


def lg_run(label: str, name: str, rec: Recording, cfg: IdentifyConfig,
           shape: OcvShape | None, folder: Path, *, table: bool,
           plot: Path | None = None) -> None:
    started = time.monotonic()
    ident = identify_hppc(rec, cfg, ocv_shape=shape)
    battery = write_and_load(ident, folder, 'lg')
    sim = validate(ident, battery)
    cap = ident.capacity
    print(f'  {label} {name}: capacity {cap.used_ah:.4f} Ah measured (nominal 3.0), '
          f'whole-test RMSE {1e3 * sim.rmse_v:.1f} mV, in the fit windows '
          f'{1e3 * sim.hppc_rmse_v:.1f} mV; by phase (mV) {phase_rmse(ident, sim.residual_v)}; '
          f'OCV residual {1e3 * ident.ocv.residual_rms_v:.1f} mV rms '
          f'({time.monotonic() - started:.0f} s)')
    if table:
        print(summarize_levels(ident))
    if plot is not None:
        plot_identification(ident, sim, plot)


def part_lg(plots: Path | None) -> None:
    files = lg_files()
    if not files:
        print(f'== (b) LG HG2: no data under {DATA}; skipped')
        return
    print('== (b) LG HG2 (Oxford Brookes BTC): HPPC at 3C and 6C, nominal 3.0 Ah')
    pseudo = sorted((DATA / 'pseudo_ocv').glob('*/*_Wb_1.CSV'))
    base = IdentifyConfig(capacity_ah=3.0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for label, path in files.items():
            rec = read_test_file(path)
            temp = rec.temperature_c
            if temp is not None:
                print(f'  {label}: cell surface {np.nanmin(temp):.1f}-{np.nanmax(temp):.1f} degC')
            png = plots / f'lg_hg2_{label.split()[0]}C.png' if plots is not None else None
            lg_run(label, 'rc2 (defaults)', rec, base, None, folder, table=True, plot=png)
            lg_run(label, 'rc2 --cut-off-steps', rec,
                   IdentifyConfig(capacity_ah=3.0, cut_off_steps=True), None, folder,
                   table=False)
            lg_run(label, 'thevenin', rec, IdentifyConfig(capacity_ah=3.0, model='thevenin'),
                   None, folder, table=True)
            lg_run(label, 'rc2 --tau-mode per-level', rec,
                   IdentifyConfig(capacity_ah=3.0, tau_mode='per-level'), None, folder,
                   table=False)
            if label == '25 degC' and pseudo:
                ocv_rec = read_test_file(pseudo[0])
                shape = slow_branch(ocv_rec.time_s, ocv_rec.voltage_v, ocv_rec.current_a, 3.0)
                lg_run(label, 'rc2 --ocv-file pseudo-OCV', rec, base, shape, folder,
                       table=False)
        if '25 degC' in files:
            raw = read_arbin(files['25 degC'], fix_current_lag=False)
            lg_run('25 degC', 'rc2, logged current without the lag correction', raw, base,
                   None, folder, table=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--part', choices=('pybamm', 'lg', 'all'), default='all')
    parser.add_argument('--set', default='Ecker2015', help='PyBaMM parameter set')
    parser.add_argument('--plots', type=Path, default=None, help='directory for figures')
    args = parser.parse_args(argv)
    if args.plots is not None:
        args.plots.mkdir(parents=True, exist_ok=True)
    if args.part in ('pybamm', 'all'):
        part_pybamm(args.set, args.plots)
    if args.part in ('lg', 'all'):
        part_lg(args.plots)
    return 0


if __name__ == '__main__':
    sys.exit(main())
