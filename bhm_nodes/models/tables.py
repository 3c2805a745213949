"""Interpolation, compiled once: piecewise-linear tables and polynomials in a parameter vector.

Every table the models use (OCV, resistances and capacitances over SOC) is a run of `k`
breakpoints and `k` values stored in a flat float64 array; these kernels evaluate it where it
lies. A table of one value is a constant. Linear interpolation is clamped at the ends, with
numpy's arithmetic (`numpy.interp`), and the slope of a table is that of the segment holding
the argument, zero outside the breakpoints (where the table is clamped).
"""
from __future__ import annotations

import numba

_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def segment(p, xs, k, x):
    """Index `j` of the segment `[xp[j], xp[j+1]]` holding `x` (bisection; `0 <= j <= k-2`)."""
    lo = 0
    hi = k
    while lo < hi:             # bisect_right
        mid = (lo + hi) // 2
        if x < p[xs + mid]:
            hi = mid
        else:
            lo = mid + 1
    j = lo - 1
    if j < 0:
        return 0
    if j > k - 2:
        return k - 2
    return j


@numba.njit(**_JIT)
def value(p, xs, fs, k, x):
    """The table with breakpoints at `p[xs:xs+k]` and values at `p[fs:fs+k]`, at `x`."""
    if k == 1:
        return p[fs]
    if x != x:
        return x
    if x <= p[xs]:
        return p[fs]
    if x >= p[xs + k - 1]:
        return p[fs + k - 1]
    j = segment(p, xs, k, x)
    x0 = p[xs + j]
    if x0 == x:
        return p[fs + j]
    f0 = p[fs + j]
    f1 = p[fs + j + 1]
    slope = (f1 - f0) / (p[xs + j + 1] - x0)
    v = slope * (x - x0) + f0
    if v != v:                 # numpy's fallback for an infinite slope
        v = slope * (x - p[xs + j + 1]) + f1
        if v != v and f0 == f1:
            v = f0
    return v


@numba.njit(**_JIT)
def slope(p, xs, fs, k, x):
    """d value / d x: the slope of the segment holding `x`, zero outside the breakpoints."""
    if k == 1:
        return 0.0
    if not (p[xs] <= x <= p[xs + k - 1]):
        return 0.0
    j = segment(p, xs, k, x)
    return (p[fs + j + 1] - p[fs + j]) / (p[xs + j + 1] - p[xs + j])


@numba.njit(**_JIT)
def horner(p, cs, m, x):
    """The polynomial with coefficients `p[cs:cs+m]`, highest power first, at `x`."""
    acc = p[cs]
    for j in range(1, m):
        acc = p[cs + j] + acc * x
    return acc


@numba.njit(**_JIT)
def values(p, xs, fs, k, x, out):
    """`value` at each of `x` into `out`."""
    for j in range(x.shape[0]):
        out[j] = value(p, xs, fs, k, x[j])


# --- Grids: a value over SOC x |current| x temperature ------------------------------------------
#
# A grid block at offset `g` of the parameter vector:
#     p[g] = n_s, p[g+1] = n_i, p[g+2] = n_t (breakpoints per axis, each >= 1),
#     then the SOC, |current| and temperature breakpoints (increasing), then the
#     n_s * n_i * n_t values, SOC slowest, temperature fastest (C order of [s, i, t]).
# Interpolation is multilinear, clamped at every axis' ends (an axis of one breakpoint is a
# constant along it), so a grid of one value is a constant and one with n_i = n_t = 1 is the
# SOC table above.


def grid_size(n_s, n_i, n_t):
    """Length of a grid block with these numbers of breakpoints."""
    return 3 + n_s + n_i + n_t + n_s * n_i * n_t


@numba.njit(**_JIT)
def _axis(p, xs, k, x):
    """`(j, w)`: the segment of axis `p[xs:xs+k]` holding `x` (clamped) and the weight of its
    upper end; `(0, 0.0)` for an axis of one breakpoint."""
    if k == 1 or x <= p[xs]:
        return 0, 0.0
    if x >= p[xs + k - 1]:
        return k - 2, 1.0
    j = segment(p, xs, k, x)
    return j, (x - p[xs + j]) / (p[xs + j + 1] - p[xs + j])


@numba.njit(**_JIT)
def _grid_at(p, vs, n_i, n_t, js, ji, jt, ws, wi, wt, cs, ci, ct):
    """Multilinear blend of the corners of the cell `(js, ji, jt)` with upper-end weights
    `(ws, wi, wt)`; `cs, ci, ct`: corners per axis (2, or 1 for an axis of one breakpoint)."""
    acc = 0.0
    for a in range(cs):
        fa = (1.0 - ws) if a == 0 else ws
        for b in range(ci):
            fb = (1.0 - wi) if b == 0 else wi
            for c in range(ct):
                fc = (1.0 - wt) if c == 0 else wt
                acc += fa * fb * fc * p[vs + ((js + a) * n_i + (ji + b)) * n_t + (jt + c)]
    return acc


@numba.njit(**_JIT)
def grid_value(p, g, s, i_abs, t):
    """The grid at `g` at SOC `s`, current magnitude `i_abs` (A) and temperature `t` (degC)."""
    n_s, n_i, n_t = int(p[g]), int(p[g + 1]), int(p[g + 2])
    xs = g + 3
    xi = xs + n_s
    xt = xi + n_i
    vs = xt + n_t
    if s != s:
        return s
    js, ws = _axis(p, xs, n_s, s)
    ji, wi = _axis(p, xi, n_i, i_abs)
    jt, wt = _axis(p, xt, n_t, t)
    return _grid_at(p, vs, n_i, n_t, js, ji, jt, ws, wi, wt,
                    2 if n_s > 1 else 1, 2 if n_i > 1 else 1, 2 if n_t > 1 else 1)


@numba.njit(**_JIT)
def grid_slope_soc(p, g, s, i_abs, t):
    """d grid / d SOC at `(s, i_abs, t)`: the slope of the SOC segment holding `s`, zero outside
    the SOC breakpoints (where the grid is clamped)."""
    n_s, n_i, n_t = int(p[g]), int(p[g + 1]), int(p[g + 2])
    xs = g + 3
    if n_s == 1 or not (p[xs] <= s <= p[xs + n_s - 1]):
        return 0.0
    xi = xs + n_s
    xt = xi + n_i
    vs = xt + n_t
    js = segment(p, xs, n_s, s)
    ji, wi = _axis(p, xi, n_i, i_abs)
    jt, wt = _axis(p, xt, n_t, t)
    ci, ct = 2 if n_i > 1 else 1, 2 if n_t > 1 else 1
    hi = _grid_at(p, vs, n_i, n_t, js, ji, jt, 1.0, wi, wt, 2, ci, ct)
    lo = _grid_at(p, vs, n_i, n_t, js, ji, jt, 0.0, wi, wt, 2, ci, ct)
    return (hi - lo) / (p[xs + js + 1] - p[xs + js])
