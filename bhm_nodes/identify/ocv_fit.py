"""OCV from a test: rest voltages vs SOC, a monotone table or the degree-6 polynomial.

The voltage at the end of each long rest (the mean over its last 5 %, against noise)
against the SOC counted from the full charge gives OCV points. They are made strictly
increasing by isotonic regression (pool adjacent violators; pooled points become one knot),
joined by a cubic (a not-a-knot spline over the pulse levels when it is strictly increasing
there, the monotone and local PCHIP elsewhere; tabulated every 1 % SOC: linear interpolation
between rests 10 % apart errs by up to ~20 mV on paper 000's curve, PCHIP by 4 mV, the spline
by 1 mV) and the table is
extended to cover SOC 0..1 by linear extrapolation with the slope of its end segment when the
rests do not reach both ends. (The equations: docs/equations.md, HPPC identification.)
A slow (C/20-C/25) discharge from an OCV file gives the shape between the rests; its IR drop,
hysteresis and drift against the HPPC rests are removed by pinning it to the rest voltages: the
offset `rest - shape` at each rest is interpolated linearly in SOC (held constant beyond the
first and last rest) and added to the shape.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.optimize import least_squares

from bhm_nodes.models.ocv import PolynomialOcv
from bhm_nodes.identify.segment import (
    DISCHARGE, REST, HppcError, Segment, SegmentConfig, discharged_ah, segment_record,
    thresholds)

FloatArray = NDArray[np.float64]

MIN_SLOPE_V = 0.05       # V per unit SOC: the flattest an extrapolated end may be
MERGE_SOC = 0.002        # rest points closer than this in SOC are averaged
DENSE_SOC = 0.01         # SOC spacing of the tabulated monotone cubic
SHAPE_TRIM = 0.01        # ends of a slow discharge left out of its shape (transients)
REST_TAIL = 0.05         # fraction of a rest whose samples are averaged into its OCV point


@dataclass(frozen=True)
class OcvPoint:
    """The voltage at the end of a long rest and the SOC there."""

    soc: float
    voltage_v: float
    t_s: float
    rest_s: float
    branch: str            # what came before the rest: 'discharge', 'charge' or 'start'
    index: int             # sample index of the rest's last sample
    tail: tuple[int, int]  # first and last sample averaged into `voltage_v`


@dataclass(frozen=True)
class OcvTable:
    """A strictly increasing OCV table and how it was made."""

    soc: tuple[float, ...]
    voltage_v: tuple[float, ...]
    extrapolated_low: bool
    extrapolated_high: bool

    def __call__(self, soc: FloatArray) -> FloatArray:
        """OCV by linear interpolation (clamped at the ends, as `TableOcv`)."""
        return np.interp(soc, self.soc, self.voltage_v)


def ocv_points(t: FloatArray, v: FloatArray, segments: list[Segment], soc: FloatArray,
               min_rest_s: float) -> list[OcvPoint]:
    """Rest-end voltages of the rests of at least `min_rest_s` (none for the first segment)."""
    points = []
    for n, seg in enumerate(segments):
        if seg.kind != REST or seg.duration_s < min_rest_s:
            continue
        branch = 'start' if n == 0 else segments[n - 1].kind
        k = seg.stop - 1
        lo = max(seg.start, int(np.searchsorted(t, t[k] - REST_TAIL * seg.duration_s)),
                 k - 19)
        points.append(OcvPoint(soc=float(soc[k]), voltage_v=float(np.mean(v[lo:k + 1])),
                               t_s=float(t[k]), rest_s=seg.duration_s, branch=branch,
                               index=k, tail=(lo, k)))
    return points


def isotonic(y: FloatArray, w: FloatArray) -> tuple[FloatArray, list[list[int]]]:
    """Weighted isotonic (non-decreasing) regression by pool adjacent violators.

    Returns the fitted values and the blocks of pooled indices (strictly increasing between
    blocks).
    """
    blocks: list[list[int]] = []
    values: list[float] = []
    weights: list[float] = []
    for k in range(y.size):
        blocks.append([k])
        values.append(float(y[k]))
        weights.append(float(w[k]))
        while len(values) > 1 and values[-2] >= values[-1]:
            wsum = weights[-2] + weights[-1]
            merged = (values[-2] * weights[-2] + values[-1] * weights[-1]) / wsum
            blocks[-2:] = [blocks[-2] + blocks[-1]]
            values[-2:] = [merged]
            weights[-2:] = [wsum]
    fitted = np.empty(y.size)
    for block, value in zip(blocks, values):
        fitted[block] = value
    return fitted, blocks


def monotone_table(soc: FloatArray, voltage_v: FloatArray, weight: FloatArray | None = None,
                   spline_range: tuple[float, float] | None = None
                   ) -> tuple[OcvTable, FloatArray]:
    """Strictly increasing table through OCV points, covering SOC 0..1.

    Points closer than `MERGE_SOC` are averaged, violators pooled (one knot per pooled block at
    its mean SOC), and the ends extended linearly with the end segments' slope (at least
    `MIN_SLOPE_V`) when the points do not reach SOC 0 or 1. Returns the table and the residual
    of every input point against it (V).
    """
    order = np.argsort(soc)
    s = np.asarray(soc, dtype=float)[order]
    v = np.asarray(voltage_v, dtype=float)[order]
    w = np.ones(s.size) if weight is None else np.asarray(weight, dtype=float)[order]
    if s.size < 2:
        msg = f'an OCV table needs at least 2 rest points, found {s.size}'
        raise HppcError(msg)
    # Merge near-duplicates in SOC.
    groups: list[list[int]] = [[0]]
    for k in range(1, s.size):
        if s[k] - s[groups[-1][0]] < MERGE_SOC:
            groups[-1].append(k)
        else:
            groups.append([k])
    gs = np.array([np.average(s[g], weights=w[g]) for g in groups])
    gv = np.array([np.average(v[g], weights=w[g]) for g in groups])
    gw = np.array([w[g].sum() for g in groups])
    fitted, blocks = isotonic(gv, gw)
    ks = np.array([np.average(gs[b], weights=gw[b]) for b in blocks])
    kv = np.array([fitted[b[0]] for b in blocks])
    if ks.size < 2:
        msg = ('the rest voltages do not increase with SOC anywhere (found '
               f'{s.size} rest points between SOC {s[0]:.3f} and {s[-1]:.3f})')
        raise HppcError(msg)
    if ks.size > 2:
        # A cubic through the knots, tabulated densely: the table stays piecewise linear for the
        # product but follows the curvature between rests. PCHIP is monotone and local; the
        # not-a-knot spline is more accurate on a smooth curve but not local, so it is used only
        # over `spline_range` (the pulse levels, where the rests are regular), and only if it
        # stays strictly increasing there. Beyond it (e.g. a rest in the knee after the
        # cut-off) PCHIP.
        dense = np.union1d(np.linspace(ks[0], ks[-1], int(np.ceil((ks[-1] - ks[0]) / DENSE_SOC))
                                       + 1), ks)
        values = PchipInterpolator(ks, kv)(dense)
        lo, hi = spline_range if spline_range is not None else (ks[0], ks[-1])
        inner = (ks >= lo - 1e-9) & (ks <= hi + 1e-9)
        if inner.sum() >= 4:
            span = (dense >= ks[inner][0]) & (dense <= ks[inner][-1])
            spline = CubicSpline(ks[inner], kv[inner])(dense[span])
            if np.all(np.diff(spline) > 0):
                values[span] = spline
        kv = values
        ks = dense
        keep = np.concatenate([[True], np.diff(kv) > 0])
        ks, kv = ks[keep], kv[keep]
    low = ks[0] > 0.0
    high = ks[-1] < 1.0
    if low:
        slope = max((kv[1] - kv[0]) / (ks[1] - ks[0]), MIN_SLOPE_V)
        kv = np.concatenate([[kv[0] - slope * ks[0]], kv])
        ks = np.concatenate([[0.0], ks])
    if high:
        slope = max((kv[-1] - kv[-2]) / (ks[-1] - ks[-2]), MIN_SLOPE_V)
        kv = np.concatenate([kv, [kv[-1] + slope * (1.0 - ks[-1])]])
        ks = np.concatenate([ks, [1.0]])
    table = OcvTable(soc=tuple(float(x) for x in ks), voltage_v=tuple(float(x) for x in kv),
                     extrapolated_low=bool(low), extrapolated_high=bool(high))
    residual = np.empty(s.size)
    residual[order] = v - table(s)
    return table, residual


def fit_polynomial(table: OcvTable, degree: int = 6) -> tuple[tuple[float, ...], float]:
    """Least-squares polynomial (increasing powers) through a table on SOC 0..1.

    The table is sampled densely on [0, 1] so the fit follows the interpolated curve, not just
    the knots. Returns the coefficients and the RMS deviation from the table (V). Raises
    `HppcError` if the polynomial is not strictly increasing on [0, 1].
    """
    grid = np.linspace(0.0, 1.0, 201)
    grid = np.union1d(grid, np.clip(table.soc, 0.0, 1.0))
    target = table(grid)
    poly = np.polynomial.Polynomial.fit(grid, target, degree, domain=[0.0, 1.0], window=[0, 1])
    coefficients = tuple(float(c) for c in poly.convert().coef)
    try:
        PolynomialOcv(coefficients)
    except ValueError as err:
        msg = (f'the degree-{degree} OCV polynomial is not monotone on SOC 0..1 ({err}); use the '
               'table OCV')
        raise HppcError(msg) from err
    fitted = np.polynomial.Polynomial(coefficients)(grid)
    return coefficients, float(np.sqrt(np.mean((fitted - target) ** 2)))


@dataclass(frozen=True)
class OcvShape:
    """A slow-discharge (or charge) voltage curve against its own SOC."""

    soc: FloatArray
    voltage_v: FloatArray
    current_a: float
    capacity_ah: float
    duration_s: float
    branch: str


def slow_branch(t: FloatArray, v: FloatArray, i: FloatArray, capacity_ah: float, *,
                max_c_rate: float = 0.1) -> OcvShape:
    """The longest slow (at most `max_c_rate`) discharge of a record, as OCV shape.

    Falls back to the longest slow charge when there is no such discharge. SOC runs from 1 at
    its start to 0 at its end (its own delivered charge), so the shape spans 0..1 and is pinned
    to the HPPC rests afterwards; its first and last `SHAPE_TRIM` are left out (start transient,
    plunge to the cut-off) and extrapolated linearly when the shape is used.
    """
    config = SegmentConfig()
    rest, jump = thresholds(i, capacity_ah, config)
    segments = segment_record(t, i, rest_current_a=rest, jump_current_a=jump)
    slow = [s for s in segments if s.kind != REST and abs(s.current_a) <= max_c_rate * capacity_ah
            and abs(s.charge_ah) >= 0.5 * capacity_ah]
    if not slow:
        found = ', '.join(f'{s.kind} {s.current_a:.3g} A for {s.duration_s:.0f} s'
                          for s in segments if s.kind != REST and s.duration_s > 600) or 'none'
        msg = (f'the OCV file has no slow discharge or charge (expected at most '
               f'{max_c_rate:g}C, i.e. {max_c_rate * capacity_ah:.3g} A, over at least half the '
               f'capacity; long steps found: {found})')
        raise HppcError(msg)
    discharges = [s for s in slow if s.kind == DISCHARGE]
    seg = max(discharges or slow, key=lambda s: abs(s.charge_ah))
    lo = max(seg.start - 1, 0)
    q = discharged_ah(t[lo:seg.stop], i[lo:seg.stop])
    total = float(q[-1])
    soc = 1.0 - q / total if seg.kind == DISCHARGE else -q / abs(total)
    volts = v[lo + 1:seg.stop]
    soc = soc[1:]
    # The first and last percent hold the start transient (the polarization building up) and
    # the plunge to the cut-off: the shape is extrapolated over them from its settled part.
    inner = (soc >= SHAPE_TRIM) & (soc <= 1.0 - SHAPE_TRIM)
    if inner.sum() >= 10:
        soc, volts = soc[inner], volts[inner]
    order = np.argsort(soc)
    return OcvShape(soc=soc[order], voltage_v=volts[order], current_a=seg.current_a,
                    capacity_ah=abs(total), duration_s=seg.duration_s, branch=seg.kind)


def _extrapolated(x: FloatArray, xp: FloatArray, fp: FloatArray) -> FloatArray:
    """Linear interpolation in `(xp, fp)`, extrapolated with the slopes of the end percent."""
    out = np.interp(x, xp, fp)
    span = max(SHAPE_TRIM * (xp[-1] - xp[0]), 1e-9)
    for edge, sign in ((0, 1), (-1, -1)):
        ref = xp[edge]
        other = ref + sign * span
        slope = (np.interp(other, xp, fp) - fp[edge]) / (other - ref)
        beyond = (x < ref) if edge == 0 else (x > ref)
        out = np.where(beyond, fp[edge] + slope * (x - ref), out)
    return out


@dataclass(frozen=True)
class PinnedShape:
    """An OCV-file shape mapped onto the HPPC SOC and pinned to the rests."""

    soc: FloatArray
    voltage_v: FloatArray
    soc_offset: float        # alpha in s = alpha + beta * sigma (sigma: the shape's own SOC)
    soc_scale: float         # beta
    offsets_v: FloatArray    # rest minus mapped shape at every rest point

    @property
    def offset_spread_v(self) -> float:
        """RMS of the offsets about their mean: what pinning had to remove beyond a constant."""
        return float(np.sqrt(np.mean((self.offsets_v - np.mean(self.offsets_v)) ** 2)))


def pin_shape(shape: OcvShape, points_soc: FloatArray, points_v: FloatArray, *,
              capacity_ah: float | None = None) -> PinnedShape:
    """Map a slow-discharge shape onto the HPPC SOC and pin it to rest points.

    The shape's own SOC `sigma` (1 at its start, 0 at its end) need not be the HPPC's: another
    cell, another rate, another cut-off. The map `s = alpha + beta sigma` starts from the two
    capacities (both SOCs count from full: `beta = Q_shape / Q_hppc`, `alpha = 1 - beta`) and
    is refined (within 10 %) so that the rest voltages between SOC 0.05 and 0.95 sit at a
    constant offset from the shape (least squares; the shape is not extrapolated while
    fitting). Then the remaining offset at each rest is interpolated linearly in SOC (constant
    beyond the end rests) and added (see the module docstring).
    """
    if points_soc.size < 1:
        msg = 'pinning the OCV file to the HPPC rests needs at least one rest point, found none'
        raise HppcError(msg)
    order = np.argsort(points_soc)
    ps, pv = points_soc[order], points_v[order]
    inner = (ps > 0.05) & (ps < 0.95)

    def mapped(params: FloatArray, s: FloatArray, *, extrapolate: bool = True) -> FloatArray:
        alpha, beta = params
        sigma = (s - alpha) / beta
        if extrapolate:
            return _extrapolated(sigma, shape.soc, shape.voltage_v)
        return np.interp(sigma, shape.soc, shape.voltage_v)

    beta0 = shape.capacity_ah / capacity_ah if capacity_ah else 1.0
    params = np.array([1.0 - beta0, beta0])
    if inner.sum() >= 4:
        def spread(p: FloatArray) -> FloatArray:
            d = pv[inner] - mapped(p, ps[inner], extrapolate=False)
            return d - np.mean(d)

        lower = np.array([1.0 - beta0 - 0.1, 0.9 * beta0])
        upper = np.array([1.0 - beta0 + 0.1, 1.1 * beta0])
        sol = least_squares(spread, params, bounds=(lower, upper), diff_step=1e-3)
        params = np.asarray(sol.x, dtype=float)
    offset = pv - mapped(params, ps)
    grid = np.union1d(np.linspace(0.0, 1.0, 201), np.clip(ps, 0.0, 1.0))
    curve = mapped(params, grid) + np.interp(grid, ps, offset)
    return PinnedShape(soc=grid, voltage_v=curve, soc_offset=float(params[0]),
                       soc_scale=float(params[1]), offsets_v=offset)
