"""Kernels of NASA's Edge-540T 3-capacitor circuit (see docs/equations.md, NASA circuit).

State `[qb, qcp, qcs]` (C). With `s = 1 - (qmax - qb)/cmax` and `sc` = s clipped to [0, 1]:
`Cb = ccb0 + ccb1 sc + ccb2 sc^2 + ccb3 sc^3`, `Ccp = ccp0 + ccp1 exp(ccp2 sc)`,
`Rcp = rcp0 + rcp1 exp(rcp2 sc)`; `v = qb/Cb - qcp/Ccp - qcs/Cs`, `ib = i + v/Rp`,
`dqb/dt = -ib`, `dqcp/dt = ib - qcp/(Rcp Ccp)`, `dqcs/dt = ib - qcs/(Rs Cs)`. A step holds
`ib` at its start-of-step value and advances each branch exactly, with `Rcp`, `Ccp` at the
step's mid-point SOC `s - i dt / (2 cmax)`.

Parameter vector (built by `bhm_nodes.models.nasa.NasaCircuitModel.pack`): p[0] kind (2),
p[1] qmax, p[2] cmax, p[3:7] ccb0..ccb3, p[7] 1 if Ccp is constant (ccp1 = 0), p[8:11]
ccp0, ccp1, ccp2, p[11] Cs, p[12] Rp, p[13:16] rcp0, rcp1, rcp2, p[16] Rs.
"""
from __future__ import annotations

import math

import numba

KIND = 2.0
_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def n_states(p):
    return 3


@numba.njit(**_JIT)
def _clip(s):
    return 0.0 if s < 0.0 else 1.0 if s > 1.0 else s


@numba.njit(**_JIT)
def soc(p, x):
    return 1.0 - (p[1] - x[0]) / p[2]


@numba.njit(**_JIT)
def soc_gradient(p, x, g):
    g[0] = 1.0 / p[2]
    g[1] = 0.0
    g[2] = 0.0


@numba.njit(**_JIT)
def clamp(p, x):
    low = p[1] - p[2]
    if x[0] < low:
        x[0] = low
    elif x[0] > p[1]:
        x[0] = p[1]


@numba.njit(**_JIT)
def _cb(p, sc):
    return p[3] + sc * (p[4] + sc * (p[5] + sc * p[6]))


@numba.njit(**_JIT)
def _ccp(p, sc):
    if p[7] != 0.0:
        return p[8]
    return p[8] + p[9] * math.exp(p[10] * sc)


@numba.njit(**_JIT)
def _rcp(p, sc):
    return p[13] + p[14] * math.exp(p[15] * sc)


@numba.njit(**_JIT)
def source(p, x):
    sc = _clip(soc(p, x))
    return x[0] / _cb(p, sc) - x[1] / _ccp(p, sc) - x[2] / p[11], 0.0


@numba.njit(**_JIT)
def step(p, x, i, dt, out):
    qb, qcp, qcs = x[0], x[1], x[2]
    s = soc(p, x)
    ib = i + source(p, x)[0] / p[12]
    sm = _clip(s - i * dt / (2.0 * p[2]))
    tau_cp = _rcp(p, sm) * _ccp(p, sm)
    tau_s = p[16] * p[11]
    a_cp = math.exp(-dt / tau_cp)
    a_s = math.exp(-dt / tau_s)
    out[0] = qb - ib * dt
    out[1] = a_cp * qcp + tau_cp * (1.0 - a_cp) * ib
    out[2] = a_s * qcs + tau_s * (1.0 - a_s) * ib


@numba.njit(**_JIT)
def _output_gradient(p, x, h):
    """d v / d x into `h` (the SOC dependence of Cb and Ccp included)."""
    s = soc(p, x)
    inside = 0.0 <= s <= 1.0
    sc = _clip(s)
    cb = _cb(p, sc)
    dcb = p[4] + sc * (2.0 * p[5] + sc * 3.0 * p[6]) if inside else 0.0
    ccp = _ccp(p, sc)
    dccp = 0.0
    if inside and p[7] == 0.0:
        dccp = p[9] * p[10] * math.exp(p[10] * sc)
    h[0] = 1.0 / cb + (-x[0] * dcb / (cb * cb) + x[1] * dccp / (ccp * ccp)) / p[2]
    h[1] = -1.0 / ccp
    h[2] = -1.0 / p[11]


@numba.njit(**_JIT)
def measure(p, x, i, h):
    _output_gradient(p, x, h)
    return source(p, x)[0]   # no ohmic term: the voltage does not depend on the current


@numba.njit(**_JIT)
def predict(p, x, i, dt, out, f):
    qcp = x[1]
    cmax = p[2]
    rp = p[12]
    s = soc(p, x)
    ib = i + source(p, x)[0] / rp
    sm_raw = s - i * dt / (2.0 * cmax)
    inside = 0.0 <= sm_raw <= 1.0
    sm = _clip(sm_raw)
    ccp_m = _ccp(p, sm)
    dccp_m = 0.0
    if inside and p[7] == 0.0:
        dccp_m = p[9] * p[10] * math.exp(p[10] * sm)
    erp = math.exp(p[15] * sm)
    rcp_m = p[13] + p[14] * erp
    drcp_m = p[14] * p[15] * erp if inside else 0.0
    tau_cp = rcp_m * ccp_m
    tau_s = p[16] * p[11]
    a_cp = math.exp(-dt / tau_cp)
    a_s = math.exp(-dt / tau_s)
    g_cp = tau_cp * (1.0 - a_cp)
    g_s = tau_s * (1.0 - a_s)
    # d ib / d x: the output gradient over Rp (f's last row as scratch).
    _output_gradient(p, x, f[2])
    d0 = f[2, 0] / rp
    d1 = f[2, 1] / rp
    d2 = f[2, 2] / rp
    dtau_dqb = (drcp_m * ccp_m + rcp_m * dccp_m) / cmax
    da_dtau = a_cp * dt / (tau_cp * tau_cp)
    dg_dtau = (1.0 - a_cp) - a_cp * dt / tau_cp
    f[0, 0] = -dt * d0 + 1.0
    f[0, 1] = -dt * d1
    f[0, 2] = -dt * d2
    f[1, 0] = g_cp * d0 + (da_dtau * qcp + dg_dtau * ib) * dtau_dqb
    f[1, 1] = g_cp * d1 + a_cp
    f[1, 2] = g_cp * d2
    f[2, 0] = g_s * d0
    f[2, 1] = g_s * d1
    f[2, 2] = g_s * d2 + a_s
    out[0] = x[0] - ib * dt
    out[1] = a_cp * qcp + g_cp * ib
    out[2] = a_s * x[2] + g_s * ib


@numba.njit(**_JIT)
def coefficients_rows(p, s, out):
    """`(Cb, Ccp, Rcp)` at each SOC of `s` (clipped to [0, 1]) into the rows of `out`."""
    for k in range(s.shape[0]):
        sc = _clip(s[k])
        out[k, 0] = _cb(p, sc)
        out[k, 1] = _ccp(p, sc)
        out[k, 2] = _rcp(p, sc)
