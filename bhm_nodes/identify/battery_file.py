"""The battery file of an identification: the identified cell model written through its schema.

`battery_document` builds the product's own model from the identified tables (rounded to the
digits the file keeps), writes its keys with `bhm_nodes.core.battery.model_keys` (the inverse
of the loader, so the file loads back to that very model) and adds the pack, the limits, a
starting filter tuning and the assumptions that say where each number comes from.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from bhm_nodes.core.battery import model_keys
from bhm_nodes.identify.hppc import Identification
from bhm_nodes.identify.ocv_fit import OcvTable
from bhm_nodes.models import RcModel
from bhm_nodes.models.ocv import OcvCurve, PolynomialOcv, TableOcv


def _sig(x: float, digits: int = 6) -> float:
    return float(f'{x:.{digits}g}')


def _rounded_table(table: OcvTable) -> tuple[list[float], list[float]]:
    """The OCV table rounded for the file (SOC to 1e-6, volts to 1e-6), still strictly
    increasing: interior knots that rounding makes non-increasing are dropped."""
    soc = [round(float(x), 6) for x in table.soc]
    volts = [round(float(x), 6) for x in table.voltage_v]
    keep_s, keep_v = [soc[0]], [volts[0]]
    for k in range(1, len(soc)):
        last = k == len(soc) - 1
        if soc[k] > keep_s[-1] and volts[k] > keep_v[-1]:
            keep_s.append(soc[k])
            keep_v.append(volts[k])
        elif last:
            keep_s[-1], keep_v[-1] = soc[k], max(volts[k], keep_v[-1] + 1e-6)
    return keep_s, keep_v


def filter_tuning(state_names: tuple[str, ...], *, series: int, voltage_noise_v: float,
                  capacity_ah: float, polarization_std_v: float,
                  time_constants_s: tuple[float, ...]) -> dict[str, Any]:
    """Starting filter tuning for an identified battery, one value per state.

    SOC: initial std 0.05, process noise 2e-8 /s (paper 000 eq 15). Polarization states (V):
    initial std 0.02 V per cell; their process noise is what the fit could not explain: the
    branch voltage as a first-order Gauss-Markov process whose stationary std is the fit
    residual `polarization_std_v` (per cell) and whose correlation time is the branch's time
    constant, i.e. a driving noise density `2 sigma^2 / tau` (V^2/s), scaled to the pack. A
    larger one lets the polarization absorb any voltage mismatch and SOC stops being observable
    (a PyBaMM cell identified this way kept a 1.5-2 % SOC bias with 1e-4 V^2/s per cell, and
    0.65 % with the fit's own figure). Measurement noise: the given voltage noise;
    current-sensor noise C/100.
    """
    initial = []
    process = []
    branches = iter(time_constants_s)
    for name in state_names:
        if name == 'soc':
            initial.append(0.05)
            process.append(2.0e-8)
        else:
            tau = next(branches)
            initial.append(_sig(0.02 * series))
            process.append(_sig(2.0 * polarization_std_v ** 2 / tau * series ** 2))
    return {'initial_std': initial, 'process_noise_density': process,
            'voltage_noise_std_v': _sig(voltage_noise_v),
            'current_noise_std_a': _sig(0.01 * capacity_ah)}


def identified_model(ident: Identification) -> RcModel:
    """The identified cell model, with its numbers rounded as the battery file writes them."""
    tables = ident.breakpoints()
    ocv: OcvCurve
    if ident.ocv.coefficients is not None:
        ocv = PolynomialOcv(tuple(_sig(c, 8) for c in ident.ocv.coefficients))
    else:
        soc_knots, v_knots = _rounded_table(ident.ocv.table)
        ocv = TableOcv(tuple(soc_knots), tuple(v_knots))
    return RcModel.from_parameters(
        ocv=ocv, capacity_ah=_sig(ident.capacity.used_ah),
        soc_breakpoints=tuple(_sig(x, 5) for x in tables['soc']),
        **{key: tuple(_sig(x) for x in values) for key, values in tables.items()
           if key != 'soc'})


def battery_document(ident: Identification, *, series: int = 1, parallel: int = 1,
                     name: str = 'identified', source: str = '',
                     v_eod_v: float | None = None, v_max_v: float | None = None
                     ) -> dict[str, Any]:
    """The battery file (a YAML mapping) for an identification; cell parameters, `pack` N x M.

    `v_eod_v`/`v_max_v` are per cell (default: the config's, else the cut-off the capacity
    runs ended at and the record's maximum voltage, else its minimum) and are written for the
    pack (x series).
    """
    if series < 1 or parallel < 1:
        msg = f'series and parallel must be >= 1, got {series} x {parallel}'
        raise ValueError(msg)
    cfg = ident.config
    model = identified_model(ident)
    if model.name != cfg.model:
        msg = f'unreachable: identified a {model.name} model for --model {cfg.model}'
        raise RuntimeError(msg)
    if v_eod_v is not None or cfg.v_eod_v is not None:
        v_eod, eod_from = (v_eod_v if v_eod_v is not None else cfg.v_eod_v), 'given'
    elif ident.v_cut_v is not None:
        v_eod, eod_from = ident.v_cut_v, 'the cut-off the capacity runs ended at'
    else:
        v_eod, eod_from = ident.v_min_v, 'the record\'s minimum voltage'
    v_max = v_max_v if v_max_v is not None else (cfg.v_max_v or ident.v_max_v)
    max_from = 'given' if (v_max_v or cfg.v_max_v) else 'the record\'s maximum voltage'
    if v_eod is None or v_max is None:
        msg = 'unreachable: the limits have defaults'
        raise RuntimeError(msg)
    cap = ident.capacity
    voltage_noise = max(2.0 * ident.fit_rms_v, 0.005) * series
    polarization_std = max(ident.fit_rms_v, 0.001)
    taus = tuple(float(np.median(np.asarray(r) * np.asarray(c)))
                 for r, c in zip(model.r_ohm, model.c_f))
    assumptions = [
        f'Identified by bhm-identify from an HPPC test of one cell: {ident.n_pulses} pulses at '
        f'{len(ident.levels)} SOC levels; {cfg.model} model, time constants '
        f'{cfg.tau_mode}, fit window {cfg.window}. Parameters are per cell; the pack is '
        f'{series}S{parallel}P.',
        f'Capacity {cap.used_ah:.4g} Ah per cell ('
        + (f'measured from {len(cap.runs)} run(s) from full charge to the cut-off; '
           f'nominal {cap.nominal_ah:g} Ah)' if cap.measured_ah is not None
           else 'nominal; the record does not run from full charge to the cut-off)'),
        f'OCV: {ident.ocv.source}, {ident.ocv.kind}; SOC 1 at the end of the full charge.',
        f'Limits per cell, scaled by the cells in series: v_eod_v {v_eod:.4g} V ({eod_from}), '
        f'v_max_v {v_max:.4g} V ({max_from}).',
        'Filter tuning is a starting point: SOC initial std 0.05 and process noise 2e-8 /s '
        '(paper 000 eq 15); polarization states 0.02 V per cell, process noise 2 s^2 / tau per '
        f'branch with s the fit residual ({1e3 * polarization_std:.2f} mV per cell, at least '
        '1 mV) and tau its median time constant; voltage noise twice the fit residual (at least '
        '5 mV) per cell; current noise C/100.',
    ] + list(ident.notes)
    return {
        'name': name,
        'source': source or f'bhm-identify {ident.record.source}',
        'assumptions': assumptions,
        'pack': {'series': int(series), 'parallel': int(parallel)},
        # The model is the cell's: its keys are written at level cell, the loader scales them.
        **model_keys(model, level='cell'),
        'limits': {'v_eod_v': _sig(v_eod * series), 'v_max_v': _sig(v_max * series),
                   'soc_floor': 0.0},
        'filter': filter_tuning(model.state_names, series=series, voltage_noise_v=voltage_noise,
                                capacity_ah=cap.used_ah * parallel,
                                polarization_std_v=polarization_std, time_constants_s=taus),
    }
