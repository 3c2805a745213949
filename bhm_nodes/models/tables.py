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
