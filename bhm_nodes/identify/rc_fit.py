"""Pulse analysis: R0 from the voltage steps at the pulse edges, RC branches by least squares.

- R0 (paper 001 eq 2.2; docs/equations.md, HPPC identification):
  `R0 = (|V_B - V_A| + |V_D - V_C|) / (|I_on| + |I_off|)`, A/B the samples before/after the
  onset, C/D before/after the end. What the sampling cannot resolve (time constants below the
  first sample after an edge) is lumped into R0.
- RC branches: in a window of the record (a pulse, its relaxation and, by default, the SOC
  step and the long rest after it), `v = OCV(soc) - R0 i - sum_j U_j + c`, each branch the
  exact zero-order-hold response `U_k = a_k U_(k-1) + R_j (1 - a_k) i_k`, `a_k = exp(-dt/tau_j)`,
  and `c` an offset per window (the OCV's error there). For fixed time constants the voltage
  is linear in `(c, R_j)`, solved exactly with bounds (`R_j >= 0`); the time constants are
  fitted around that by `scipy.optimize.least_squares` (variable projection), from the best
  point of a coarse grid (or a given start).
- `fit_windows`: time constants per SOC level, each window on its own; its branches run over a
  lead-in of the record before the window, so the window starts with the polarization the
  history left (with the level's own `R_j`), not with a free initial state a fit could abuse.
- `fit_tables`: time constants shared by all levels (more robust). One problem covers
  all windows, the branches run over the whole record and the resistances are SOC tables
  interpolated exactly as the product's models interpolate them, with an optional curvature
  penalty.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares, lsq_linear

FloatArray = NDArray[np.float64]

MIN_RESISTANCE_OHM = 1e-7
SMOOTH_SOC = 0.1
_CHUNK_LOG = 300.0


def linear_recursion(a: FloatArray, u: FloatArray, y0: float | FloatArray = 0.0) -> FloatArray:
    """Return `y` with `y[k] = a[k] * y[k-1] + u[k]`, `y[-1] = y0`, vectorized.

    `a` has shape `(n,)`, `u` shape `(n,)` or `(n, m)` (m recursions sharing `a`). The product
    of the `a` is carried in log space over chunks short enough (a decay of at most `exp(-300)`)
    that the rescaled partial sums stay finite; `0 <= a <= 1`.
    """
    n = a.size
    y = np.empty(u.shape)
    log_a = np.log(np.maximum(a, 1e-300))
    cum = np.cumsum(log_a)
    carry = np.broadcast_to(np.asarray(y0, dtype=float), u.shape[1:]).copy()
    extra = (slice(None),) + (None,) * (u.ndim - 1)
    s = 0
    while s < n:
        base = cum[s - 1] if s > 0 else 0.0
        # Last index whose decay from the chunk start stays within exp(-300).
        e = int(np.searchsorted(-(cum[s:] - base), _CHUNK_LOG, side='right')) + s
        if e <= s:
            y[s] = a[s] * carry + u[s]
            carry = y[s].copy()
            s += 1
            continue
        rel = (cum[s:e] - base)[extra]
        y[s:e] = np.exp(rel) * (carry + np.cumsum(u[s:e] * np.exp(-rel), axis=0))
        carry = y[e - 1].copy()
        s = e
    return y


def rc_response(dt_s: FloatArray, current_a: FloatArray, tau_s: float | FloatArray,
                resistance_ohm: float | FloatArray = 1.0) -> FloatArray:
    """Voltage of an RC branch under a zero-order-hold current, starting from 0.

    `dt_s[k]` is the interval ending at sample `k` (`dt_s[0]` is usually 0) and `current_a[k]`
    the current over it; `tau_s` and `resistance_ohm` may vary per sample.
    """
    a = np.exp(-dt_s / tau_s)
    return linear_recursion(a, resistance_ohm * (1.0 - a) * current_a)


@dataclass(frozen=True)
class EdgeResistance:
    """R0 of one pulse from its two edges (001 eq 2.2)."""

    r0_ohm: float
    r_on_ohm: float
    r_off_ohm: float
    on_delay_s: float      # time from the last sample before the onset to the first after
    off_delay_s: float


def edge_resistance(t: FloatArray, v: FloatArray, i: FloatArray, a: int, b: int, c: int,
                    d: int, onset_a: float, end_a: float) -> EdgeResistance:
    """R0 of a pulse with edge samples `a, b, c, d` and onset/end currents (001 eq 2.2)."""
    i_before = float(i[a])
    i_after = float(i[d]) if d < i.size else 0.0
    dv_on = float(v[b] - v[a])
    dv_off = float(v[d] - v[c])
    di_on = onset_a - i_before
    di_off = i_after - end_a
    r_on = -dv_on / di_on if di_on != 0 else float('nan')
    r_off = -dv_off / di_off if di_off != 0 else float('nan')
    r0 = (abs(dv_on) + abs(dv_off)) / (abs(di_on) + abs(di_off))
    return EdgeResistance(r0_ohm=r0, r_on_ohm=r_on, r_off_ohm=r_off,
                          on_delay_s=float(t[b] - t[a]), off_delay_s=float(t[d] - t[c]))


@dataclass(frozen=True)
class Window:
    """Samples of one SOC level's fit: `y = v - OCV(soc) + R0 i` against the current.

    `t_s` and `current_a` start with a lead-in of the record before the window (`first` samples),
    so the branches carry the polarization of the history into the window; `y_v` and `weight`
    cover the window only.
    """

    t_s: FloatArray
    current_a: FloatArray
    y_v: FloatArray
    weight: FloatArray
    first: int = 0

    def __post_init__(self) -> None:
        if not (self.t_s.size == self.current_a.size
                and self.y_v.size == self.weight.size == self.t_s.size - self.first):
            msg = (f'window arrays do not match: {self.t_s.size} times, {self.current_a.size} '
                   f'currents, {self.y_v.size} voltages, {self.weight.size} weights, lead-in '
                   f'{self.first}')
            raise ValueError(msg)

    @property
    def dt_s(self) -> FloatArray:
        """Intervals ending at each sample (0 for the first)."""
        return np.diff(self.t_s, prepend=self.t_s[0])


@dataclass(frozen=True)
class WindowFit:
    """RC branches of one window: `R_j`, `tau_j`, offset and RMS residual."""

    r_ohm: tuple[float, ...]
    tau_s: tuple[float, ...]
    offset_v: float
    rms_v: float
    n_samples: int


def _design(window: Window, taus: FloatArray) -> FloatArray:
    dt = window.dt_s
    rows = slice(window.first, None)
    cols = [np.ones(window.y_v.size)]
    for tau in taus:
        cols.append(-rc_response(dt, window.current_a, float(tau))[rows])
    return np.stack(cols, axis=1)


def _solve_linear(window: Window, taus: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Best `(c, R_1..R_n)` for fixed time constants, and the weighted residual."""
    design = _design(window, taus)
    n = taus.size
    w = window.weight
    lb = np.concatenate([[-np.inf], np.full(n, MIN_RESISTANCE_OHM)])
    ub = np.full(n + 1, np.inf)
    sol = lsq_linear(design * w[:, None], window.y_v * w, bounds=(lb, ub), method='bvls')
    beta = np.asarray(sol.x, dtype=float)
    return beta, (design @ beta - window.y_v) * w


