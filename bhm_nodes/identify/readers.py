"""Reading HPPC and OCV test files: the recording formats (docs/formats.md) and Arbin/BTC cycler exports.

`read_test_file` accepts what `bhm_nodes.recordings.recording.read_recording` reads (a CSV with `time_s, voltage_v,
current_a`, a rosbag2 with `BatteryState`, a PX4 ULog or an ArduPilot DataFlash log, see
`bhm_nodes.recordings`) and the Arbin time-series export used by the Oxford Brookes Battery Testing
Consortium (`*_Wb_1.CSV`: `Test_Time(s)`, `Current(A)` negative when discharging, `Voltage(V)`,
cumulative `Charge_Capacity(Ah)` and `Discharge_Capacity(Ah)`, `Step_Index`,
`Aux_Temperature_1(C)`). The format is detected from the header (flight logs: from their first
bytes). Every reader returns a `Recording` with the core's sign: current positive when discharging.

Two properties of Arbin exports are handled here, because they matter for pulse analysis:

- The logged `Current(A)` of the high-current steps is a low-pass filtered reading (a
  first-order lag of 1.12 s on the BTC files): a 10 s 3C pulse shows up as a current that
  needs 3-5 s to reach its set-point, while the voltage and the Ah counters respond at once
  (the first sample, 0.29 s in, already sags by the full `R0 * I`). The lag is read off the
  logged rise of those steps, confirmed by the counters (they hold the charge the reading
  misses) and the logged current of those steps is inverted through it (`rebuild_current`).
  Without counters the logged current is used as is.
- Samples logged a few ms apart at step boundaries are dropped, and the Ah counters, which
  reset at some step boundaries, are only used where their increments agree with the current.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.recordings.recording import (CHUNK_ROWS, CURRENT_SIGNS, DEFAULT_TOPIC, Recording,
                                            RecordingError, read_recording)
from bhm_nodes.recordings.flight_logs import LOG_FORMATS, detect_log_format, read_flight_log

FloatArray = NDArray[np.float64]

FORMATS = ('auto', 'csv', 'bag', 'arbin', *LOG_FORMATS)
ARBIN_REQUIRED = ('Test_Time(s)', 'Current(A)', 'Voltage(V)')
ARBIN_OPTIONAL = ('Step_Index', 'Charge_Capacity(Ah)', 'Discharge_Capacity(Ah)',
                  'Aux_Temperature_1(C)')
# Arbin logs a step's last sample and the next step's first one a few ms apart.
ARBIN_MIN_DT_S = 0.01
SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class CurrentLag:
    """The first-order lag found between an Arbin file's logged current and its Ah counters."""

    tau_s: float           # time constant of the lag (0 when none was found or corrected)
    n_steps: int           # how many steps from rest it was measured on
    corrected: bool        # whether the logged current was inverted through the lag
    counter_mismatch: float  # max relative error of the counters vs the rebuilt current, per step


def detect_format(path: str | Path) -> str:
    """Return `'bag'`, `'arbin'`, `'csv'`, `'ulog'` or `'dataflash'` for a file.

    Flight logs are recognised from their first bytes, bags from their suffix, the CSV kinds
    from the header row.
    """
    file = Path(path)
    if file.is_dir() or file.suffix in ('.mcap', '.db3'):
        return 'bag'
    log = detect_log_format(file)
    if log is not None:
        return log
    try:
        with file.open(newline='', encoding='utf-8-sig') as handle:
            header = [h.strip() for h in next(csv.reader(handle), [])]
    except (OSError, UnicodeDecodeError) as err:
        msg = f'cannot read {str(file)!r}: {err}'
        raise RecordingError(msg) from err
    if all(col in header for col in ARBIN_REQUIRED):
        return 'arbin'
    return 'csv'


