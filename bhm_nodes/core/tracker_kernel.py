"""The tracker's per-sample work, compiled once: checks, the step's inputs, divergence, and the
ordinary sample of an EKF or Coulomb counter (see `bhm_nodes.core.tracker`).

`SocTracker` calls `check`, `begin` and `finish` around any estimator's step, and `ordinary`
for a whole ordinary sample; the estimator node's C sample loop calls `ordinary` through its C
address (`ordinary_address()`), without Python. All of them read and write one tracker state
vector `st` and a spec vector `spec` (float64):

    st:   [0] initialized (a sample was taken), [1] last t (s), [2] last voltage (V),
          [3] last current (A), [4] mean current (A, 30 s moving average),
          [5] normalized innovation squared (moving average), [6] samples stepped by `ordinary`,
          [7:7+n] state x, [7+n:7+n+n*n] covariance P (row-major)
    spec: [0] filter (1 EKF, 0 Coulomb counting), [1] lowest and [2] highest plausible voltage,
          [3] max gap (s), [4] divergence time constant (s), [5] divergence NIS limit,
          [6] highest plausible |current| (A), [7] longest plausible step ahead (s),
          [8] n, [9:] the filter's constants (`filter_kernels.filter_spec`)
    out:  [0] soc, [1] soc std, [2] predicted voltage, [3] innovation, [4] its std,
          [5:5+n] x, [5+n:5+n+n*n] P

See docs/equations.md, Tracker.
"""
from __future__ import annotations

import functools
import math

import numba
from numba import types
import numpy as np

from bhm_nodes.core import filter_kernels
from bhm_nodes.models import kernels

OK, NON_FINITE, IMPLAUSIBLE, DUPLICATE, BACKWARDS, IMPLAUSIBLE_CURRENT, JUMP_AHEAD = range(7)
# What `finish` and `ordinary` found (bits): a gap longer than the limit, a diverged filter, a
# non-finite result, an SOC outside the caller's band.
GAP, DIVERGED, NOT_FINITE_RESULT, OUT_OF_BAND = 1, 2, 4, 8
STATE_HEADER = 7
SPEC_HEADER = 9
OUT_HEADER = 5
MEAN_CURRENT_TAU_S = 30.0

_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def check(spec, st, t, v, i):
    """Why the sample `(t, v, i)` cannot be used (a code above), or OK: the values finite, the
    voltage and the current within what the battery can give, the stamp after the last one and
    not further ahead of it than a sensor drop-out can be (a stamp from a wrong clock)."""
    if not (math.isfinite(t) and math.isfinite(v) and math.isfinite(i)):
        return NON_FINITE
    if not (spec[1] <= v <= spec[2]):
        return IMPLAUSIBLE
    if not abs(i) <= spec[6]:
        return IMPLAUSIBLE_CURRENT
    if st[0] != 0.0:
        if t <= st[1]:
            return DUPLICATE if t == st[1] else BACKWARDS
        if t - st[1] > spec[7]:
            return JUMP_AHEAD
    return OK


@numba.njit(**_JIT)
def begin(st, t, i):
    """`(dt, current, mean_current)` of the step to `t`: the current is the mean of the two
    samples bounding it; the moving average of the current is not stored yet."""
    dt = t - st[1]
    current = 0.5 * (i + st[3])
    mean_current = st[4] + (1.0 - math.exp(-dt / MEAN_CURRENT_TAU_S)) * (current - st[4])
    return dt, current, mean_current


@numba.njit(**_JIT)
def finish(spec, st, dt, innovation, innovation_std):
    """`(nis, flags)` after a step: the moving average of the normalized innovation squared,
    and GAP / DIVERGED as they apply (the state is not changed)."""
    flags = 0
    if dt > spec[3]:
        flags |= GAP
    nis = st[5]
    if innovation_std > 0.0:
        nis_k = (innovation / innovation_std) ** 2
        nis = st[5] + (1.0 - math.exp(-dt / spec[4])) * (nis_k - st[5])
        if nis > spec[5]:
            flags |= DIVERGED
    return nis, flags


