"""Battery identification from an HPPC test: the pipeline behind `bhm-identify`.

1. Segment the record by its current (`segment`): rests, steps, pulses; check the current sign
   physically (the voltage sags when a discharge starts).
2. SOC: 1 at each detected full charge, Coulomb-counted between; the capacity measured from
   every run from a full charge to the cut-off (their median is used; nominal otherwise).
3. OCV from the long-rest voltages (or an OCV file's slow discharge mapped and pinned to
   them) as a strictly increasing table covering SOC 0..1 (`ocv_fit`).
4. Per SOC level: R0 from the pulse edges (001 eq 2.2); one or two RC branches by least
   squares over the level's window: its pulses, their relaxation and (window `'block'`) the
   following SOC step and long rest. With `'joint'` time constants (the default) one problem
   covers all windows: shared time constants, branch resistances as SOC tables interpolated
   as the product's models do, a weak curvature penalty on the tables (`smoothing`); with
   `'per-level'` each window is fitted on its own (`rc_fit`).
5. Refinement, iterated: R0 is re-read from the edges net of what the fitted branches did in
   the edge sample intervals, and each OCV point gets the polarization the fitted model still
   holds at the end of its rest (a rest of finite length has not fully relaxed), then 3-4
   repeat.

The steps and their equations: docs/equations.md, HPPC identification.

`bhm_nodes.identify.battery_file` turns the result into a battery file;
`bhm_nodes.identify.report` re-simulates the loaded battery over the record and reports.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.identify.ocv_fit import (
    OcvPoint, OcvShape, OcvTable, PinnedShape, fit_polynomial, monotone_table, ocv_points,
    pin_shape)
from bhm_nodes.identify.rc_fit import (
    EdgeResistance, TableProblem, TauBounds, Window, WindowFit, edge_resistance, fit_tables,
    fit_windows, interpolation_basis, linear_recursion)
from bhm_nodes.identify.segment import (
    CHARGE, CUT_TOL_V, DISCHARGE, REST, CapacityRun, HppcError, Pulse, Segment, SegmentConfig,
    capacity_runs, check_current_sign, check_samples, find_pulses, full_charges, group_levels,
    rest_end_voltages, segment_record, soc_trace, thresholds)
from bhm_nodes.recordings.recording import Recording

FloatArray = NDArray[np.float64]

MODELS = ('thevenin', 'rc2')
TAU_MODES = ('joint', 'per-level')
WINDOWS = ('block', 'pulse')
OCV_MODELS = ('table', 'polynomial')
R0_PULSES = ('discharge', 'charge', 'all')
PRE_WINDOW_S = 120.0          # rest before a pulse included in its fit window
MAX_STEP_SOC = 0.3            # an SOC step longer than this is not part of a level's window
MERGE_LEVEL_SOC = 0.005       # levels closer than this share one breakpoint


@dataclass(frozen=True)
class IdentifyConfig:
    """What to identify and how (see the module docstring for the choices)."""

    capacity_ah: float
    model: str = 'rc2'
    tau_mode: str = 'joint'
    window: str = 'block'
    ocv_model: str = 'table'
    r0_pulses: str = 'discharge'
    initial_soc: float | None = None
    v_eod_v: float | None = None
    v_max_v: float | None = None
    min_levels: int = 3
    ocv_iterations: int = 2
    tau_min_s: float | None = None
    tau_max_s: float | None = None
    smoothing: float = 1.0
    cut_off_steps: bool = False
    segment: SegmentConfig = field(default_factory=SegmentConfig)

    def __post_init__(self) -> None:
        choices = (('model', MODELS), ('tau_mode', TAU_MODES), ('window', WINDOWS),
                   ('ocv_model', OCV_MODELS), ('r0_pulses', R0_PULSES))
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                msg = f'{name} must be one of {allowed}, got {getattr(self, name)!r}'
                raise ValueError(msg)
        if not np.isfinite(self.capacity_ah) or self.capacity_ah <= 0:
            msg = f'capacity_ah must be a positive number, got {self.capacity_ah!r}'
            raise ValueError(msg)
        if self.initial_soc is not None and not 0.0 <= self.initial_soc <= 1.0:
            msg = f'initial_soc must be in [0, 1], got {self.initial_soc!r}'
            raise ValueError(msg)
        if self.v_eod_v is not None and self.v_max_v is not None and \
                not 0 < self.v_eod_v < self.v_max_v:
            msg = f'need 0 < v_eod_v < v_max_v, got {self.v_eod_v}, {self.v_max_v}'
            raise ValueError(msg)
        if not np.isfinite(self.smoothing) or self.smoothing < 0:
            msg = f'smoothing must be a number >= 0, got {self.smoothing!r}'
            raise ValueError(msg)
        if self.min_levels < 1 or self.ocv_iterations < 0:
            msg = (f'min_levels must be >= 1 and ocv_iterations >= 0, got {self.min_levels}, '
                   f'{self.ocv_iterations}')
            raise ValueError(msg)

    @property
    def n_branches(self) -> int:
        """RC branches of the model."""
        return 1 if self.model == 'thevenin' else 2


@dataclass(frozen=True)
class PulseResult:
    """One pulse and its edge resistance."""

    pulse: Pulse
    edges: EdgeResistance
    used: bool             # counted in its level's R0


@dataclass(frozen=True)
class LevelResult:
    """Parameters identified at one SOC level."""

    soc: float
    t_s: float
    r0_ohm: float            # edge resistance corrected for the branches' response (used)
    r0_edges_ohm: float      # 001 eq 2.2 as measured
    pulse_current_a: float
    pulses: tuple[PulseResult, ...]
    r_ohm: tuple[float, ...]
    tau_s: tuple[float, ...]
    fit_rms_v: float
    n_samples: int
    window: tuple[int, int]

    @property
    def c_f(self) -> tuple[float, ...]:
        """Capacitances `tau_j / R_j`."""
        return tuple(tau / r for tau, r in zip(self.tau_s, self.r_ohm))


@dataclass(frozen=True)
class OcvResult:
    """The OCV curve and how well it fits the rest voltages."""

    kind: str
    table: OcvTable
    coefficients: tuple[float, ...] | None
    points: tuple[OcvPoint, ...]
    corrected_v: tuple[float, ...]       # rest voltages after the polarization correction
    residual_rms_v: float                # table (or polynomial) vs the corrected rest voltages
    residual_max_v: float
    residual_levels_rms_v: float         # the same over the rests within the pulse levels
    polynomial_rms_v: float | None       # polynomial vs table, when a polynomial was fitted
    source: str
    pinned: PinnedShape | None           # the OCV file's shape as mapped and pinned
    used_points: int

    def voltage(self, soc: FloatArray) -> FloatArray:
        """The OCV the battery file holds (table or polynomial), per cell."""
        if self.coefficients is not None:
            return np.asarray(np.polynomial.Polynomial(self.coefficients)(
                np.clip(soc, 0.0, 1.0)), dtype=float)
        return self.table(soc)


@dataclass(frozen=True)
class CapacityResult:
    """Nominal and measured capacity."""

    nominal_ah: float
    measured_ah: float | None
    runs: tuple[CapacityRun, ...]

    @property
    def used_ah(self) -> float:
        """The capacity the model uses: measured when the record allows, else nominal."""
        return self.measured_ah if self.measured_ah is not None else self.nominal_ah


@dataclass(frozen=True)
class Identification:
    """Everything identified from one record (arrays: one value per sample)."""

    config: IdentifyConfig
    record: Recording
    soc: FloatArray
    levels: tuple[LevelResult, ...]
    ocv: OcvResult
    capacity: CapacityResult
    full_charge_index: tuple[int, ...]
    n_segments: int
    n_pulses: int
    rest_current_a: float
    v_min_v: float
    v_max_v: float
    v_cut_v: float | None        # the cut-off the capacity runs ended at (or the given one)
    notes: tuple[str, ...]

    @property
    def fit_rms_v(self) -> float:
        """RMS residual of the level fits, over all their samples."""
        n = sum(lv.n_samples for lv in self.levels)
        return float(np.sqrt(sum(lv.fit_rms_v ** 2 * lv.n_samples for lv in self.levels) / n))

    def breakpoints(self) -> dict[str, tuple[float, ...]]:
        """SOC tables of the model (ascending SOC, near-equal levels merged), cell level."""
        tables = merged_tables(np.array([lv.soc for lv in self.levels]),
                               np.array([lv.r0_ohm for lv in self.levels]),
                               np.array([lv.r_ohm for lv in self.levels]),
                               np.array([lv.tau_s for lv in self.levels]))
        return {k: tuple(float(x) for x in v) for k, v in tables.items()}


# --- the pipeline ------------------------------------------------------------------------------

def identify_hppc(record: Recording, config: IdentifyConfig, *,
                  ocv_shape: OcvShape | None = None,
                  progress: Callable[[int, int], None] | None = None) -> Identification:
    """Identify a battery model from an HPPC record (see the module docstring).

    `progress(rounds done, rounds)` is called after each round of the fit (the long part).

    Raises
    ------
    HppcError
        When the record is not a usable HPPC test: non-monotonic time, no pulses, too few SOC
        levels, a wrong current sign, no full charge, too few long rests.
    """
    t = np.asarray(record.time_s, dtype=float)
    v = np.asarray(record.voltage_v, dtype=float)
    i = np.asarray(record.current_a, dtype=float)
    check_samples(t, v, i)
    notes: list[str] = list(record.warnings)
    seg_cfg = config.segment
    rest_a, jump_a = thresholds(i, config.capacity_ah, seg_cfg)
    segments = segment_record(t, i, rest_current_a=rest_a, jump_current_a=jump_a)
    check_current_sign(t, v, i, segments)

    full = full_charges(v, segments, seg_cfg)
    if not full:
        full = _assumed_full(v, segments, config, notes)
    soc0 = config.initial_soc if not full else None
    runs = capacity_runs(t, v, i, full, segments, config.capacity_ah, seg_cfg,
                         v_eod=config.v_eod_v) if full else []
    # Where the record shows the cut-off: the given one, else the runs' end voltage.
    v_cut = config.v_eod_v if config.v_eod_v is not None else (
        min(r.end_voltage_v for r in runs) if runs else None)
    measured = float(np.median([r.capacity_ah for r in runs])) if runs else None
    capacity = CapacityResult(nominal_ah=config.capacity_ah, measured_ah=measured,
                              runs=tuple(runs))
    q_used = capacity.used_ah
    soc = soc_trace(t, i, full, q_used, soc0)

    pulses = find_pulses(t, i, segments, soc, q_used, seg_cfg)
    if not pulses:
        raise HppcError(_no_pulses_message(segments, seg_cfg, q_used))
    levels = group_levels(pulses, segments, seg_cfg)
    levels = [lv for lv in levels if _r0_pulses(lv, config.r0_pulses)]
    if len(levels) < config.min_levels:
        socs = ', '.join(f'{lv[0].soc:.2f}' for lv in levels) or 'none'
        msg = (f'too few SOC levels: found {len(levels)} with {config.r0_pulses} pulses (at SOC '
               f'{socs}) among {len(pulses)} pulses; need at least {config.min_levels}')
        raise HppcError(msg)

    pulse_results = [_pulse_results(t, v, i, lv, segments, config.r0_pulses) for lv in levels]
    lagging = _lagging_current(v, i, pulses)
    if lagging:
        notes.append(lagging)
    points = _select_points(ocv_points(t, v, segments, soc, seg_cfg.ocv_rest_s), segments,
                            notes)
    point_soc = np.array([p.soc for p in points])
    windows_idx = [_window(lv, n, levels, segments, t, v, v_cut, config, q_used)
                   for n, lv in enumerate(levels)]
    bounds = _tau_bounds(t, pulses, windows_idx, config)
    fitted = _fit_levels(t, v, i, soc, levels, pulse_results, windows_idx, points, bounds,
                         config, ocv_shape, q_used, progress)
    table, pinned, corrected, r0_levels, fits = fitted

    residual = corrected - table(point_soc)
    coefficients = None
    poly_rms = None
    if config.ocv_model == 'polynomial':
        coefficients, poly_rms = fit_polynomial(table)
        residual = corrected - np.polynomial.Polynomial(coefficients)(np.clip(point_soc, 0, 1))
    inside = point_soc >= min(lv[0].soc for lv in levels) - 1e-9
    ocv = OcvResult(
        kind=config.ocv_model, table=table, coefficients=coefficients, points=tuple(points),
        corrected_v=tuple(float(x) for x in corrected),
        residual_rms_v=float(np.sqrt(np.mean(residual ** 2))),
        residual_max_v=float(np.max(np.abs(residual))),
        residual_levels_rms_v=float(np.sqrt(np.mean(residual[inside] ** 2))) if inside.any()
        else float('nan'),
        polynomial_rms_v=poly_rms,
        source='rests' if ocv_shape is None else 'ocv-file pinned to rests',
        pinned=pinned, used_points=len(points))
    if table.extrapolated_low or table.extrapolated_high:
        ends = ' and '.join(e for e, f in (('SOC 0', table.extrapolated_low),
                                            ('SOC 1', table.extrapolated_high)) if f)
        notes.append(f'OCV extrapolated linearly to {ends} with the slope of the end segment '
                     '(no rest there)')
    level_results = tuple(
        LevelResult(soc=float(lv[0].soc), t_s=float(t[lv[0].a]), r0_ohm=float(r0),
                    r0_edges_ohm=float(np.mean([p.edges.r0_ohm for p in pr if p.used])),
                    pulse_current_a=float(np.mean([p.pulse.current_a for p in pr if p.used])),
                    pulses=tuple(pr), r_ohm=fit.r_ohm, tau_s=fit.tau_s, fit_rms_v=fit.rms_v,
                    n_samples=fit.n_samples, window=idx)
        for lv, pr, r0, fit, idx in zip(levels, pulse_results, r0_levels, fits, windows_idx))
    return Identification(
        config=config, record=record, soc=soc, levels=level_results, ocv=ocv,
        capacity=capacity, full_charge_index=tuple(full), n_segments=len(segments),
        n_pulses=len(pulses), rest_current_a=rest_a, v_min_v=float(v.min()),
        v_max_v=float(v.max()), v_cut_v=v_cut, notes=tuple(notes))


def _merge_levels(level_soc: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
    """Breakpoints of the model tables and the breakpoint of each level (levels closer than
    `MERGE_LEVEL_SOC` share one, at their mean SOC, clipped to [0, 1])."""
    order = np.argsort(level_soc, kind='stable')
    groups: list[list[int]] = []
    for k in order:
        if groups and level_soc[k] - level_soc[groups[-1][0]] < MERGE_LEVEL_SOC:
            groups[-1].append(int(k))
        else:
            groups.append([int(k)])
    bp = np.array([np.clip(np.mean(level_soc[g]), 0.0, 1.0) for g in groups])
    index = np.empty(level_soc.size, dtype=np.int64)
    for n, g in enumerate(groups):
        index[g] = n
    return bp, index


def _fit_levels(t: FloatArray, v: FloatArray, i: FloatArray, soc: FloatArray,
                levels: list[list[Pulse]], pulse_results: list[list[PulseResult]],
                windows_idx: list[tuple[int, int]], points: list[OcvPoint], bounds: TauBounds,
                config: IdentifyConfig, ocv_shape: OcvShape | None, capacity_ah: float,
                progress: Callable[[int, int], None] | None = None
                ) -> tuple[OcvTable, PinnedShape | None, FloatArray, FloatArray, list[WindowFit]]:
    """Steps 3-5 of the module docstring: OCV, R0, RC branches, iterated.

    Each round fits the branches with the current OCV and R0, then corrects R0 for what the
    fitted branches did between the edge samples, and the OCV points for the polarization left
    at the end of their rests. A last fit uses the final OCV and R0.
    """
    level_soc = np.array([lv[0].soc for lv in levels])
    bp, bp_index = _merge_levels(level_soc)
    point_v = np.array([p.voltage_v for p in points])
    point_soc = np.array([p.soc for p in points])
    tails = [np.arange(p.tail[0], p.tail[1] + 1) for p in points]
    r0_levels = np.array([np.mean([p.edges.r0_ohm for p in pr if p.used])
                          for pr in pulse_results])
    corrected = point_v.copy()
    # The rests among the pulse levels (and the full one) are regular: a spline there.
    spline_range = (float(level_soc.min()) - 0.01, 1.01)
    table, pinned = _ocv_table(ocv_shape, point_soc, corrected, spline_range, capacity_ah)
    fits: list[WindowFit] = []
    rounds = config.ocv_iterations + 1
    for done, last in enumerate([False] * config.ocv_iterations + [True], start=1):
        r0_bp = np.array([np.mean(r0_levels[bp_index == n]) for n in range(bp.size)])
        if config.tau_mode == 'joint':
            fits = _fit_joint(t, v, i, soc, table, bp, bp_index, r0_bp, windows_idx,
                              config.n_branches, bounds, fits[0].tau_s if fits else None,
                              config.smoothing)
        else:
            windows = [_make_window(t, v, i, soc, lo, hi, table, bp, r0_bp, 3.0 * bounds.max_s)
                       for lo, hi in windows_idx]
            fits = fit_windows(windows, config.n_branches, bounds)
        if progress is not None:
            progress(done, rounds)
        if last:
            return table, pinned, corrected, r0_bp[bp_index], fits
        polarization = _polarization(t, i, soc, level_soc, r0_levels, fits)
        r0_levels = np.array([_corrected_r0(t, v, i, soc, table, polarization, pr, r0)
                              for pr, r0 in zip(pulse_results, r0_levels)])
        corrected = point_v + np.array([np.mean(polarization[k]) for k in tails])
        table, pinned = _ocv_table(ocv_shape, point_soc, corrected, spline_range, capacity_ah)
    msg = 'unreachable: the last round returns'
    raise RuntimeError(msg)


def _fit_joint(t: FloatArray, v: FloatArray, i: FloatArray, soc: FloatArray, table: OcvTable,
               bp: FloatArray, bp_index: NDArray[np.int64], r0_bp: FloatArray,
               windows_idx: list[tuple[int, int]], n_branches: int, bounds: TauBounds,
               tau_start: tuple[float, ...] | None, smoothing: float) -> list[WindowFit]:
    """Shared time constants, branch resistances as SOC tables over the whole record."""
    start = max(0, int(np.searchsorted(t, t[min(lo for lo, _ in windows_idx)]
                                       - 3.0 * bounds.max_s)))
    stop = max(hi for _, hi in windows_idx) + 1
    sl = slice(start, stop)
    ts, vs, cur, ss = t[sl], v[sl], i[sl], soc[sl]
    s_prev = np.concatenate([[ss[0]], ss[:-1]])
    rows = np.concatenate([np.arange(lo, hi + 1) - start for lo, hi in windows_idx])
    row_window = np.concatenate([np.full(hi + 1 - lo, n) for n, (lo, hi) in
                                 enumerate(windows_idx)])
    problem = TableProblem(
        dt_s=np.diff(ts, prepend=ts[0]), current_a=cur,
        basis=interpolation_basis(s_prev, bp),
        y_v=vs - table(ss) + np.interp(ss, bp, r0_bp) * cur, rows=rows,
        row_window=row_window, n_windows=len(windows_idx), breakpoints=bp,
        smoothing=smoothing)
    fit = fit_tables(problem, n_branches, bounds, start=tau_start)
    fits = []
    for n in range(len(windows_idx)):
        res = fit.residual_v[row_window == n]
        fits.append(WindowFit(r_ohm=tuple(float(r) for r in fit.r_ohm[bp_index[n]]),
                              tau_s=fit.tau_s, offset_v=float(fit.offset_v[n]),
                              rms_v=float(np.sqrt(np.mean(res ** 2))), n_samples=int(res.size)))
    return fits


def _corrected_r0(t: FloatArray, v: FloatArray, i: FloatArray, soc: FloatArray,
                  table: OcvTable, polarization: FloatArray, pulses: list[PulseResult],
                  fallback: float) -> float:
    """R0 from the edges of a level's pulses, net of the fitted branches and the OCV change.

    With `v = OCV - R0 i - sum U`, each edge gives `R0 = -(dv + dU + dOCV) / di`; the edges are
    combined as in 001 eq 2.2 (sum of the drops over the sum of the current steps). Without
    branches this is eq 2.2 itself.
    """
    num = 0.0
    den = 0.0
    for p in pulses:
        if not p.used:
            continue
        edges = [(p.pulse.a, p.pulse.b)]
        if np.isfinite(p.edges.r_off_ohm):
            edges.append((p.pulse.c, p.pulse.d))
        for k0, k1 in edges:
            di = i[k1] - i[k0]
            if di == 0.0:
                continue
            drop = (v[k1] - v[k0]) + (polarization[k1] - polarization[k0]) \
                + float(table(soc[k1:k1 + 1])[0] - table(soc[k0:k0 + 1])[0])
            num += -np.sign(di) * drop
            den += abs(di)
    r0 = num / den if den > 0 else fallback
    return float(r0) if np.isfinite(r0) and r0 > 0 else fallback


def _ocv_table(shape: OcvShape | None, soc: FloatArray, voltage_v: FloatArray,
               spline_range: tuple[float, float], capacity_ah: float
               ) -> tuple[OcvTable, PinnedShape | None]:
    """The monotone OCV table from rest points, or from an OCV-file shape pinned to them."""
    if shape is None:
        return monotone_table(soc, voltage_v, spline_range=spline_range)[0], None
    pinned = pin_shape(shape, soc, voltage_v, capacity_ah=capacity_ah)
    return monotone_table(pinned.soc, pinned.voltage_v)[0], pinned


def _lagging_current(v: FloatArray, i: FloatArray, pulses: list[Pulse]) -> str:
    """A warning when the logged current rises over several samples while the voltage has
    already sagged (a filtered current reading: R0 and the branches come out too large)."""
    for kind in (DISCHARGE, CHARGE):
        slow = 0
        judged = 0
        for p in pulses:
            if p.kind != kind or p.c - p.b < 4:
                continue
            judged += 1
            rise = (i[p.b] - i[p.a]) / (i[p.b + 3] - i[p.a]) if i[p.b + 3] != i[p.a] else 1.0
            sag = (v[p.b] - v[p.a]) / (v[p.b + 3] - v[p.a]) if v[p.b + 3] != v[p.a] else 1.0
            slow += int(rise < 0.6 and sag > 0.8)
        if judged and slow > 0.5 * judged:
            return (f'at {slow} of {judged} {kind} pulses the logged current takes several '
                    'samples to rise while the voltage sags at once: a lagging (filtered) '
                    'current reading? R0 and the branches will come out too large')
    return ''


def _assumed_full(v: FloatArray, segments: list[Segment], config: IdentifyConfig,
                  notes: list[str]) -> list[int]:
    if config.initial_soc is not None:
        notes.append(f'no full charge in the record: SOC counted from the given initial SOC '
                     f'{config.initial_soc:g}')
        return []
    first = segments[0]
    rests = rest_end_voltages(v, segments)
    if first.kind == REST and rests.size and v[first.stop - 1] >= rests.max() - 0.005:
        notes.append('no full charge in the record: it starts at rest at its highest rest '
                     'voltage, taken as full (SOC 1)')
        return [0]
    msg = ('no full charge found: expected a constant-current/constant-voltage charge to the '
           'top voltage followed by a rest, or a record that starts at rest from full charge; '
           f'the record starts with a {first.kind} at {v[0]:.3f} V (give the initial SOC)')
    raise HppcError(msg)


def _no_pulses_message(segments: list[Segment], cfg: SegmentConfig, capacity_ah: float) -> str:
    steps = [s for s in segments if s.kind != REST]
    rests = [s for s in segments if s.kind == REST]
    shortest = min((s.duration_s for s in steps), default=float('nan'))
    longest = max((s.duration_s for s in steps), default=float('nan'))
    return (f'no HPPC pulses found: expected current steps of at most {cfg.max_pulse_s:g} s and '
            f'{100 * cfg.max_pulse_soc:g} % of the capacity '
            f'({cfg.max_pulse_soc * capacity_ah:.3g} Ah) starting from a rest of at least '
            f'{cfg.min_rest_before_pulse_s:g} s; found {len(rests)} rests and {len(steps)} current steps (durations {shortest:.0f} to '
            f'{longest:.0f} s)')


def _r0_pulses(level: list[Pulse], which: str) -> list[Pulse]:
    if which == 'all':
        return level
    return [p for p in level if p.kind == which]


def _pulse_results(t: FloatArray, v: FloatArray, i: FloatArray, level: list[Pulse],
                   segments: list[Segment], which: str) -> list[PulseResult]:
    chosen = _r0_pulses(level, which)
    out = []
    for p in level:
        edges = edge_resistance(t, v, i, p.a, p.b, p.c, p.d, p.current_a, p.end_current_a)
        after = segments[p.segment + 1] if p.segment + 1 < len(segments) else None
        if after is None or after.kind != REST:
            # The pulse runs into another step: only its onset edge is an edge to rest.
            edges = EdgeResistance(r0_ohm=edges.r_on_ohm, r_on_ohm=edges.r_on_ohm,
                                   r_off_ohm=float('nan'), on_delay_s=edges.on_delay_s,
                                   off_delay_s=edges.off_delay_s)
        out.append(PulseResult(pulse=p, edges=edges, used=p in chosen))
    return out


def _select_points(points: list[OcvPoint], segments: list[Segment],
                   notes: list[str]) -> list[OcvPoint]:
    """Discharge-branch rests plus the full-charge rests (a drone's battery discharges)."""
    chosen = [p for p in points if p.branch == DISCHARGE or p.soc >= 0.98]
    skipped = len(points) - len(chosen)
    if len(chosen) < 2:
        chosen = points
        skipped = 0
    if len(chosen) < 2:
        longest = max((s.duration_s for s in segments if s.kind == REST), default=0.0)
        msg = (f'too few long rests for the OCV: found {len(points)} rests of at least the OCV '
               f'rest length (longest rest {longest:.0f} s); need 2')
        raise HppcError(msg)
    if skipped:
        notes.append(f'{skipped} rest(s) after a charge left out of the OCV (charge branch of '
                     'the hysteresis)')
    return chosen


def _window(level: list[Pulse], n: int, levels: list[list[Pulse]], segments: list[Segment],
            t: FloatArray, v: FloatArray, v_cut: float | None, config: IdentifyConfig,
            capacity_ah: float) -> tuple[int, int]:
    """Sample range `[lo, hi]` of a level's fit window."""
    first, last = level[0], level[-1]
    rest = segments[first.segment - 1]
    lo = max(rest.start, int(np.searchsorted(t, t[first.a] - PRE_WINDOW_S)))
    lo = min(lo, first.a)
    hi = last.c
    m = last.segment + 1
    if m < len(segments) and segments[m].kind == REST:
        hi = segments[m].stop - 1
        m += 1
    if config.window == 'block' and m + 1 < len(segments):
        step, after = segments[m], segments[m + 1]
        pulse_segments = {p.segment for lv in levels for p in lv}
        at_cut = v_cut is not None and v[step.stop - 1] <= v_cut + CUT_TOL_V
        if step.kind != REST and m not in pulse_segments and after.kind == REST and \
                abs(step.charge_ah) <= MAX_STEP_SOC * capacity_ah and \
                (config.cut_off_steps or not at_cut):
            hi = after.stop - 1
    if n + 1 < len(levels):
        hi = min(hi, levels[n + 1][0].a)
    return lo, hi


def _tau_bounds(t: FloatArray, pulses: list[Pulse], windows: list[tuple[int, int]],
                config: IdentifyConfig) -> TauBounds:
    dts = np.concatenate([np.diff(t[p.a:p.d + 1]) for p in pulses])
    tau_min = config.tau_min_s or max(float(np.median(dts)), 0.05)
    longest = max(t[hi] - t[lo] for lo, hi in windows)
    tau_max = config.tau_max_s or float(min(max(longest, 20.0 * tau_min), 2.0e4))
    return TauBounds(min_s=tau_min, max_s=tau_max)


def _make_window(t: FloatArray, v: FloatArray, i: FloatArray, soc: FloatArray, lo: int,
                 hi: int, table: OcvTable, bp: FloatArray, r0_bp: FloatArray,
                 lead_s: float) -> Window:
    start = int(np.searchsorted(t, t[lo] - lead_s))
    sl = slice(lo, hi + 1)
    y = v[sl] - table(soc[sl]) + np.interp(soc[sl], bp, r0_bp) * i[sl]
    return Window(t_s=t[start:hi + 1], current_a=i[start:hi + 1], y_v=y,
                  weight=np.ones(hi + 1 - lo), first=lo - start)


def merged_tables(level_soc: FloatArray, r0_ohm: FloatArray, r_ohm: FloatArray,
                  tau_s: FloatArray) -> dict[str, FloatArray]:
    """Model tables over ascending, distinct SOC breakpoints (levels closer than
    `MERGE_LEVEL_SOC` averaged; capacitances from the mean `R` and mean `tau`).

    `r_ohm`, `tau_s` have shape `(levels, branches)`. Returns `soc`, `r0_ohm` and `r{j}_ohm`,
    `c{j}_f` for j = 1..branches.
    """
    bp, index = _merge_levels(level_soc)
    groups = [np.flatnonzero(index == n) for n in range(bp.size)]
    out = {'soc': bp, 'r0_ohm': np.array([np.mean(r0_ohm[g]) for g in groups])}
    for j in range(r_ohm.shape[1]):
        r = np.array([np.mean(r_ohm[g, j]) for g in groups])
        tau = np.array([np.mean(tau_s[g, j]) for g in groups])
        out[f'r{j + 1}_ohm'] = r
        out[f'c{j + 1}_f'] = tau / r
    return out


def _polarization(t: FloatArray, i: FloatArray, soc: FloatArray, level_soc: FloatArray,
                  r0_ohm: FloatArray, fits: list[WindowFit]) -> FloatArray:
    """Sum of the RC branch voltages over the whole record with the model's tables (the
    product's convention: each branch stepped with its parameters at the starting SOC)."""
    tables = merged_tables(level_soc, r0_ohm, np.array([f.r_ohm for f in fits]),
                           np.array([f.tau_s for f in fits]))
    bp = tables['soc']
    total = np.zeros(t.size)
    dt = np.diff(t, prepend=t[0])
    s_prev = np.concatenate([[soc[0]], soc[:-1]])
    for j in range(len(fits[0].r_ohm)):
        rk = np.interp(s_prev, bp, tables[f'r{j + 1}_ohm'])
        ck = np.interp(s_prev, bp, tables[f'c{j + 1}_f'])
        a = np.exp(-dt / (rk * ck))
        total += linear_recursion(a, rk * (1.0 - a) * i)
    return total
