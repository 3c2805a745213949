"""The one simulation loop to the cut-off, compiled: each state row under a piecewise load.

`run_to_eod` advances every row of states through the legs of a load plan (current or power
legs, each leg's load scaled by the row's multiplier) until its end of discharge: the first
time the terminal voltage reaches `v_eod_v` or the SOC reaches `soc_floor`, whichever comes
first. The crossing is interpolated linearly inside the step; a voltage jump at a leg change or
at a re-solved power current ends the row at the step's end. A power leg is solved for the
current at every step (`kernels.power_current`); a power the battery cannot deliver is an EOD
by voltage. A row that reaches neither bound within the horizon gets `inf`: the one way 'not
reached' is said in the core. See docs/equations.md, EOD simulation.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from bhm_nodes.models import kernels

CODE_NONE, CODE_VOLTAGE, CODE_SOC = 0, 1, 2

# Adaptive steps (with `max_dt_s > dt_s`): a step is at most this fraction of the time the row
# would take to reach EOD at its present rate, and moves the voltage by at most `ADAPTIVE_DV_V`;
# at a leg change the step falls back to `dt_s` (the RC transients).
ADAPTIVE_FRACTION = 0.2
ADAPTIVE_DV_V = 0.05

_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def _fraction(m0, m1):
    """Where in a step a margin going from `m0` to `m1` crosses zero: in [0, 1], or inf."""
    if not m1 <= 0.0:
        return math.inf
    f = m0 / (m0 - m1)
    if not math.isfinite(f):
        return math.inf
    return min(max(f, 0.0), 1.0)


@numba.njit(**_JIT)
def _current(p, x, power, load):
    """`(i, e, r)`: the current of a power or current load at state `x`, and the source."""
    e, r = kernels.source(p, x)
    if power:
        return kernels.power_current(e, r, load), e, r
    return load, e, r


@numba.njit(**_JIT)
def _margin(e, r, i, v_eod_v):
    if i != i:
        return -math.inf
    return e - r * i - v_eod_v


@numba.njit(**_JIT)
def run_to_eod(p, x0, ends, values, is_power, n_legs, repeat, mult, v_eod_v, soc_floor, dt_s,
               horizon_s, max_dt_s, time_to_eod, code):
    """Simulate every row of `x0` (`(m, n)`) to EOD; fill `time_to_eod` (s) and `code`.

    Legs: `ends[j]` (s from the plan's start; the last is inf with `repeat`), `values[j]` (W
    or A, discharge positive) and `is_power[j]`; after the last leg, `repeat` holds the last
    leg, else the battery rests. `mult[k, c]` scales leg `c` of row `k` (the last column for
    the later legs). Returns the most steps any row took.
    """
    m, n = x0.shape
    last_col = mult.shape[1] - 1
    adaptive = max_dt_s > dt_s
    x = np.empty(n)
    most = 0
    for k in range(m):
        x[:] = x0[k]
        time_to_eod[k] = math.inf
        code[k] = CODE_NONE
        j = 0
        end_j = math.inf if (n_legs == 1 and repeat) else ends[0]
        power = is_power[0] if n_legs > 0 else False
        load = values[0] * mult[k, 0] if n_legs > 0 else 0.0
        i, e, r = _current(p, x, power, load)
        dv = _margin(e, r, i, v_eod_v)
        ds = kernels.soc(p, x) - soc_floor
        if dv <= 0.0 or ds <= 0.0:
            time_to_eod[k] = 0.0
            code[k] = CODE_VOLTAGE if dv <= 0.0 else CODE_SOC
            continue
        t = 0.0
        steps = 0
        h_next = dt_s
        while t < horizon_s:
            h = min(h_next, end_j - t, horizon_s - t)
            t1 = end_j if h == end_j - t else t + h
            kernels.step(p, x, i, h, x)
            steps += 1
            e, r = kernels.source(p, x)
            ds1 = kernels.soc(p, x) - soc_floor
            dv_cont = e - r * i - v_eod_v
            changed = False
            while t1 >= end_j - 1e-9 * max(1.0, abs(end_j)):
                t1 = end_j
                j += 1
                if j >= n_legs or (repeat and j == n_legs - 1):
                    end_j = math.inf
                else:
                    end_j = ends[j]
                changed = True
            if changed:
                if j >= n_legs:
                    power = False
                    load = 0.0
                else:
                    power = is_power[j]
                    load = values[j] * mult[k, min(j, last_col)]
            i1 = load
            if power:
                i1 = kernels.power_current(e, r, load)
            dv1 = _margin(e, r, i1, v_eod_v) if (power or changed) else dv_cont
            in_step = dv_cont <= 0.0 or ds1 <= 0.0
            if in_step or dv1 <= 0.0:
                if in_step:
                    fv = _fraction(dv, dv_cont)
                    fs = _fraction(ds, ds1)
                    time_to_eod[k] = t + min(fv, fs) * (t1 - t)
                    code[k] = CODE_SOC if fs < fv else CODE_VOLTAGE
                else:
                    time_to_eod[k] = t1
                    code[k] = CODE_VOLTAGE
                break
            if adaptive:
                if changed:
                    h_next = dt_s
                else:
                    span = t1 - t
                    rate_v = max((dv - dv_cont) / span, 1e-12)
                    rate_s = max((ds - ds1) / span, 1e-15)
                    t_cross = min(dv1 / rate_v, ds1 / rate_s)
                    h_next = min(max(min(ADAPTIVE_FRACTION * t_cross, ADAPTIVE_DV_V / rate_v),
                                     dt_s), max_dt_s)
            i, dv, ds = i1, dv1, ds1
            t = t1
        most = max(most, steps)
    return most
