"""Segmenting a test record into rests, current steps and pulses; SOC by Coulomb counting.

Conventions: sample `k`'s current is the current held over `(t[k-1], t[k]]` (zero-order hold,
the way cyclers log a step: a sample at the end of each step and one just after the next step
starts). A *segment* is a maximal run of samples with the same kind (rest, discharge, charge)
and no jump of the current level; a *pulse* is a short segment (`max_pulse_s`, at most
`max_pulse_soc` of the capacity) that starts from a rest. Pulses close in SOC, with no SOC step
between them, form one *level* (an HPPC test has a discharge pulse and a charge pulse at each
SOC step). SOC is 1 at the end of each full charge (a long charge ending at the record's top
voltage and followed by a rest) and is counted from there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
SECONDS_PER_HOUR = 3600.0

REST, DISCHARGE, CHARGE = 'rest', 'discharge', 'charge'
CUT_TOL_V = 0.01      # a voltage this close to the cut-off has reached it


class HppcError(ValueError):
    """The test record cannot be analysed as an HPPC test; the message says what was found."""


@dataclass(frozen=True)
class SegmentConfig:
    """Thresholds of the segmentation (currents are absolute values in A).

    `None` thresholds are set from the record: rest below `max(C/100, 6 sigma)` and a level
    jump above `max(C/20, 8 sigma, 10 % of the level)`, with `sigma` the current's noise
    (robust spread of its sample-to-sample differences) and `C` the capacity in Ah.
    """

    rest_current_a: float | None = None
    jump_current_a: float | None = None
    max_pulse_s: float = 60.0
    max_pulse_soc: float = 0.05
    min_rest_before_pulse_s: float = 10.0
    ocv_rest_s: float = 600.0
    level_soc_tol: float = 0.02
    top_voltage_tol_v: float = 0.03

    def __post_init__(self) -> None:
        for name in ('max_pulse_s', 'max_pulse_soc', 'ocv_rest_s', 'level_soc_tol',
                     'top_voltage_tol_v'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                msg = f'{name} must be a positive number, got {value!r}'
                raise ValueError(msg)
        for name in ('rest_current_a', 'jump_current_a'):
            value = getattr(self, name)
            if value is not None and (not np.isfinite(value) or value <= 0):
                msg = f'{name} must be a positive number or None, got {value!r}'
                raise ValueError(msg)


@dataclass(frozen=True)
class Segment:
    """Samples `start .. stop-1` of one kind; the segment spans `t[start-1] .. t[stop-1]`."""

    kind: str
    start: int
    stop: int
    t_start_s: float
    t_end_s: float
    current_a: float       # time-weighted mean, discharge positive
    charge_ah: float       # discharged charge (negative for a charge)

    @property
    def duration_s(self) -> float:
        """Length of the segment in seconds."""
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True)
class Pulse:
    """A pulse: segment `segment` of the record, with the four edge samples of 001 eq 2.2.

    `a` is the last sample before the pulse, `b` its first, `c` its last and `d` the first
    after it; `current_a` is the current at the onset (median of its first samples), `soc` the
    SOC at `a`.
    """

    segment: int
    a: int
    b: int
    c: int
    d: int
    current_a: float
    end_current_a: float
    duration_s: float
    soc: float
    constant_current: bool

    @property
    def kind(self) -> str:
        """`'discharge'` or `'charge'`."""
        return DISCHARGE if self.current_a > 0 else CHARGE


@dataclass(frozen=True)
class CapacityRun:
    """A discharge from a full charge to the cut-off: where it starts and ends, what it gave."""

    start: int
    end: int
    capacity_ah: float
    end_voltage_v: float


def check_samples(t: FloatArray, v: FloatArray, i: FloatArray) -> None:
    """Raise `HppcError` unless the arrays are finite, of one length and time increases."""
    if not (t.shape == v.shape == i.shape) or t.ndim != 1:
        msg = f'time, voltage and current must be 1-D of one length, got {t.shape}, ' \
              f'{v.shape}, {i.shape}'
        raise HppcError(msg)
    if t.size < 10:
        msg = f'the record has {t.size} samples; an HPPC test needs many more'
        raise HppcError(msg)
    for name, arr in (('time', t), ('voltage', v), ('current', i)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            msg = f'{name} is not finite at {bad.size} samples (first at sample {bad[0]})'
            raise HppcError(msg)
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0])
        kind = 'repeats' if steps[k] == 0 else 'goes backwards'
        msg = (f'time is not strictly increasing: it {kind} at sample {k + 1} '
               f'({t[k + 1]:.6f} s after {t[k]:.6f} s; {bad.size} such samples); expected '
               'increasing time stamps')
        raise HppcError(msg)


def noise_std(x: FloatArray) -> float:
    """Robust standard deviation of white noise on a mostly piecewise-constant signal."""
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def thresholds(i: FloatArray, capacity_ah: float, config: SegmentConfig) -> tuple[float, float]:
    """Return `(rest_current_a, jump_current_a)` for a record (see `SegmentConfig`)."""
    sigma = noise_std(i)
    rest = config.rest_current_a or max(0.01 * capacity_ah, 6.0 * sigma)
    jump = config.jump_current_a or max(0.05 * capacity_ah, 8.0 * sigma, 2.0 * rest)
    return rest, jump


def segment_record(t: FloatArray, i: FloatArray, *, rest_current_a: float,
                   jump_current_a: float) -> list[Segment]:
    """Split a record into segments of one kind and current level (see the module docstring)."""
    kind = np.where(i > rest_current_a, 1, np.where(i < -rest_current_a, -1, 0))
    prev = np.abs(np.concatenate([[i[0]], i[:-1]]))
    jump = np.abs(np.diff(i, prepend=i[0])) > np.maximum(
        jump_current_a, 0.1 * np.maximum(np.abs(i), prev))
    changed = np.ones(i.size, dtype=bool)
    changed[1:] = kind[1:] != kind[:-1]
    # The first and the last interval of a step may be partial (the edge falls between
    # samples): a jump there is not a new level.
    partial = changed | np.roll(changed, 1) | np.roll(changed, -1)
    partial[-1] = True
    # A new level must hold for the next two samples; a ramp (a slow or filtered current
    # rising over several samples) does not, and stays one segment.
    level = np.abs(i)
    held = np.zeros(i.size, dtype=bool)
    tol = np.maximum(jump_current_a, 0.1 * level)
    held[:-2] = ((np.abs(i[1:-1] - i[:-2]) <= tol[:-2]) & (np.abs(i[2:] - i[:-2]) <= tol[:-2])
                 & (kind[1:-1] == kind[:-2]) & (kind[2:] == kind[:-2]))
    new = changed | (jump & (kind != 0) & ~partial & held)
    starts = np.flatnonzero(new)
    stops = np.concatenate([starts[1:], [i.size]])
    dt = np.diff(t, prepend=t[0])
    charge = dt * i
    names = {0: REST, 1: DISCHARGE, -1: CHARGE}
    out = []
    for lo, hi in zip(starts, stops):
        t0 = t[lo - 1] if lo > 0 else t[0]
        duration = t[hi - 1] - t0
        q = float(np.sum(charge[lo:hi]))
        mean = q / duration if duration > 0 else float(i[lo])
        out.append(Segment(kind=names[int(kind[lo])], start=int(lo), stop=int(hi),
                           t_start_s=float(t0), t_end_s=float(t[hi - 1]), current_a=mean,
                           charge_ah=q / SECONDS_PER_HOUR))
    return out


def check_current_sign(t: FloatArray, v: FloatArray, i: FloatArray, segments: list[Segment],
                       *, min_steps: int = 3) -> tuple[int, int]:
    """Raise `HppcError` when the voltage rises with the discharge current at most steps.

    At every step of the current from or to a rest, the voltage must move against the current
    (it sags when a discharge starts). Returns `(n_against, n_steps)`.
    """
    against = 0
    total = 0
    for prev, seg in zip(segments[:-1], segments[1:]):
        if REST not in (prev.kind, seg.kind) or prev.kind == seg.kind:
            continue
        k = seg.start
        di = i[k] - i[k - 1]
        dv = v[k] - v[k - 1]
        if dv == 0.0:
            continue
        total += 1
        against += int(dv * di < 0)
    if total >= min_steps and against < 0.2 * total:
        with_sign = total - against
        msg = (f'wrong current sign: at {with_sign} of {total} steps from or to rest the voltage '
               'rises when the discharge current rises (discharges appear as charges); expected '
               'the voltage to sag under discharge. Pass the other --current-sign')
        raise HppcError(msg)
    return against, total


def find_pulses(t: FloatArray, i: FloatArray, segments: list[Segment], soc: FloatArray,
                capacity_ah: float, config: SegmentConfig) -> list[Pulse]:
    """Return the pulses of the record, in time order (see the module docstring)."""
    pulses = []
    for n, seg in enumerate(segments):
        if seg.kind == REST or n == 0 or seg.stop >= t.size:
            continue
        before = segments[n - 1]
        if before.kind != REST or before.duration_s < config.min_rest_before_pulse_s:
            continue
        if seg.duration_s > config.max_pulse_s or \
                abs(seg.charge_ah) > config.max_pulse_soc * capacity_ah:
            continue
        if seg.stop - seg.start < 2:
            continue
        # The first interval may straddle the edge: take the onset current from the next ones.
        head = i[seg.start:min(seg.start + 4, seg.stop)]
        onset = float(np.median(head[1:] if head.size > 2 else head))
        end = float(np.median(i[max(seg.start, seg.stop - 3):seg.stop]))
        body = i[seg.start + 1:seg.stop] if seg.stop - seg.start > 2 else i[seg.start:seg.stop]
        constant = bool(np.ptp(body) <= 0.05 * abs(onset) + 1e-12)
        pulses.append(Pulse(segment=n, a=seg.start - 1, b=seg.start, c=seg.stop - 1,
                            d=seg.stop, current_a=onset, end_current_a=end,
                            duration_s=seg.duration_s, soc=float(soc[seg.start - 1]),
                            constant_current=constant))
    return pulses


def group_levels(pulses: list[Pulse], segments: list[Segment],
                 config: SegmentConfig) -> list[list[Pulse]]:
    """Group pulses into SOC levels: consecutive pulses close in SOC with no step between."""
    pulse_segments = {p.segment for p in pulses}
    levels: list[list[Pulse]] = []
    for p in pulses:
        if levels:
            last = levels[-1][-1]
            between = segments[last.segment + 1:p.segment]
            stepped = any(s.kind != REST and n not in pulse_segments
                          for n, s in enumerate(between, start=last.segment + 1))
            if not stepped and abs(p.soc - levels[-1][0].soc) <= config.level_soc_tol:
                levels[-1].append(p)
                continue
        levels.append([p])
    return levels


def discharged_ah(t: FloatArray, i: FloatArray) -> FloatArray:
    """Cumulative discharged charge in Ah (zero-order hold: `i[k]` over `(t[k-1], t[k]]`)."""
    return np.concatenate([[0.0], np.cumsum(np.diff(t) * i[1:])]) / SECONDS_PER_HOUR


def full_charges(v: FloatArray, segments: list[Segment], config: SegmentConfig) -> list[int]:
    """Sample indices where the cell is full: the first sample of a rest after a full charge.

    A full charge is a charge segment longer than a pulse that ends within
    `top_voltage_tol_v` of the highest voltage any such segment reaches. When the record holds
    no such charge but starts with a rest at the highest rest voltage of the record, its first
    sample is taken as full (reported by the caller).
    """
    long_charges = [s for s in segments if s.kind == CHARGE and s.duration_s > config.max_pulse_s]
    events = []
    if long_charges:
        top = max(float(v[s.start:s.stop].max()) for s in long_charges)
        for n, seg in enumerate(segments):
            if seg.kind != REST or n == 0:
                continue
            # The non-rest run before this rest must end a long charge near the top voltage.
            m = n - 1
            while m >= 0 and segments[m].kind != REST:
                m -= 1
            run = segments[m + 1:n]
            if any(s in long_charges and v[s.stop - 1] >= top - config.top_voltage_tol_v
                   for s in run):
                events.append(seg.start)
    return events


def rest_end_voltages(v: FloatArray, segments: list[Segment]) -> FloatArray:
    """Voltage at the end of every rest segment."""
    return np.array([v[s.stop - 1] for s in segments if s.kind == REST])


def soc_trace(t: FloatArray, i: FloatArray, full: list[int], capacity_ah: float,
              initial_soc: float | None) -> FloatArray:
    """SOC at every sample: 1 at each full charge, Coulomb-counted between (and before)."""
    q = discharged_ah(t, i)
    if not full:
        soc0 = 1.0 if initial_soc is None else initial_soc
        return soc0 - q / capacity_ah
    soc = np.empty_like(q)
    bounds = [0] + full[1:] + [q.size]
    for n, k in enumerate(full):
        lo, hi = bounds[n], bounds[n + 1]
        soc[lo:hi] = 1.0 - (q[lo:hi] - q[k]) / capacity_ah
    return soc


def _reaches_cut_off(t: FloatArray, v: FloatArray, seg: Segment, segments: list[Segment],
                     nominal_ah: float, v_eod: float | None, config: SegmentConfig) -> bool:
    """Whether a discharge segment ended at the cut-off voltage (see `capacity_runs`)."""
    end_v = float(v[seg.stop - 1])
    if v_eod is not None:
        return end_v <= v_eod + CUT_TOL_V
    if end_v <= float(v.min()) + CUT_TOL_V:
        return True  # a cycler stops every step at the cut-off: it is the record's minimum
    if seg.charge_ah >= 0.5 * nominal_ah:
        return True  # a capacity test: nobody stops one half way
    similar = [s.duration_s for s in segments
               if s is not seg and s.kind == DISCHARGE and s.duration_s > config.max_pulse_s
               and abs(s.current_a - seg.current_a) <= 0.1 * abs(seg.current_a)]
    if similar and seg.duration_s < 0.9 * float(np.median(similar)):
        return True  # stopped early by the voltage limit
    n = seg.stop - seg.start
    if n >= 6:
        rate = np.abs(np.diff(v[seg.start:seg.stop]) / np.diff(t[seg.start:seg.stop]))
        if rate[-2:].mean() >= 3.0 * float(np.median(rate)):
            return True  # running into the knee of the discharge curve
    return False


def capacity_runs(t: FloatArray, v: FloatArray, i: FloatArray, full: list[int],
                  segments: list[Segment], nominal_ah: float, config: SegmentConfig, *,
                  v_eod: float | None = None) -> list[CapacityRun]:
    """Discharges from a full charge that end at the cut-off: the charge they delivered.

    A run goes from a full charge to the next one (or the end of the record); it ends at its
    deepest point (most charge delivered), which counts as the cut-off when the discharge
    segment ending there reached `v_eod` (when given) or, without it, when that segment ends at
    the record's lowest voltage (a cycler stops every step at the cut-off), is a capacity test
    (at least half the nominal capacity in one go), was cut short (shorter than 0.9 x the
    median of the other steps at the same current) or ran into the knee (the voltage falling at
    least 3x faster at its end than its median rate).
    """
    q = discharged_ah(t, i)
    runs = []
    ends = full[1:] + [t.size]
    for k, stop in zip(full, ends):
        # Deepest at the end of a discharge (noise on a rest's current must not count).
        inside = [s for s in segments if s.kind == DISCHARGE and k < s.stop <= stop]
        if not inside:
            continue
        seg = max(inside, key=lambda s: q[s.stop - 1])
        deepest = seg.stop - 1
        if _reaches_cut_off(t, v, seg, segments, nominal_ah, v_eod, config):
            runs.append(CapacityRun(start=k, end=deepest, capacity_ah=float(q[deepest] - q[k]),
                                    end_voltage_v=float(v[deepest])))
    return runs
