"""The compiled kernels of every battery model: one implementation, used everywhere.

A model is a flat float64 parameter vector `p` (built by the model's class, see
`bhm_nodes.models.rc` and `bhm_nodes.models.nasa`): `p[0]` is the model's kind, the rest is
laid out by the kind's `pack` function. Every kernel here takes `p` first and dispatches on the
kind inside the compiled code, so the filters, the simulators and the tracker call one function
whatever the model. The equations are in `docs/equations.md`.

Conventions: a state `x` is a float64 array `(n,)`, rows of states `(m, n)`; the current is in
amperes, positive when discharging; time steps in seconds. Kernels never allocate in the
one-state functions (outputs are passed in), so a filter step costs no Python object.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bhm_nodes.models import nasa_kernels as nasa
from bhm_nodes.models import rc_kernels as rc

KIND_RC = rc.KIND
KIND_NASA = nasa.KIND

_JIT = dict(cache=True, nogil=True, error_model='numpy')


# --- the base models: a switch over the kinds -----------------------------------------------

@numba.njit(**_JIT)
def _n_states(p):
    if p[0] == KIND_RC:
        return rc.n_states(p)
    return nasa.n_states(p)


@numba.njit(**_JIT)
def _soc(p, x):
    if p[0] == KIND_RC:
        return rc.soc(p, x)
    return nasa.soc(p, x)


@numba.njit(**_JIT)
def _soc_gradient(p, x, g):
    if p[0] == KIND_RC:
        rc.soc_gradient(p, x, g)
    else:
        nasa.soc_gradient(p, x, g)


@numba.njit(**_JIT)
def _clamp(p, x):
    if p[0] == KIND_RC:
        rc.clamp(p, x)
    else:
        nasa.clamp(p, x)


@numba.njit(**_JIT)
def _step(p, x, i, dt, out):
    if p[0] == KIND_RC:
        rc.step(p, x, i, dt, out)
    else:
        nasa.step(p, x, i, dt, out)


@numba.njit(**_JIT)
def _predict(p, x, i, dt, out, f):
    if p[0] == KIND_RC:
        rc.predict(p, x, i, dt, out, f)
    else:
        nasa.predict(p, x, i, dt, out, f)


@numba.njit(**_JIT)
def _measure(p, x, i, h):
    if p[0] == KIND_RC:
        return rc.measure(p, x, i, h)
    return nasa.measure(p, x, i, h)


@numba.njit(**_JIT)
def _source(p, x):
    if p[0] == KIND_RC:
        return rc.source(p, x)
    return nasa.source(p, x)


# --- any model: a base model, or a base model augmented with a resistance factor ------------
# The augmented model (`p[0] == KIND_AUGMENTED`, the base's vector from `p[AUGMENTED_BASE]`)
# has one more state `s`, last, multiplying the base's ohmic resistance: `v = e - s r i`; `s`
# is a random walk kept within `[p[1], p[2]]` (see bhm_nodes.core.adaptive).

KIND_AUGMENTED = 3.0
AUGMENTED_BASE = 4


@numba.njit(**_JIT)
def n_states(p):
    """Length of the state vector."""
    if p[0] == KIND_AUGMENTED:
        return _n_states(p[AUGMENTED_BASE:]) + 1
    return _n_states(p)


@numba.njit(**_JIT)
def soc(p, x):
    """SOC of one state."""
    if p[0] == KIND_AUGMENTED:
        return _soc(p[AUGMENTED_BASE:], x[:-1])
    return _soc(p, x)


@numba.njit(**_JIT)
def soc_gradient(p, x, g):
    """d soc / d x into `g`."""
    if p[0] == KIND_AUGMENTED:
        _soc_gradient(p[AUGMENTED_BASE:], x[:-1], g[:-1])
        g[-1] = 0.0
    else:
        _soc_gradient(p, x, g)


@numba.njit(**_JIT)
def clamp(p, x):
    """Clamp the state in place to SOC in [0, 1] (NaN left as it is)."""
    if p[0] == KIND_AUGMENTED:
        _clamp(p[AUGMENTED_BASE:], x[:-1])
        if x[-1] < p[1]:
            x[-1] = p[1]
        elif x[-1] > p[2]:
            x[-1] = p[2]
    else:
        _clamp(p, x)


@numba.njit(**_JIT)
def step(p, x, i, dt, out):
    """Advance `x` by `dt` under the current `i` (held) into `out` (may be `x` itself)."""
    if p[0] == KIND_AUGMENTED:
        s = x[-1]
        _step(p[AUGMENTED_BASE:], x[:-1], i, dt, out[:-1])
        out[-1] = s
    else:
        _step(p, x, i, dt, out)


@numba.njit(**_JIT)
def predict(p, x, i, dt, out, f):
    """`step` into `out` and its Jacobian d out / d x into `f` (`(n, n)`)."""
    if p[0] == KIND_AUGMENTED:
        n = x.shape[0]
        s = x[-1]
        for k in range(n):
            f[k, n - 1] = 0.0
            f[n - 1, k] = 0.0
        _predict(p[AUGMENTED_BASE:], x[:-1], i, dt, out[:-1], f[:-1, :-1])
        f[n - 1, n - 1] = 1.0
        out[-1] = s
    else:
        _predict(p, x, i, dt, out, f)


@numba.njit(**_JIT)
def source(p, x):
    """`(e, r)`: the terminal voltage is `e - r * i` (r = 0 for a model without an ohmic term)."""
    if p[0] == KIND_AUGMENTED:
        e, r = _source(p[AUGMENTED_BASE:], x[:-1])
        return e, x[-1] * r
    return _source(p, x)


@numba.njit(**_JIT)
def voltage(p, x, i):
    """Terminal voltage of one state under the current `i`."""
    e, r = source(p, x)
    return e - r * i


@numba.njit(**_JIT)
def measure(p, x, i, h):
    """Terminal voltage, and its gradient d v / d x into `h`."""
    if p[0] == KIND_AUGMENTED:
        # The base gradient of `e - r i` is `de/dx - i dr/dx`; with the factor it is
        # `de/dx - s i dr/dx`, from the base gradient at `i` and at zero current.
        base = p[AUGMENTED_BASE:]
        xb = x[:-1]
        s = x[-1]
        hb = h[:-1]
        _measure(base, xb, 0.0, hb)
        n = hb.shape[0]
        h0 = hb.copy()
        _measure(base, xb, i, hb)
        for k in range(n):
            hb[k] = h0[k] + s * (hb[k] - h0[k])
        e, r = _source(base, xb)
        h[-1] = -r * i
        return e - s * r * i
    return _measure(p, x, i, h)


# --- rows of states ----------------------------------------------------------------------------

@numba.njit(**_JIT)
def step_rows(p, x, i, dt, out):
    """`step` of each row of `x` (`(m, n)`), each with its current and step (`(m,)`)."""
    for k in range(x.shape[0]):
        step(p, x[k], i[k], dt[k], out[k])


@numba.njit(**_JIT)
def voltage_rows(p, x, i, out):
    for k in range(x.shape[0]):
        out[k] = voltage(p, x[k], i[k])


@numba.njit(**_JIT)
def source_rows(p, x, e, r):
    for k in range(x.shape[0]):
        e[k], r[k] = source(p, x[k])


@numba.njit(**_JIT)
def soc_rows(p, x, out):
    for k in range(x.shape[0]):
        out[k] = soc(p, x[k])


@numba.njit(**_JIT)
def clamp_rows(p, x):
    for k in range(x.shape[0]):
        clamp(p, x[k])


@numba.njit(**_JIT)
def soc_gradient_rows(p, x, out):
    for k in range(x.shape[0]):
        soc_gradient(p, x[k], out[k])


@numba.njit(**_JIT)
def state_jacobian_rows(p, x, i, dt, out):
    n = x.shape[1]
    scratch = np.empty(n)
    for k in range(x.shape[0]):
        predict(p, x[k], i[k], dt[k], scratch, out[k])


@numba.njit(**_JIT)
def output_jacobian_rows(p, x, i, out):
    for k in range(x.shape[0]):
        measure(p, x[k], i[k], out[k])


@numba.njit(**_JIT)
def power_current(e, r, power_w):
    """The discharge current drawing `power_w` from a source `e` behind `r`; NaN if none can.

    The smaller root of `(e - r i) i = P`, as `2P / (e + sqrt(e^2 - 4 r P))` (exact as r -> 0).
    """
    disc = e * e - 4.0 * r * power_w
    if disc >= 0.0 and e > 0.0:
        return 2.0 * power_w / (e + math.sqrt(disc))
    return math.nan
