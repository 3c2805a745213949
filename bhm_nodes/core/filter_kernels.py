"""The compiled steps of Coulomb counting and the EKF: the one implementation of each.

Both work on one state `x` (`(n,)`) and covariance `P` (`(n, n)`) in place, through the model
kernels of `bhm_nodes.models.kernels`, so a filter step makes no Python object. The filter's
constants are one vector `fs` (`filter_spec`): `[0]` current noise std (A), `[1]` capacity (C),
`[2]` voltage noise variance (V^2), `[3:3+n]` process noise densities. The process
noise over a step of `dt` is `diag(q) dt` plus the current sensor's noise integrated into the
SOC, `(sigma_i dt / Q)^2`, along the SOC direction of the predicted state:
`g g' / (g'g)^2` with `g = d soc / d x`. The EKF updates in Joseph form and symmetrizes; both
clamp the SOC of the mean only (P stays positive definite). See docs/equations.md, Filters.
"""
from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from bhm_nodes.models import kernels

_JIT = dict(cache=True, nogil=True, error_model='numpy')


def filter_spec(tuning: object, capacity_ah: float) -> np.ndarray:
    """The filter constants `fs` of a `FilterTuning` (see the module docstring)."""
    t: Any = tuning
    return np.array([float(t.current_noise_std_a), float(capacity_ah) * 3600.0,
                     float(t.voltage_noise_std_v) ** 2, *t.process_noise_density], dtype=float)


@numba.njit(**_JIT)
def _sandwich(a, m):
    """`a m a'` of small square matrices (loops: no BLAS call for 2-5 states)."""
    n = a.shape[0]
    am = np.zeros((n, n))
    for r in range(n):
        for k in range(n):
            ark = a[r, k]
            for c in range(n):
                am[r, c] += ark * m[k, c]
    out = np.zeros((n, n))
    for r in range(n):
        for c in range(n):
            acc = 0.0
            for k in range(n):
                acc += am[r, k] * a[c, k]
            out[r, c] = acc
    return out


@numba.njit(**_JIT)
def add_process_noise(p, fs, x, dt, out):
    """Add the discrete process noise over `dt` at the state `x` to `out` (`(n, n)`)."""
    n = x.shape[0]
    current_std = fs[0]
    charge_c = fs[1]
    for k in range(n):
        out[k, k] += fs[3 + k] * dt
    if current_std > 0.0:
        g = np.empty(n)
        kernels.soc_gradient(p, x, g)
        gg = 0.0
        for k in range(n):
            gg += g[k] * g[k]
        scale = max(gg, 1e-300) ** 2
        sigma = current_std * dt / charge_c
        var = sigma * sigma / scale
        for r in range(n):
            for c in range(n):
                out[r, c] += g[r] * g[c] * var


@numba.njit(**_JIT)
def _predict(p, fs, x, pm, i, dt):
    """Predict `x` and `pm` in place: `x = f(x)`, `P = F P F' + Q`, symmetrized."""
    n = x.shape[0]
    xp = np.empty(n)
    f = np.empty((n, n))
    kernels.predict(p, x, i, dt, xp, f)
    pp = _sandwich(f, pm)
    add_process_noise(p, fs, xp, dt, pp)
    for r in range(n):
        x[r] = xp[r]
        for c in range(n):
            pm[r, c] = 0.5 * (pp[r, c] + pp[c, r])


@numba.njit(**_JIT)
def cc_step(p, fs, x, pm, i, dt, i_out):
    """Coulomb counting (the model's step, no correction): returns the predicted voltage."""
    _predict(p, fs, x, pm, i, dt)
    kernels.clamp(p, x)
    return kernels.voltage(p, x, i_out)


@numba.njit(**_JIT)
def ekf_step(p, fs, x, pm, i, dt, v, i_out, out):
    """EKF predict and Joseph-form update with the voltage `v` measured at `i_out`.

    Fills `out` with `(voltage at the posterior, innovation, innovation variance)`.
    """
    _predict(p, fs, x, pm, i, dt)
    r_v2 = fs[2]
    n = x.shape[0]
    h = np.empty(n)
    v_prior = kernels.measure(p, x, i_out, h)
    innovation = v - v_prior
    ph = np.zeros(n)
    for r in range(n):
        for c in range(n):
            ph[r] += pm[r, c] * h[c]
    s = r_v2
    for k in range(n):
        s += h[k] * ph[k]
    gain = ph / s
    for k in range(n):
        x[k] += gain[k] * innovation
    ikh = np.eye(n)
    for r in range(n):
        for c in range(n):
            ikh[r, c] -= gain[r] * h[c]
    pu = _sandwich(ikh, pm)
    for r in range(n):
        for c in range(n):
            pu[r, c] += r_v2 * gain[r] * gain[c]
    for r in range(n):
        for c in range(n):
            pm[r, c] = 0.5 * (pu[r, c] + pu[c, r])
    kernels.clamp(p, x)
    out[0] = kernels.voltage(p, x, i_out)
    out[1] = innovation
    out[2] = s


