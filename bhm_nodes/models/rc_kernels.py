"""Kernels of the RC-circuit model with N branches (Thevenin is N = 1, 2RC is N = 2).

State `[soc, v_1, ..., v_N]`. Terminal voltage `v = OCV(soc) - sum_j v_j - r0(soc) i`; each
branch `dv_j/dt = -v_j / (r_j c_j) + i / c_j`, advanced by its exact zero-order-hold solution
with `r_j`, `c_j` at the step's starting SOC; `dsoc/dt = -eta i / Q`. See docs/equations.md.

Parameter vector (built by `bhm_nodes.models.rc.RcModel.pack`):
    p[0] kind (1), p[1] N, p[2] capacity Q (C), p[3] coulombic efficiency eta,
    p[4] k (SOC breakpoints, 1 = constants), p[5] offset O of the OCV block,
    p[8:8+k] breakpoints, then r0 (k), r_1..r_N (k each), c_1..c_N (k each);
    then the OCV block at O (`bhm_nodes.models.ocv`).
"""
from __future__ import annotations

import math

import numba

from bhm_nodes.models import ocv as ocv_curve
from bhm_nodes.models import tables

KIND = 1.0
HEADER = 8
_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def n_states(p):
    return int(p[1]) + 1


@numba.njit(**_JIT)
def ocv(p, s):
    """Open-circuit voltage at SOC `s`."""
    return ocv_curve.value_at(p, int(p[5]), s)


@numba.njit(**_JIT)
def ocv_slope(p, s):
    """dOCV/dsoc at `s`."""
    return ocv_curve.slope_at(p, int(p[5]), s)


@numba.njit(**_JIT)
def _param(p, which, s):
    """Value of table `which` (0 = r0, 1..N = r_j, N+1..2N = c_j) at SOC `s`."""
    k = int(p[4])
    return tables.value(p, HEADER, HEADER + k * (which + 1), k, s)


@numba.njit(**_JIT)
def _param_slope(p, which, s):
    k = int(p[4])
    return tables.slope(p, HEADER, HEADER + k * (which + 1), k, s)


@numba.njit(**_JIT)
def soc(p, x):
    return x[0]


@numba.njit(**_JIT)
def soc_gradient(p, x, g):
    g[0] = 1.0
    for j in range(1, x.shape[0]):
        g[j] = 0.0


@numba.njit(**_JIT)
def clamp(p, x):
    if x[0] < 0.0:
        x[0] = 0.0
    elif x[0] > 1.0:
        x[0] = 1.0


@numba.njit(**_JIT)
def step(p, x, i, dt, out):
    n = int(p[1])
    s = x[0]
    for j in range(1, n + 1):
        r = _param(p, j, s)
        a = math.exp(-dt / (r * _param(p, n + j, s)))
        out[j] = a * x[j] + r * (1.0 - a) * i
    out[0] = s - p[3] * i * dt / p[2]


@numba.njit(**_JIT)
def predict(p, x, i, dt, out, f):
    n = int(p[1])
    s = x[0]
    for row in range(n + 1):
        for col in range(n + 1):
            f[row, col] = 0.0
    f[0, 0] = 1.0
    for j in range(1, n + 1):
        r = _param(p, j, s)
        c = _param(p, n + j, s)
        dr = _param_slope(p, j, s)
        dc = _param_slope(p, n + j, s)
        tau = r * c
        a = math.exp(-dt / tau)
        v = x[j]
        da = a * dt / (tau * tau) * (dr * c + r * dc)
        out[j] = a * v + r * (1.0 - a) * i
        f[j, 0] = da * (v - r * i) + dr * (1.0 - a) * i
        f[j, j] = a
    out[0] = s - p[3] * i * dt / p[2]


@numba.njit(**_JIT)
def source(p, x):
    n = int(p[1])
    e = ocv(p, x[0])
    for j in range(1, n + 1):
        e -= x[j]
    return e, _param(p, 0, x[0])


@numba.njit(**_JIT)
def measure(p, x, i, h):
    n = int(p[1])
    s = x[0]
    h[0] = ocv_slope(p, s) - i * _param_slope(p, 0, s)
    for j in range(1, n + 1):
        h[j] = -1.0
    e, r0 = source(p, x)
    return e - r0 * i


def retune(nominal, out, s, r0_ohm, r_ohm, c_f):
    """Write into `out` the parameters `nominal` with the r0, r_j and c_j tables scaled so that at
    SOC `s` they take the values given (`r_ohm`, `c_f`: one per branch); the SOC shape of each
    table is kept. Not compiled: an online identifier calls it when it has new values."""
    n, k = int(nominal[1]), int(nominal[4])
    targets = [r0_ohm, *r_ohm, *c_f]
    if len(targets) != 2 * n + 1:
        msg = f'expected r0 and {n} resistances and capacitances, got {len(targets)} values'
        raise ValueError(msg)
    out[:] = nominal
    for which, (target, base) in enumerate(zip(targets, branch_values(nominal, s))):
        start = HEADER + k * (which + 1)
        out[start:start + k] = nominal[start:start + k] * (float(target) / base)


def branch_values(p, s):
    """`[r0, r_1..r_N, c_1..c_N]` at SOC `s`, as floats (the tables `retune` scales)."""
    return [float(_param(p, which, s)) for which in range(2 * int(p[1]) + 1)]