@numba.njit(**_JIT)
def ordinary(p, spec, st, t, v, i, soc_lo, soc_hi, out):
    """One sample through an EKF or Coulomb counter, committed only when it is ordinary.

    Returns 1 when the sample was used (the state updated and `out` filled), 0 when it needs
    the tracker's Python path (nothing changed): a sample `check` refuses, the first sample, a
    gap, a divergence, a non-finite result, or an SOC outside `[soc_lo, soc_hi)`.
    """
    if st[0] == 0.0 or check(spec, st, t, v, i) != OK:
        return 0
    n = int(spec[8])
    dt, current, mean_current = begin(st, t, i)
    if dt > spec[3]:
        return 0
    x = st[STATE_HEADER:STATE_HEADER + n].copy()
    pm = st[STATE_HEADER + n:STATE_HEADER + n + n * n].copy().reshape(n, n)
    fs = spec[SPEC_HEADER:]
    if spec[0] == 1.0:
        res = np.empty(3)
        filter_kernels.ekf_step(p, fs, x, pm, current, dt, v, i, res)
        v_pred = res[0]
        innovation = res[1]
        innovation_std = math.sqrt(res[2]) if res[2] >= 0.0 else math.nan
    else:
        v_pred = filter_kernels.cc_step(p, fs, x, pm, current, dt, i)
        innovation = v - v_pred
        innovation_std = 0.0
    nis, flags = finish(spec, st, dt, innovation, innovation_std)
    if flags:
        return 0
    soc = kernels.soc(p, x)
    soc_std = filter_kernels.soc_std(p, x, pm)
    for value in (soc_std, v_pred, innovation, innovation_std, mean_current, nis):
        if not math.isfinite(value):
            return 0
    for k in range(n):
        if not math.isfinite(x[k]):
            return 0
        for c in range(n):
            if not math.isfinite(pm[k, c]):
                return 0
    if not (soc_lo <= soc < soc_hi):
        return 0
    st[1] = t
    st[2] = v
    st[3] = i
    st[4] = mean_current
    st[5] = nis
    st[6] += 1.0
    st[STATE_HEADER:STATE_HEADER + n] = x
    st[STATE_HEADER + n:STATE_HEADER + n + n * n] = pm.ravel()
    out[0] = soc
    out[1] = soc_std
    out[2] = v_pred
    out[3] = innovation
    out[4] = innovation_std
    out[OUT_HEADER:OUT_HEADER + n] = x
    out[OUT_HEADER + n:OUT_HEADER + n + n * n] = pm.ravel()
    return 1


_C_SIGNATURE = types.int32(types.CPointer(types.float64), types.intc,
                           types.CPointer(types.float64), types.intc,
                           types.CPointer(types.float64), types.intc,
                           types.float64, types.float64, types.float64, types.float64,
                           types.float64, types.CPointer(types.float64), types.intc)


def _ordinary_c(p_ptr, p_len, spec_ptr, spec_len, st_ptr, st_len, t, v, i, soc_lo, soc_hi,
                out_ptr, out_len):
    """`ordinary` on C arrays (pointer, length): what the C tracker holder and sample loop call."""
    p = numba.carray(p_ptr, (p_len,))
    spec = numba.carray(spec_ptr, (spec_len,))
    st = numba.carray(st_ptr, (st_len,))
    out = numba.carray(out_ptr, (out_len,))
    return ordinary(p, spec, st, t, v, i, soc_lo, soc_hi, out)


@functools.cache
def ordinary_address() -> int:
    """The C address of `ordinary`: `int (*)(const double *p, int, const double *spec, int,
    double *st, int, double t, double v, double i, double soc_lo, double soc_hi, double *out,
    int)`. Compiled (or loaded from the cache) on the first call, not at import."""
    compiled = numba.cfunc(_C_SIGNATURE, cache=True, nopython=True, nogil=True,
                           error_model='numpy')(_ordinary_c)
    return int(compiled.address)