def _to_taus(z: FloatArray) -> FloatArray:
    # z = [log tau1, log(tau2/tau1), ...]: ordered time constants by construction.
    return np.exp(np.cumsum(z))


@dataclass(frozen=True)
class TauBounds:
    """Range of the time constants, s."""

    min_s: float
    max_s: float

    def __post_init__(self) -> None:
        if not 0 < self.min_s < self.max_s:
            msg = f'need 0 < min_s < max_s, got {self.min_s}, {self.max_s}'
            raise ValueError(msg)


def _grid(n_branches: int, bounds: TauBounds, points: int = 9) -> list[FloatArray]:
    taus = np.geomspace(bounds.min_s, bounds.max_s, points)
    if n_branches == 1:
        return [np.array([np.log(tau)]) for tau in taus]
    out = []
    for lo in taus:
        for hi in taus[taus > 2.5 * lo]:
            out.append(np.array([np.log(lo), np.log(hi / lo)]))
    return out


def _bounds(n_branches: int, bounds: TauBounds) -> tuple[FloatArray, FloatArray]:
    span = np.log(bounds.max_s / bounds.min_s)
    lo = np.array([np.log(bounds.min_s)] + [np.log(1.5)] * (n_branches - 1))
    hi = np.array([np.log(bounds.max_s)] + [span] * (n_branches - 1))
    return lo, hi