def read_test_file(path: str | Path, *, file_format: str = 'auto',
                   current_sign: str | None = None, topic: str = DEFAULT_TOPIC,
                   instance: int = 0) -> Recording:
    """Read a test record in any supported format; current positive when discharging.

    Parameters
    ----------
    path
        A CSV recording, a rosbag2 (directory, `.mcap` or `.db3`), an Arbin CSV export, a PX4 ULog
        or an ArduPilot DataFlash log.
    file_format
        One of `FORMATS`; `'auto'` detects it from the suffix and the header.
    current_sign
        Sign convention of the file's current. `None` takes the format's own: discharge-positive
        for CSV recordings, discharge-negative for Arbin exports. Ignored for bags
        (`BatteryState` is discharge-negative by definition) and flight logs (discharge
        positive).
    topic
        `BatteryState` topic of a bag.
    instance
        Battery instance in a flight log (0 = the first); a CSV or a bag has only instance 0.
    """
    if file_format not in FORMATS:
        msg = f'file format must be one of {FORMATS}, got {file_format!r}'
        raise RecordingError(msg)
    if current_sign is not None and current_sign not in CURRENT_SIGNS:
        msg = f'current sign must be one of {CURRENT_SIGNS}, got {current_sign!r}'
        raise RecordingError(msg)
    file = Path(path)
    if not file.exists():
        msg = f'test file {str(file)!r} does not exist'
        raise RecordingError(msg)
    kind = detect_format(file) if file_format == 'auto' else file_format
    if kind in LOG_FORMATS:
        return read_flight_log(file, instance=instance, kind=kind)
    if kind == 'arbin':
        if instance != 0:
            msg = f'{file}: an Arbin export holds one cell (instance 0), not instance {instance}'
            raise RecordingError(msg)
        return read_arbin(file, current_sign=current_sign or 'discharge-negative')
    return read_recording(file, topic=topic, current_sign=current_sign or 'discharge-positive',
                          instance=instance)


def _columns(reader: Iterator[list[str]], header: list[str], names: list[str],
             required: set[str], path: Path, *, chunk_rows: int = CHUNK_ROWS
             ) -> dict[str, FloatArray]:
    """The numeric columns `names` of the rows of `reader`, parsed as they are read (blocks of
    `chunk_rows`: never the text of the whole file in memory). An empty cell is NaN, or an
    error with its line in a `required` column; blank rows are skipped."""
    index = [(name, header.index(name)) for name in names]
    blocks: list[FloatArray] = []
    block = np.empty((chunk_rows, len(names)))
    n = 0
    for line_no, row in enumerate(reader, start=2):
        if not row or not any(c.strip() for c in row):
            continue
        for j, (name, col) in enumerate(index):
            cell = row[col].strip() if col < len(row) else ''
            if not cell:
                if name in required:
                    msg = f'{path}:{line_no}: column {name} is empty'
                    raise RecordingError(msg)
                block[n, j] = np.nan
                continue
            try:
                block[n, j] = float(cell)
            except ValueError as err:
                msg = f'{path}:{line_no}: column {name} is not a number: {cell!r}'
                raise RecordingError(msg) from err
        n += 1
        if n == chunk_rows:
            blocks.append(block)
            block = np.empty((chunk_rows, len(names)))
            n = 0
    blocks.append(block[:n])
    data = np.concatenate(blocks)
    return {name: data[:, j].copy() for j, name in enumerate(names)}


