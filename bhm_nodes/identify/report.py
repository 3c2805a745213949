"""Re-simulation of an identified battery over its record, and the plain-text fit report.

`validate` runs the loaded battery file (the product's own model, through
`bhm_nodes.core.battery.load_battery`) over the whole test; `fit_report` summarizes the
identification and that re-simulation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery
from bhm_nodes.identify.hppc import Identification
from bhm_nodes.identify.segment import CHARGE, DISCHARGE

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Simulation:
    """Measured against simulated voltage over a record."""

    voltage_v: FloatArray
    residual_v: FloatArray
    rmse_v: float
    max_abs_v: float
    hppc_rmse_v: float       # inside the level fit windows only
    phase_rmse_v: tuple[tuple[str, float], ...]   # ('discharge', ...), ('charge', ...), ...


def simulate_battery(battery: Battery, t_s: FloatArray, current_a: FloatArray, *,
                     soc0: float, resets: tuple[int, ...] = ()) -> FloatArray:
    """Terminal voltage of `battery.model` under a recorded current (pack level, one path).

    `current_a[k]` is held over `(t[k-1], t[k]]`; at the samples `resets` (detected full
    charges) the model's SOC is set to 1, as the record's own SOC is.
    """
    model = battery.model
    soc_index = model.state_names.index('soc') if 'soc' in model.state_names else None
    x = model.initial_state(soc0)
    out = np.empty(t_s.size)
    out[0] = float(model.voltage(x, current_a[0]))
    reset = set(resets)
    for k in range(1, t_s.size):
        x = model.step(x, current_a[k], t_s[k] - t_s[k - 1])
        if k in reset:
            if soc_index is None:
                x = model.initial_state(1.0)
            else:
                x = np.array(x, dtype=float, copy=True)
                x[soc_index] = 1.0
        out[k] = float(model.voltage(x, current_a[k]))
    return out


def validate(ident: Identification, battery: Battery) -> Simulation:
    """Re-simulate the record with a loaded battery (cell record, pack battery: V / series)."""
    rec = ident.record
    scale_v = battery.series
    scale_i = battery.parallel
    sim = simulate_battery(battery, rec.time_s, rec.current_a * scale_i,
                           soc0=float(ident.soc[0]),
                           resets=tuple(k for k in ident.full_charge_index if k > 0)) / scale_v
    residual = rec.voltage_v - sim
    mask = np.zeros(sim.size, dtype=bool)
    for lv in ident.levels:
        mask[lv.window[0]:lv.window[1] + 1] = True
    i = rec.current_a
    phases = []
    for name, where in (('discharge', i > ident.rest_current_a),
                        ('charge', i < -ident.rest_current_a),
                        ('rest', np.abs(i) <= ident.rest_current_a)):
        if where.any():
            phases.append((name, float(np.sqrt(np.mean(residual[where] ** 2)))))
    return Simulation(voltage_v=sim, residual_v=residual,
                      rmse_v=float(np.sqrt(np.mean(residual ** 2))),
                      max_abs_v=float(np.max(np.abs(residual))),
                      hppc_rmse_v=float(np.sqrt(np.mean(residual[mask] ** 2))),
                      phase_rmse_v=tuple(phases))


# --- the report --------------------------------------------------------------------------------

def _amplitude_classes(ident: Identification) -> list[tuple[float, float, int]]:
    """Mean R0 over SOC 0.2-0.8 per discharge-pulse amplitude class: (|I|, R0, n)."""
    pulses = [(abs(p.pulse.current_a), p.edges.r0_ohm) for lv in ident.levels
              for p in lv.pulses if p.pulse.kind == DISCHARGE and 0.2 <= p.pulse.soc <= 0.8
              and np.isfinite(p.edges.r0_ohm)]
    classes: list[list[tuple[float, float]]] = []
    for amp, r0 in sorted(pulses):
        if classes and amp <= 1.1 * classes[-1][0][0]:
            classes[-1].append((amp, r0))
        else:
            classes.append([(amp, r0)])
    return [(float(np.mean([a for a, _ in c])), float(np.mean([r for _, r in c])), len(c))
            for c in classes]


def fit_report(ident: Identification, sim: Simulation | None = None) -> str:
    """A plain-text report of an identification (and of its re-simulation)."""
    cfg = ident.config
    cap = ident.capacity
    lines = [f'HPPC identification: {ident.record.source}',
             f'  samples {len(ident.record)}, segments {ident.n_segments}, pulses '
             f'{ident.n_pulses}, SOC levels {len(ident.levels)}; model {cfg.model}, time '
             f'constants {cfg.tau_mode}, window {cfg.window}']
    if cap.measured_ah is not None:
        runs = ', '.join(f'{r.capacity_ah:.4f}' for r in cap.runs)
        change = 100 * (cap.measured_ah / cap.nominal_ah - 1)
        lines.append(f'  capacity: measured {cap.measured_ah:.4f} Ah (median of runs {runs}) vs '
                     f'nominal {cap.nominal_ah:g} Ah ({change:+.1f} %)')
    else:
        lines.append(f'  capacity: nominal {cap.nominal_ah:g} Ah (no run from full charge to the '
                     'cut-off)')
    header = '   SOC    R0 mOhm  I_pulse A'
    for j in range(cfg.n_branches):
        header += f'  R{j + 1} mOhm  tau{j + 1} s     C{j + 1} F'
    header += '  fit rms mV'
    lines += ['  parameters per SOC level (cell):', header]
    for lv in sorted(ident.levels, key=lambda x: x.soc):
        row = f'  {lv.soc:5.3f}  {1e3 * lv.r0_ohm:8.3f}  {lv.pulse_current_a:9.3g}'
        for r, tau, c in zip(lv.r_ohm, lv.tau_s, lv.c_f):
            row += f'  {1e3 * r:7.3f}  {tau:7.1f}  {c:9.4g}'
        row += f'  {1e3 * lv.fit_rms_v:10.2f}'
        lines.append(row)
    classes = _amplitude_classes(ident)
    if len(classes) > 1:
        lines.append('  R0 vs pulse current (mean over SOC 0.2-0.8): ' + ', '.join(
            f'{a:.3g} A: {1e3 * r:.3f} mOhm (n={n})' for a, r, n in classes))
    charge = [p.edges.r0_ohm for lv in ident.levels for p in lv.pulses
              if p.pulse.kind == CHARGE and not p.used and np.isfinite(p.edges.r0_ohm)
              and 0.2 <= p.pulse.soc <= 0.8]
    if charge:
        lines.append(f'  charge pulses (not used for R0): mean R0 {1e3 * np.mean(charge):.3f} '
                     f'mOhm over SOC 0.2-0.8 (n={len(charge)})')
    ocv = ident.ocv
    lines.append(f'  OCV: {ocv.kind} from {ocv.source}, {ocv.used_points} rest points, '
                 f'{len(ocv.table.soc)} table knots; residual vs rests rms '
                 f'{1e3 * ocv.residual_rms_v:.2f} mV, max {1e3 * ocv.residual_max_v:.2f} mV; '
                 f'rms {1e3 * ocv.residual_levels_rms_v:.2f} mV over the pulse levels\' SOC '
                 'range (rests beyond it sit in the knee)')
    if ocv.polynomial_rms_v is not None:
        lines.append(f'  OCV polynomial vs table: rms {1e3 * ocv.polynomial_rms_v:.2f} mV')
    if ocv.pinned is not None:
        pin = ocv.pinned
        lines.append(f'  OCV file: SOC mapped as {pin.soc_offset:+.4f} + {pin.soc_scale:.4f} x '
                     f'its own; offset to the rests mean {1e3 * np.mean(pin.offsets_v):+.1f} mV, '
                     f'spread (rms about the mean) {1e3 * pin.offset_spread_v:.2f} mV, removed '
                     'by pinning')
    lines.append(f'  level fits: rms residual {1e3 * ident.fit_rms_v:.2f} mV over '
                 f'{sum(lv.n_samples for lv in ident.levels)} samples')
    if sim is not None:
        lines.append(f'  whole-test re-simulation (loaded battery file): voltage RMSE '
                     f'{1e3 * sim.rmse_v:.2f} mV, max |error| {1e3 * sim.max_abs_v:.1f} mV; '
                     f'inside the fit windows {1e3 * sim.hppc_rmse_v:.2f} mV')
        lines.append('  by phase: ' + ', '.join(f'{name} {1e3 * value:.2f} mV'
                                                for name, value in sim.phase_rmse_v))
    for note in ident.notes:
        lines.append(f'  note: {note}')
    return '\n'.join(lines)