def fit_windows(windows: list[Window], n_branches: int, bounds: TauBounds) -> list[WindowFit]:
    """Fit `n_branches` RC branches to each window on its own (time constants per window)."""
    return [_fit_group([w], n_branches, bounds)[0] for w in windows]


def _fit_group(windows: list[Window], n_branches: int, bounds: TauBounds) -> list[WindowFit]:
    def residual(z: FloatArray) -> FloatArray:
        taus = _to_taus(z)
        if taus[-1] > bounds.max_s * 1.0001:
            taus = np.minimum(taus, bounds.max_s)
        return np.concatenate([_solve_linear(w, taus)[1] for w in windows])

    starts = _grid(n_branches, bounds)
    costs = [float(np.sum(residual(z) ** 2)) for z in starts]
    z0 = starts[int(np.argmin(costs))]
    lo, hi = _bounds(n_branches, bounds)
    z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
    sol = least_squares(residual, z0, bounds=(lo, hi), x_scale=1.0, diff_step=1e-4,
                        xtol=1e-10, ftol=1e-12, max_nfev=200 * (n_branches + 1))
    taus = np.minimum(_to_taus(np.asarray(sol.x, dtype=float)), bounds.max_s)
    fits = []
    for w in windows:
        beta, res = _solve_linear(w, taus)
        unweighted = res / np.where(w.weight > 0, w.weight, 1.0)
        fits.append(WindowFit(
            r_ohm=tuple(float(r) for r in beta[1:n_branches + 1]),
            tau_s=tuple(float(tau) for tau in taus), offset_v=float(beta[0]),
            rms_v=float(np.sqrt(np.mean(unweighted ** 2))), n_samples=int(w.y_v.size)))
    return fits


@dataclass(frozen=True)
class TableProblem:
    """A joint fit of SOC tables of branch resistances over the whole record.

    `basis[k, b]` is the weight of breakpoint `b` in the linear interpolation of a parameter at
    the SOC where interval `k` starts (the product's models step each branch with its
    parameters there); `y_v = v - OCV(soc) + R0(soc) i` at every sample; `rows` are the sample
    indices fitted (the level windows, concatenated) and `row_window` the window of each row,
    which gets its own offset.

    `smoothing` (dimensionless, 0 = off) adds penalty rows on the curvature of each resistance
    table, `smoothing * I_rms * sqrt(rows / breakpoints) * 0.1^2 * d2R/dSOC2`: a kink that
    changes the slope by `dR` per 0.1 SOC costs about `smoothing` times what changing one
    level's resistance by `dR` costs in the data. A table linear in SOC costs nothing; a
    zig-zag between neighbouring breakpoints (which the data often leave open, each window
    seeing two of them) is damped.
    """

    dt_s: FloatArray
    current_a: FloatArray
    basis: FloatArray
    y_v: FloatArray
    rows: NDArray[np.int64]
    row_window: NDArray[np.int64]
    n_windows: int
    breakpoints: FloatArray
    smoothing: float = 0.0


@dataclass(frozen=True)
class TableFit:
    """Result of `fit_tables`: `r_ohm[b, j]` at each breakpoint, shared `tau_s[j]`."""

    r_ohm: FloatArray
    tau_s: tuple[float, ...]
    offset_v: FloatArray
    residual_v: FloatArray     # per row


def interpolation_basis(soc: FloatArray, breakpoints: FloatArray) -> FloatArray:
    """Linear-interpolation weights `(n, n_bp)` of `soc` over `breakpoints` (clamped)."""
    eye = np.eye(breakpoints.size)
    return np.stack([np.interp(soc, breakpoints, eye[b]) for b in range(breakpoints.size)],
                    axis=1)


def _table_design(problem: TableProblem, taus: FloatArray) -> FloatArray:
    n_rows = problem.rows.size
    cols = [np.zeros((n_rows, problem.n_windows))]
    cols[0][np.arange(n_rows), problem.row_window] = 1.0
    drive = problem.basis * problem.current_a[:, None]
    for tau in taus:
        a = np.exp(-problem.dt_s / tau)
        cols.append(-linear_recursion(a, (1.0 - a)[:, None] * drive)[problem.rows])
    return np.concatenate(cols, axis=1)