@numba.njit(**_JIT)
def soc_std(p, x, pm):
    """`sqrt(g P g')` with `g = d soc / d x` (0 for a negative quadratic form)."""
    n = x.shape[0]
    g = np.empty(n)
    kernels.soc_gradient(p, x, g)
    q = 0.0
    for r in range(n):
        for c in range(n):
            q += g[r] * pm[r, c] * g[c]
    return math.sqrt(max(q, 0.0))


# --- the unscented Kalman filter ------------------------------------------------------------

@numba.njit(**_JIT)
def _cholesky(a, out):
    """Lower Cholesky factor of `a` into `out`; False where `a` is not positive definite (a NaN
    passes through as NaN, no failure)."""
    n = a.shape[0]
    for r in range(n):
        for c in range(n):
            out[r, c] = 0.0
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= out[j, k] * out[j, k]
        if s != s:
            out[j, j] = s
        elif s <= 0.0:
            return False
        else:
            out[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= out[i, k] * out[j, k]
            out[i, j] = t / out[j, j]
    return True


@numba.njit(**_JIT)
def guarded_cholesky(a, out):
    """Cholesky factor of `a` into `out`; if `a` is not positive definite, of its nearest
    repaired form (eigenvalues floored at 1e-12 of the largest). Returns whether it repaired."""
    if _cholesky(a, out):
        return False
    n = a.shape[0]
    sym = 0.5 * (a + a.T)
    w, v = np.linalg.eigh(sym)
    top = 0.0
    for k in range(n):
        top = max(top, abs(w[k]))
    floor = max(top, 1e-300) * 1e-12
    scaled = v.copy()
    for c in range(n):
        wc = max(w[c], floor)
        for r in range(n):
            scaled[r, c] *= wc
    repaired = scaled @ v.T
    _cholesky(0.5 * (repaired + repaired.T), out)
    return True


@numba.njit(**_JIT)
def _sigma_points(x, pm, sqrt_c, root, points):
    """The 2n+1 points `x`, `x +- sqrt(c) L[:, j]` into `points`; returns 1 if P was repaired."""
    n = x.shape[0]
    repaired = guarded_cholesky(pm, root)
    for r in range(n):
        points[0, r] = x[r]
    for j in range(n):
        for r in range(n):
            offset = sqrt_c * root[r, j]
            points[1 + j, r] = x[r] + offset
            points[1 + n + j, r] = x[r] - offset
    return 1 if repaired else 0


@numba.njit(**_JIT)
def ukf_step(p, fs, x, pm, i, dt, v, i_out, wm, wc, sqrt_c, out):
    """Unscented predict through the model and update with the voltage `v` measured at `i_out`.

    `x`, `pm` are updated in place. Fills `out` with `(voltage at the posterior, innovation,
    innovation variance)` and returns how many covariance factorizations needed a repair.
    """
    n = x.shape[0]
    m = 2 * n + 1
    root = np.empty((n, n))
    points = np.empty((m, n))
    repairs = _sigma_points(x, pm, sqrt_c, root, points)
    for k in range(m):
        kernels.step(p, points[k], i, dt, points[k])
    for r in range(n):
        acc = 0.0
        for k in range(m):
            acc += wm[k] * points[k, r]
        x[r] = acc
    pp = np.zeros((n, n))
    for k in range(m):
        for r in range(n):
            dr = points[k, r] - x[r]
            for c in range(n):
                pp[r, c] += wc[k] * dr * (points[k, c] - x[c])
    add_process_noise(p, fs, x, dt, pp)
    for r in range(n):
        for c in range(n):
            pm[r, c] = 0.5 * (pp[r, c] + pp[c, r])
    # Redraw the points around the prior so the update sees the process noise too.
    repairs += _sigma_points(x, pm, sqrt_c, root, points)
    r_v2 = fs[2]
    volts = np.empty(m)
    v_prior = 0.0
    for k in range(m):
        volts[k] = kernels.voltage(p, points[k], i_out)
        v_prior += wm[k] * volts[k]
    s = r_v2
    for k in range(m):
        s += wc[k] * (volts[k] - v_prior) ** 2
    gain = np.zeros(n)
    for k in range(m):
        dv = wc[k] * (volts[k] - v_prior)
        for r in range(n):
            gain[r] += dv * (points[k, r] - x[r])
    for r in range(n):
        gain[r] /= s
    innovation = v - v_prior
    for r in range(n):
        x[r] += gain[r] * innovation
    for r in range(n):
        for c in range(n):
            pm[r, c] -= s * (gain[r] * gain[c])   # exactly symmetric: the product commutes
    kernels.clamp(p, x)
    out[0] = kernels.voltage(p, x, i_out)
    out[1] = innovation
    out[2] = s
    return repairs
