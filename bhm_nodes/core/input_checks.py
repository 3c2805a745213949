"""Checks of a recording's order, units and current sign, before a tool runs on it.

The tracker refuses a bad sample; these catch what every sample of a recording gets wrong the
same way, which no single sample shows: a file in reverse order, time stamps in milliseconds,
a current in mA or a voltage in mV (judged against the battery's ranges), the voltage and
current columns swapped, and a current whose sign contradicts the voltage. For the sign: under
load the voltage falls when the discharge current rises (the ohmic drop), so the slope of the
voltage steps against the current steps is negative with the discharge positive; a clearly
positive slope, or a charging current while the voltage falls, means the sign is flipped.

`check_samples` judges arrays and returns an `InputProblem` (one line naming the fix) or None;
`check_recording` raises it as an `InputCheckError` (a ValueError), which the tools report with
exit code 2;
`InputWatch` judges a live stream window by window, for the estimator node. See
docs/design.md, Bad input.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

# The highest plausible current, in C (as TrackerConfig.max_c_rate).
MAX_C_RATE = 200.0
# A recording that moves more charge than this many capacities has its time or current wrong.
MAX_CAPACITIES = 3.0
# Voltage and current steps: enough of them, and correlated clearly enough, to judge the sign.
MIN_STEPS = 20
MIN_CORRELATION = 0.3


class InputCheckError(ValueError):
    """A recording whose order, units or current sign is wrong (one line naming the fix)."""


def battery_limits(battery: Any, max_c_rate: float = MAX_C_RATE) -> tuple[float, float, float]:
    """`(lowest, highest plausible voltage V, highest plausible |current| A)` of a `Battery`:
    what its `SocTracker` refuses samples beyond."""
    return (0.5 * battery.v_eod_v, 1.25 * battery.v_max_v, max_c_rate * battery.capacity_ah)


@dataclass(frozen=True)
class InputLimits:
    """What a battery can give: plausible pack voltage (V), its working window (V), the
    highest plausible current (A) and the capacity (Ah). Any of them may be unknown (None)."""

    voltage_range_v: tuple[float, float] | None = None
    window_v: tuple[float, float] | None = None
    max_current_a: float | None = None
    capacity_ah: float | None = None

    @classmethod
    def of_battery(cls, battery: Any, *, max_c_rate: float = MAX_C_RATE) -> InputLimits:
        """The limits of a `Battery` (those of `battery_limits`)."""
        return cls.of_pack(v_eod_v=battery.v_eod_v, v_max_v=battery.v_max_v,
                           capacity_ah=battery.capacity_ah, max_c_rate=max_c_rate)

    @classmethod
    def of_pack(cls, *, v_eod_v: float | None = None, v_max_v: float | None = None,
                capacity_ah: float | None = None,
                max_c_rate: float = MAX_C_RATE) -> InputLimits:
        """The limits of a pack known by its cut-off and full voltage and its capacity."""
        if v_eod_v is None or v_max_v is None:
            return cls(max_current_a=None if capacity_ah is None else max_c_rate * capacity_ah,
                       capacity_ah=capacity_ah)
        pack = _Pack(v_eod_v, v_max_v, math.nan if capacity_ah is None else capacity_ah)
        v_low, v_high, i_max = battery_limits(pack, max_c_rate)
        return cls(voltage_range_v=(v_low, v_high), window_v=(0.95 * v_eod_v, 1.02 * v_max_v),
                   max_current_a=None if capacity_ah is None else i_max,
                   capacity_ah=capacity_ah)


@dataclass(frozen=True)
class _Pack:
    """What `battery_limits` reads of a battery."""

    v_eod_v: float
    v_max_v: float
    capacity_ah: float


@dataclass(frozen=True)
class InputProblem:
    """What is wrong with a whole recording (`kind`) and, in one line, how to fix it."""

    kind: str
    message: str


def check_samples(time_s: ArrayLike, voltage_v: ArrayLike, current_a: ArrayLike,
                  limits: InputLimits = InputLimits(), *, sign_option: str = '--current-sign',
                  current_sign: str | None = 'discharge-positive',
                  sign_fix: str | None = None, max_step_s: float | None = None,
                  sign: bool = True) -> InputProblem | None:
    """The first problem of the samples (time s, voltage V, current A discharge positive), or
    None. `sign_option` and `current_sign` name the option that flips the sign and its value
    now (None: unknown), or `sign_fix` says how to fix the sign in words; `max_step_s`, when
    given, is the longest median step between stamps in seconds; `sign=False` leaves the sign
    out."""
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(voltage_v, dtype=float)
    i = np.asarray(current_a, dtype=float)
    good = np.isfinite(t) & np.isfinite(v) & np.isfinite(i)
    t, v, i = t[good], v[good], i[good]
    if t.size < 3:
        return None
    dt = np.diff(t)
    if np.mean(dt < 0.0) > 0.5:
        return InputProblem('order', (
            f'time stamps run backwards in {np.mean(dt < 0.0):.0%} of the steps: the file is '
            'in reverse order; sort it by time'))
    for problem in (_voltage_problem(v, i, limits), _current_problem(i, limits),
                    _time_problem(t, i, limits, max_step_s),
                    _sign_problem(t, v, i, sign_fix or _sign_fix(sign_option, current_sign))
                    if sign else None):
        if problem is not None:
            return problem
    return None


def check_recording(recording: Any, limits: InputLimits = InputLimits(), *,
                    sign_option: str = '--current-sign',
                    current_sign: str | None = 'discharge-positive') -> None:
    """Raise `InputCheckError` (one line naming the fix) if `check_samples` finds a problem in a
    `Recording` (or anything with `time_s`, `voltage_v`, `current_a`)."""
    problem = check_samples(recording.time_s, recording.voltage_v, recording.current_a, limits,
                            sign_option=sign_option, current_sign=current_sign)
    if problem is not None:
        source = getattr(recording, 'source', '')
        raise InputCheckError(f'{source}: {problem.message}' if source else problem.message)


def _unit_factor(values: np.ndarray, low: float, high: float) -> float | None:
    """The power of 1000 (1e-3 or 1e3) that brings the median of `values` into [low, high]."""
    median = float(np.median(values))
    for factor in (1e-3, 1e3):
        if low <= median * factor <= high:
            return factor
    return None


def _voltage_problem(v: np.ndarray, i: np.ndarray, limits: InputLimits) -> InputProblem | None:
    if limits.voltage_range_v is None or limits.window_v is None:
        return None
    low, high = limits.voltage_range_v
    if np.mean((v >= low) & (v <= high)) >= 0.5:
        return None
    w_low, w_high = limits.window_v
    if np.mean((i >= w_low) & (i <= w_high)) >= 0.9:
        return InputProblem('swapped', (
            'the voltage and current columns look swapped: the current stays within the '
            f"pack's {w_low:.1f}..{w_high:.1f} V, the voltage does not; swap them"))
    factor = _unit_factor(v, low, high)
    median = float(np.median(v))
    if factor is not None:
        unit = 'mV' if factor < 1.0 else 'kV'
        return InputProblem('voltage unit', (
            f'voltage median {median:.6g} V is {1 / factor:g}x the battery\'s {low:.1f}..'
            f'{high:.1f} V: the voltage is in {unit}; convert it to V'))
    return InputProblem('voltage range', (
        f'voltage median {median:.6g} V outside the battery\'s plausible {low:.1f}..{high:.1f} '
        'V: wrong --battery (series cells) or a wrong unit?'))


def _current_problem(i: np.ndarray, limits: InputLimits) -> InputProblem | None:
    if limits.max_current_a is None:
        return None
    high = float(np.percentile(np.abs(i), 90))
    if high <= limits.max_current_a:
        return None
    if high * 1e-3 <= limits.max_current_a:
        return InputProblem('current unit', (
            f'current reaches {high:.6g} A, beyond the battery\'s plausible '
            f'{limits.max_current_a:.0f} A, and 1000x less is a normal load: the current is in '
            'mA; convert it to A'))
    return InputProblem('current range', (
        f'current reaches {high:.6g} A, far beyond the plausible {limits.max_current_a:.0f} A of '
        'the battery: wrong column, unit or --battery?'))


def _time_problem(t: np.ndarray, i: np.ndarray, limits: InputLimits,
                  max_step_s: float | None) -> InputProblem | None:
    dt = np.diff(t)
    if max_step_s is not None:
        step = float(np.median(dt))
        if step > max_step_s:
            return InputProblem('time unit', (
                f'the median step between time stamps is {step:.6g} s, longer than the '
                f'{max_step_s:g} s a gap is: are the stamps in ms?'))
    if limits.capacity_ah is None:
        return None
    charge_ah = np.concatenate(([0.0], np.cumsum(0.5 * (i[1:] + i[:-1]) * dt))) / 3600.0
    moved = float(np.max(charge_ah) - np.min(charge_ah))
    if moved <= MAX_CAPACITIES * limits.capacity_ah:
        return None
    return InputProblem('time unit', (
        f'the recording moves {moved:.6g} Ah through a {limits.capacity_ah:g} Ah battery '
        f'(over {t[-1] - t[0]:.6g} s): the time stamps are in ms or another unit; convert '
        'them to s'))


def _sign_fix(sign_option: str, current_sign: str | None) -> str:
    if current_sign is None:
        return f'flip it with {sign_option}'
    other = 'discharge-negative' if current_sign == 'discharge-positive' else 'discharge-positive'
    return f'use {sign_option} {other}'


def sign_steps(t: np.ndarray, v: np.ndarray, i: np.ndarray) -> np.ndarray:
    """`[sum dv di, sum dv^2, sum di^2, count]` over the current steps of the samples (steps
    above 5 % of the load and below 4 times it, between samples close in time)."""
    dt = np.diff(t)
    dv = np.diff(v)
    di = np.diff(i)
    forward = dt[dt > 0.0]
    if forward.size == 0:
        return np.zeros(4)
    scale = float(np.percentile(np.abs(i), 95))
    steps = ((np.abs(di) > 0.05 * scale) & (np.abs(di) <= 4.0 * scale) & (dt > 0.0)
             & (dt <= 3.0 * float(np.median(forward))))   # not a spike, not across a gap
    sv, si = dv[steps], di[steps]
    return np.array([np.sum(sv * si), np.sum(sv * sv), np.sum(si * si), float(sv.size)])


def sign_verdict(stats: np.ndarray, fix: str) -> tuple[bool, InputProblem | None]:
    """`(judged, problem)` from the sums of `sign_steps`: judged once there are enough steps,
    clearly correlated one way or the other."""
    s_vi, s_vv, s_ii, count = (float(x) for x in stats)
    spread = math.sqrt(s_vv * s_ii)
    if count < MIN_STEPS or not spread > 0.0:
        return False, None
    correlation = s_vi / spread
    if correlation > MIN_CORRELATION:
        return True, InputProblem('current sign', (
            f'wrong current sign: the voltage rises with the discharge current '
            f'({1000.0 * s_vi / s_ii:+.3g} mV/A over {count:.0f} current steps, correlation '
            f'{correlation:+.2f}); {fix}'))
    return correlation < -MIN_CORRELATION, None


def _sign_problem(t: np.ndarray, v: np.ndarray, i: np.ndarray,
                  fix: str) -> InputProblem | None:
    judged, problem = sign_verdict(sign_steps(t, v, i), fix)
    if judged:
        return problem
    # Few steps (a constant-current test): charging while the voltage falls is impossible.
    scale = float(np.percentile(np.abs(i), 95))
    mean_i = float(np.mean(i))
    fall = float(v[0] - v[-1])
    if mean_i < -0.01 * max(scale, 1e-9) and fall > 0.02 * float(np.median(v)):
        return InputProblem('current sign', (
            f'wrong current sign: a mean charging current of {-mean_i:.3g} A while the '
            f'voltage falls by {fall:.3g} V; {fix}'))
    return None


class InputWatch:
    """The checks of `check_samples` over a live stream (the estimator node's).

    `add(t, v, i)` keeps a sample of a contiguous stream (call `restart` when samples were
    missed). When the window holds `window_s` of stamps and at least `min_samples` samples (or
    `max_samples`), it is checked for order, units and steps and emptied, and `add` returns
    True; the current steps of the windows add up until they are enough to judge the sign,
    then again from none (`sign_judged` once the first verdict is in). `problem` says what the
    last judged window or the last verdict on the sign showed (None: nothing wrong); `judged`
    counts the windows.
    """

    def __init__(self, limits: InputLimits, *, sign_fix: str, max_step_s: float,
                 window_s: float = 20.0, min_samples: int = 50,
                 max_samples: int = 20000) -> None:
        self.limits = limits
        self.sign_fix = sign_fix
        self.max_step_s = max_step_s
        self.window_s = window_s
        self.min_samples = min_samples
        self.max_samples = max_samples
        self.problem: InputProblem | None = None
        self.judged = 0
        self.sign_judged = False
        self._sign_problem: InputProblem | None = None
        self._steps = np.zeros(4)
        self._samples: list[tuple[float, float, float]] = []

    def add(self, t_s: float, voltage_v: float, current_a: float) -> bool:
        """Keep one sample; True when this sample completed a window (then judged)."""
        samples = self._samples
        samples.append((t_s, voltage_v, current_a))
        n = len(samples)
        span = abs(samples[-1][0] - samples[0][0])
        if n < self.max_samples and (n < self.min_samples or not span >= self.window_s):
            return False
        t, v, i = np.array(samples).T
        self._samples = []
        self.judged += 1
        problem = check_samples(t, v, i, self.limits, max_step_s=self.max_step_s, sign=False)
        if problem is None:
            self._steps += sign_steps(t, v, i)
            judged, sign_problem = sign_verdict(self._steps, self.sign_fix)
            if judged:   # a verdict on these steps; the next ones are judged afresh
                self.sign_judged = True
                self._sign_problem = sign_problem
                self._steps = np.zeros(4)
        self.problem = problem or self._sign_problem
        return True

    def restart(self) -> None:
        """Drop the window's samples (the stream it saw was not contiguous)."""
        self._samples = []