def read_arbin(path: str | Path, *, current_sign: str = 'discharge-negative',
               fix_current_lag: bool = True) -> Recording:
    """Read an Arbin time-series CSV export (BTC `*_Wb_1.CSV`); see the module docstring.

    `fix_current_lag=False` keeps the logged current as it is (to measure what the lag
    correction buys).
    """
    file = Path(path)
    try:
        with file.open(newline='', encoding='utf-8-sig') as handle:
            reader = csv.reader(handle)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in ARBIN_REQUIRED if c not in header]
            if missing:
                msg = (f'{file}: not an Arbin export, missing column(s) {", ".join(missing)} '
                       f'(needs {", ".join(ARBIN_REQUIRED)})')
                raise RecordingError(msg)
            names = list(ARBIN_REQUIRED) + [c for c in ARBIN_OPTIONAL if c in header]
            cols = _columns(reader, header, names, set(ARBIN_REQUIRED), file)
    except (OSError, UnicodeDecodeError) as err:
        msg = f'cannot read Arbin CSV {str(file)!r}: {err}'
        raise RecordingError(msg) from err
    if not cols['Test_Time(s)'].size:
        msg = f'{file}: no data rows after the header'
        raise RecordingError(msg)
    t = cols['Test_Time(s)']
    sign = -1.0 if current_sign == 'discharge-negative' else 1.0
    logged = sign * cols['Current(A)']
    warnings: list[str] = []
    # Near-duplicate samples at step boundaries carry no information and break differences.
    keep = np.ones(t.size, dtype=bool)
    keep[1:] = np.diff(t) >= ARBIN_MIN_DT_S
    backwards = np.flatnonzero(np.diff(t) < 0)
    if backwards.size:
        keep[:] = True  # leave the ordering error to the analysis, which reports the row
    dropped = int(t.size - keep.sum())
    if dropped:
        warnings.append(f'dropped {dropped} samples logged < {ARBIN_MIN_DT_S * 1e3:.0f} ms '
                        'after the previous one (Arbin step boundaries)')
    t = t[keep]
    logged = logged[keep]
    voltage = cols['Voltage(V)'][keep]
    temperature = cols.get('Aux_Temperature_1(C)')
    current = logged
    have_counters = all(k in cols for k in ('Charge_Capacity(Ah)', 'Discharge_Capacity(Ah)'))
    if fix_current_lag and have_counters and 'Step_Index' in cols and not backwards.size:
        net = (cols['Discharge_Capacity(Ah)'] - cols['Charge_Capacity(Ah)'])[keep]
        if current_sign == 'discharge-positive':
            net = -net
        current, lag = rebuild_current(t, logged, cols['Step_Index'][keep], net)
        if lag.corrected:
            warnings.append(
                f'logged current lags the Ah counters by a first-order filter, tau = '
                f'{lag.tau_s:.2f} s on {lag.n_steps} steps from rest; inverted through it there '
                f'(the rebuilt current matches the counters within '
                f'{100 * lag.counter_mismatch:.1f} % per step)')
    return Recording(time_s=t, voltage_v=voltage, current_a=current,
                     temperature_c=None if temperature is None else temperature[keep],
                     source=str(file), warnings=warnings)


def counter_current(t: FloatArray, logged: FloatArray, net_ah: FloatArray) -> FloatArray:
    """Return the mean current over each interval from a discharged-Ah counter.

    `out[k]` is the current over `(t[k-1], t[k]]` (`out[0]` is `logged[0]`). An increment that
    differs from the logged current's by more than 0.01 Ah and three times what the logged
    current could deliver (a counter reset) is replaced by the logged current.
    """
    dt = np.diff(t)
    dq = np.diff(net_ah) * SECONDS_PER_HOUR
    out = np.empty_like(logged)
    out[0] = logged[0]
    with np.errstate(divide='ignore', invalid='ignore'):
        mean = dq / dt
    peak = np.maximum(np.abs(logged[1:]), np.abs(logged[:-1]))
    bound = np.maximum(0.01 * SECONDS_PER_HOUR, 3.0 * peak * dt)
    bad = ~np.isfinite(mean) | (np.abs(dq - logged[1:] * dt) > bound)
    out[1:] = np.where(bad, logged[1:], mean)
    return out


def _rise_time_constant(t: FloatArray, y: FloatArray) -> float:
    """Time constant of a first-order rise `y = y_end (1 - exp(-(t - t0)/tau))`, NaN if none."""
    level = float(np.mean(y[-4:]))
    frac = y / level
    use = (frac > 0.1) & (frac < 0.9)
    if use.sum() < 3:
        return float('nan')
    slope = np.polyfit(t[use], np.log(1.0 - frac[use]), 1)[0]
    return -1.0 / slope if slope < 0 else float('nan')


def _step_end(step: FloatArray, k: int) -> int:
    """Index of the last sample of the step that holds sample `k`."""
    other = np.flatnonzero(step[k:] != step[k])
    return k + (int(other[0]) if other.size else step.size - k) - 1