def _smoothing_rows(problem: TableProblem, n_branches: int) -> FloatArray:
    """Penalty rows on each table's curvature d2R/dSOC2 (see `TableProblem.smoothing`)."""
    n_bp = problem.basis.shape[1]
    n_cols = problem.n_windows + n_branches * n_bp
    if problem.smoothing <= 0 or n_bp < 3:
        return np.zeros((0, n_cols))
    bp = problem.breakpoints
    current = float(np.sqrt(np.mean(problem.current_a[problem.rows] ** 2)))
    weight = problem.smoothing * current * np.sqrt(problem.rows.size / n_bp) * SMOOTH_SOC ** 2
    rows = []
    for j in range(n_branches):
        for b in range(1, n_bp - 1):
            h0, h1 = bp[b] - bp[b - 1], bp[b + 1] - bp[b]
            scale = 2.0 * weight / (h0 + h1)
            row = np.zeros(n_cols)
            base = problem.n_windows + j * n_bp
            row[base + b - 1] = scale / h0
            row[base + b] = -scale * (1.0 / h0 + 1.0 / h1)
            row[base + b + 1] = scale / h1
            rows.append(row)
    return np.array(rows)


def _solve_table(problem: TableProblem, taus: FloatArray) -> tuple[FloatArray, FloatArray]:
    design = _table_design(problem, taus)
    n_r = design.shape[1] - problem.n_windows
    penalty = _smoothing_rows(problem, taus.size)
    lb = np.concatenate([np.full(problem.n_windows, -np.inf), np.full(n_r, MIN_RESISTANCE_OHM)])
    ub = np.full(design.shape[1], np.inf)
    target = problem.y_v[problem.rows]
    # The same bounded problem on the triangular factor of [A | b]: exact, and the bounded
    # solver then iterates on a few dozen rows instead of thousands.
    stacked = np.column_stack([np.vstack([design, penalty]),
                               np.concatenate([target, np.zeros(penalty.shape[0])])])
    factor = np.linalg.qr(stacked, mode='r')
    n = design.shape[1]
    sol = lsq_linear(factor[:, :n], factor[:, n], bounds=(lb, ub), method='bvls')
    beta = np.asarray(sol.x, dtype=float)
    residual = design @ beta - target
    return beta, np.concatenate([residual, penalty @ beta])


def _from_taus(taus: tuple[float, ...]) -> FloatArray:
    logs = np.log(np.asarray(taus, dtype=float))
    return np.concatenate([logs[:1], np.diff(logs)])


def fit_tables(problem: TableProblem, n_branches: int, bounds: TauBounds, *,
               start: tuple[float, ...] | None = None) -> TableFit:
    """Fit branch resistance tables with time constants shared by all SOCs (variable
    projection: exact bounded linear least squares inside, `least_squares` on the time
    constants outside, started from `start` or else the best point of a coarse grid)."""
    def residual(z: FloatArray) -> FloatArray:
        return _solve_table(problem, np.minimum(_to_taus(z), bounds.max_s))[1]

    lo, hi = _bounds(n_branches, bounds)
    if start is None:
        starts = _grid(n_branches, bounds, points=7)
        costs = [float(np.sum(residual(z) ** 2)) for z in starts]
        z0 = starts[int(np.argmin(costs))]
    else:
        z0 = _from_taus(start)
    z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
    # From a warm start (a previous round's time constants) a few iterations suffice.
    sol = least_squares(residual, z0, bounds=(lo, hi), diff_step=1e-4, xtol=1e-8, ftol=1e-10,
                        max_nfev=(100 if start is None else 30) * (n_branches + 1))
    taus = np.minimum(_to_taus(np.asarray(sol.x, dtype=float)), bounds.max_s)
    beta, res = _solve_table(problem, taus)
    res = res[:problem.rows.size]
    n_bp = problem.basis.shape[1]
    r = beta[problem.n_windows:].reshape(n_branches, n_bp).T
    return TableFit(r_ohm=r, tau_s=tuple(float(x) for x in taus),
                    offset_v=beta[:problem.n_windows], residual_v=res)