def rebuild_current(t: FloatArray, logged: FloatArray, step: FloatArray,
                    net_ah: FloatArray) -> tuple[FloatArray, CurrentLag]:
    """Invert the first-order lag of a logged current, checked against the Ah counters.

    A step that starts from rest (logged current exactly 0 before it, as Arbin logs rests) and
    is finely sampled (<= 0.5 s) is *lagging* when its logged current rises over several samples
    instead of jumping. The lag is read off the lagging steps that settle to a constant current:
    `ln(1 - y/y_end)` is linear in time with slope `-1/tau`. It is accepted only when the
    counters confirm it (they hold at least half of the `y_end * tau` the reading misses). With
    `tau` the median over those steps, the current of each lagging step is recovered from the
    ZOH lag `y_k = a y_(k-1) + (1 - a) u_k`, `a = exp(-dt/tau)`, and the first interval gets the
    second's current (the step starts just after the last rest sample). Other steps are left as
    logged (on the BTC files the small charge pulses are not lagged, the 3C and 6C discharges
    are).

    Returns
    -------
    current, lag
        The rebuilt current (same sign as `logged`) and what was found.
    """
    dt = np.diff(t)
    q_counter = np.concatenate([[0.0], np.cumsum(dt * counter_current(
        t, logged, net_ah)[1:])])
    q_logged = np.concatenate([[0.0], np.cumsum(dt * logged[1:])])
    starts = np.flatnonzero((logged[:-1] == 0.0) & (logged[1:] != 0.0)) + 1
    lagging: list[tuple[int, int]] = []
    taus = []
    confirmed = 0
    for k in starts:
        end = _step_end(step, k)
        if end - k < 12 or np.median(dt[k - 1:k + 8]) > 0.5:
            continue
        y = np.abs(logged[k:end + 1])
        if not (y[0] < 0.6 * y[:12].max() and y[0] < y[1] < y[2] < y[3]):
            continue
        lagging.append((k, end))
        level = float(np.mean(y[-4:]))
        if level < 0.1 or np.ptp(y[-4:]) > 0.01 * level:
            continue  # not settled (e.g. a CV step): the lag cannot be read off it
        tau = _rise_time_constant(t[k:end + 1], y)
        if not np.isfinite(tau):
            continue
        taus.append(tau)
        missed = abs((q_counter[end + 1 if end + 1 < t.size else end] - q_counter[k - 1])
                     - (q_logged[end] - q_logged[k - 1]))
        confirmed += int(missed / level > 0.5 * tau)
    none = CurrentLag(tau_s=0.0, n_steps=len(taus), corrected=False, counter_mismatch=0.0)
    if len(taus) < 3 or confirmed < 0.5 * len(taus):
        return logged, none
    tau = float(np.median(taus))
    if not 0.05 <= tau <= 30.0 or np.std(taus) > 0.3 * tau:
        return logged, none
    rebuilt = np.array(logged, dtype=float, copy=True)
    mismatch = 0.0
    for k, end in lagging:
        a = np.exp(-dt[k - 1:end] / tau)
        rebuilt[k:end + 1] = (logged[k:end + 1] - a * logged[k - 1:end]) / (1.0 - a)
        # The step starts a few tens of ms after the last rest sample, so the first interval's
        # mean is below the step's current; the voltage at its end is already under the full
        # current, which the zero-order hold needs (costs < 1 % of the step's charge).
        rebuilt[k] = rebuilt[k + 1]
        # The counters are read slightly after the time stamps: compare through the next sample.
        nxt = min(end + 1, t.size - 1)
        ref = q_counter[nxt] - q_counter[k - 1]
        got = float(np.sum(dt[k - 1:nxt] * rebuilt[k:nxt + 1]))
        if abs(ref) > 10.0:  # A s; tiny steps say nothing
            mismatch = max(mismatch, abs(got - ref) / abs(ref))
    return rebuilt, CurrentLag(tau_s=tau, n_steps=len(lagging), corrected=True,
                               counter_mismatch=mismatch)
