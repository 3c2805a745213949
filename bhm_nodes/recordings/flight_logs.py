"""Autopilot flight logs as recordings: PX4 ULog (`.ulg`) and ArduPilot DataFlash (`.bin`).

Both readers return the project's `Recording` with the conventions of bags and CSV files: time
in seconds on the autopilot's own clock (its boot time, kept as logged, as bag stamps are),
voltage in V, current in A **positive when discharging**, temperature in degC (NaN unknown).

- PX4 ULog, read with pyulog: the `battery_status` topic, instance (`multi_id`) `instance`.
  `timestamp` (us since boot), `voltage_v` (`voltage_filtered_v` only in a log without it),
  `current_a` (discharge positive; PX4 writes -1 when there is no current sensor), `temperature`
  (NaN unknown). A sample with `connected` false or a voltage of 0 (PX4: unknown) is skipped.
- ArduPilot DataFlash, read with pymavlink's `DFReader`: `BAT` messages with `Inst` (or
  `Instance`, ArduPilot 4.0) equal to `instance`; logs older than 4.0 have one message per
  battery, `BAT` (instance 0) and `BAT2` (instance 1). `TimeUS`, `Volt`, `Curr` (discharge
  positive, NaN without a current sensor), `Temp` (degC; 0 in every sample means no sensor).
  `VoltR` (ArduPilot's own resting-voltage estimate) is not used: the estimators model the sag.

A sample whose current is unknown is skipped, and the `Recording`'s warnings say how many; a log
in which it is unknown throughout is an error (no SOC can be estimated from voltage alone by a
current-driven model). The autopilot's own charge counter (`discharged_mah`, `CurrTot`) is
compared with the integral of the logged current: a warning tells when they differ by more than
`COUNTER_TOLERANCE`, as when the log misses samples or is sampled too slowly for the load.

The format is detected from the first bytes (`detect_log_format`), the suffix only serves to
say what a file claims to be when its bytes say otherwise. Every failure is a `RecordingError`
with one line that names the file.
"""
from __future__ import annotations

import contextlib
import io
import math
import mmap
import os
import struct
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.recordings.recording import Recording, RecordingError

FloatArray = NDArray[np.float64]

ULOG_MAGIC = b'ULog\x01\x12\x35'
DATAFLASH_MAGIC = b'\xa3\x95'
LOG_FORMATS = ('ulog', 'dataflash')
LOG_SUFFIXES = {'.ulg': 'ulog', '.bin': 'dataflash'}
ULOG_TOPIC = 'battery_status'
PX4_UNKNOWN_CURRENT_A = -1.0
# Relative disagreement between the autopilot's charge counter and the integrated current above
# which a warning is given (ArduPilot's CurrTot agrees within 0.3 % on the Tarot T18 flights).
COUNTER_TOLERANCE = 0.03
# Below this much charge (mAh) a counter comparison says nothing.
COUNTER_MIN_MAH = 50.0
_NAMES = {'ulog': 'a PX4 ULog', 'dataflash': 'an ArduPilot DataFlash log'}
_MAGIC = {'ulog': ULOG_MAGIC, 'dataflash': DATAFLASH_MAGIC}


def _head(path: Path, n: int = 16) -> bytes:
    try:
        with path.open('rb') as handle:
            return handle.read(n)
    except OSError as err:
        msg = f'cannot read {str(path)!r}: {err}'
        raise RecordingError(msg) from err


def detect_log_format(path: str | Path) -> str | None:
    """Return `'ulog'`, `'dataflash'` or None (not a flight log) from a file's first bytes.

    A file named `.ulg` or `.bin` whose bytes are not those of its format raises
    `RecordingError` instead of being read as something else.
    """
    file = Path(path)
    if file.is_dir():
        return None
    head = _head(file)
    for kind in LOG_FORMATS:
        if head.startswith(_MAGIC[kind]):
            return kind
    claimed = LOG_SUFFIXES.get(file.suffix.lower())
    if claimed is not None:
        msg = (f'{file}: not {_NAMES[claimed]}: '
               + (f'it starts with {head[:8]!r}' if head else 'the file is empty')
               + f', {_NAMES[claimed]} starts with {_MAGIC[claimed]!r}')
        raise RecordingError(msg)
    return None


def read_flight_log(path: str | Path, *, instance: int = 0,
                    kind: str | None = None) -> Recording:
    """Read battery `instance` of a PX4 ULog or an ArduPilot DataFlash log into a `Recording`.

    Parameters
    ----------
    path
        The log file.
    instance
        Which battery (0 = the first): the `battery_status` multi-instance of a ULog, the `Inst`
        of a DataFlash `BAT` message (`BAT` / `BAT2` in logs older than ArduPilot 4.0).
    kind
        `'ulog'` or `'dataflash'`; None detects it from the file's first bytes. A given kind is
        checked against those bytes.
    """
    file = Path(path)
    if not file.is_file():
        msg = f'flight log {str(file)!r} does not exist or is not a file'
        raise RecordingError(msg)
    _check_instance(instance)
    if kind is not None and kind not in LOG_FORMATS:
        msg = f'log format must be one of {LOG_FORMATS}, got {kind!r}'
        raise RecordingError(msg)
    detected = detect_log_format(file)
    if detected is None or (kind is not None and kind != detected):
        what = _NAMES[kind] if kind is not None else 'a PX4 ULog or ArduPilot DataFlash log'
        msg = f'{file}: not {what} (its first bytes are {_head(file, 8)!r})'
        raise RecordingError(msg)
    if detected == 'ulog':
        return read_ulog(file, instance=instance)
    return read_dataflash(file, instance=instance)


def _check_instance(instance: int) -> None:
    if isinstance(instance, bool) or not isinstance(instance, (int, np.integer)) or instance < 0:
        msg = f'battery instance must be an integer >= 0, got {instance!r}'
        raise RecordingError(msg)


@contextlib.contextmanager
def _captured_output(*, descriptors: bool = False) -> Iterator[io.StringIO]:
    """Collect what pyulog and pymavlink print (they report damage with print).

    `descriptors` also catches what compiled code writes to file descriptors 1 and 2
    (pymavlink's C indexer reports bad headers with `fprintf(stderr)`); it is read into the
    buffer at the end. Only for single-threaded stretches: another thread's output would land
    in the buffer too.
    """
    buffer = io.StringIO()
    if not descriptors:
        with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
            yield buffer
        return
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as sink:
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
                yield buffer
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in zip((1, 2), saved):
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            buffer.write(sink.read().decode('utf-8', errors='replace'))


def _reader_notes(reader: str, buffer: io.StringIO) -> list[str]:
    lines = [line.strip() for line in buffer.getvalue().splitlines() if line.strip()]
    if not lines:
        return []
    more = f' (and {len(lines) - 1} more)' if len(lines) > 1 else ''
    return [f'{reader} reported damage in the log: {lines[0]}{more}']


def _cut_note(offset: int) -> str:
    return (f'the log ends in the middle of a message at byte {offset} (cut off while being '
            'written?)')


# --- PX4 ULog ----------------------------------------------------------------------------------

def read_ulog(path: str | Path, *, instance: int = 0) -> Recording:
    """Read `battery_status` instance `instance` of a PX4 ULog (see the module docstring)."""
    from pyulog import ULog

    file = Path(path)
    _check_instance(instance)
    try:
        # pyulog leaves a file it opened itself open when it fails: give it a handle.
        with file.open('rb') as handle, _captured_output() as printed:
            ulog = ULog(handle, message_name_filter_list=[ULOG_TOPIC],
                        disable_str_exceptions=True)
    except Exception as err:  # pyulog raises many types (ULogException, struct, index) on damage
        msg = f'cannot read ULog {str(file)!r} (damaged?): {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    notes = _reader_notes('pyulog', printed)
    if ulog.file_corruption and not notes:
        notes.append('pyulog found damaged data in the log and skipped it')
    cut = _ulog_cut_at(file)
    if cut is not None:
        notes.append(f'{_cut_note(cut)}: read up to there')
    sets = {d.multi_id: d for d in ulog.data_list if d.name == ULOG_TOPIC}
    if not sets:
        msg = (f'{file}: no {ULOG_TOPIC} messages in the log (PX4 logs them by default: is a '
               'battery configured?)' + (f'; {_cut_note(cut)}' if cut is not None else ''))
        raise RecordingError(msg)
    if instance not in sets:
        msg = (f'{file}: no {ULOG_TOPIC} instance {instance}; the log has '
               + ', '.join(_ulog_instance_name(k, sets[k].data) for k in sorted(sets)))
        raise RecordingError(msg)
    data = sets[instance].data
    for name in ('timestamp', 'current_a'):
        if name not in data:
            msg = f'{file}: {ULOG_TOPIC} has no field {name!r} (fields: {", ".join(data)})'
            raise RecordingError(msg)
    volt_field = next((f for f in ('voltage_v', 'voltage_filtered_v') if f in data), None)
    if volt_field is None:
        msg = f'{file}: {ULOG_TOPIC} has no voltage_v field (fields: {", ".join(data)})'
        raise RecordingError(msg)
    t_us = np.asarray(data['timestamp'], dtype=float)
    voltage = np.asarray(data[volt_field], dtype=float)
    current = np.asarray(data['current_a'], dtype=float)
    temperature = (np.asarray(data['temperature'], dtype=float) if 'temperature' in data
                   else np.full(t_us.size, math.nan))
    valid = (t_us > 0) & np.isfinite(voltage) & (voltage > 0)
    if 'connected' in data:
        valid &= np.asarray(data['connected']) != 0
    unknown = (current == PX4_UNKNOWN_CURRENT_A) | ~np.isfinite(current)
    counter = (np.asarray(data['discharged_mah'], dtype=float) if 'discharged_mah' in data
               else None)
    where = f'{ULOG_TOPIC} instance {instance}{_ulog_id_text(data)}'
    return _recording(file, where, t_us, voltage, current, temperature, valid, unknown, counter,
                      notes, unknown_means='PX4 writes -1 A when it has no current measurement',
                      counter_name='discharged_mah')


def _ulog_id_text(data: dict[str, Any]) -> str:
    if 'id' not in data or not len(data['id']):
        return ''
    return f' (battery id {int(data["id"][0])})'


def _ulog_instance_name(multi_id: int, data: dict[str, Any]) -> str:
    return f'instance {multi_id}{_ulog_id_text(data)}'


def _ulog_cut_at(path: Path) -> int | None:
    """Offset of a last message that runs past the end of the file, None if none does.

    Walks the 3-byte message headers (size, type) after the 16-byte file header. A header that
    cannot be one (type 0 or size 0: damage that pyulog resynchronises over) ends the walk
    without a verdict.
    """
    try:
        with path.open('rb') as handle, mmap.mmap(handle.fileno(), 0,
                                                  access=mmap.ACCESS_READ) as blob:
            offset, end = 16, len(blob)
            unpack = struct.Struct('<HB').unpack_from
            while offset + 3 <= end:
                size, kind = unpack(blob, offset)
                if size == 0 or kind == 0:
                    return None
                if offset + 3 + size > end:
                    return offset
                offset += 3 + size
            return offset if offset < end else None
    except (OSError, ValueError):
        return None


# --- ArduPilot DataFlash -----------------------------------------------------------------------

def read_dataflash(path: str | Path, *, instance: int = 0) -> Recording:
    """Read battery `instance` from the `BAT` messages of an ArduPilot DataFlash log."""
    from pymavlink.DFReader import DFReader_binary

    file = Path(path)
    _check_instance(instance)
    log = DFReader_binary.__new__(DFReader_binary)
    # The time base DFReader works out (GPS time) is not used: TimeUS is read as logged. Without
    # a GPS in the log, working it out parses every message of the log in Python.
    log.init_clock = lambda: None
    try:
        with _captured_output(descriptors=True) as printed:
            log.__init__(str(file), zero_time_base=True)  # type: ignore[misc]
    except Exception as err:  # DFReader raises many types (mmap, struct, index) on damage
        _close_partial(log)
        msg = f'cannot read DataFlash log {str(file)!r} (damaged?): {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    try:
        cut = _dataflash_cut_at(log)
        try:
            with _captured_output() as more:
                name, rows = _dataflash_rows(file, log, instance)
        except RecordingError as err:
            if cut is None:
                raise
            raise RecordingError(f'{err}; {_cut_note(cut)}') from err
        notes = _reader_notes('pymavlink', printed) + _reader_notes('pymavlink', more)
        if cut is not None:
            notes.append(f'{_cut_note(cut)}: read up to there')
    except RecordingError:
        raise
    except Exception as err:  # damage found while reading the messages
        msg = f'cannot read DataFlash log {str(file)!r}: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    finally:
        log.close()
    data = np.asarray(rows, dtype=float).reshape(-1, 5)
    t_us, voltage, current, temperature, counter = data.T
    valid = (t_us > 0) & np.isfinite(voltage) & (voltage > 0)
    unknown = ~np.isfinite(current)
    return _recording(file, name, t_us, voltage, current, temperature, valid, unknown, counter,
                      notes, unknown_means='ArduPilot logs NaN without a current sensor',
                      counter_name='CurrTot')


def _close_partial(log: Any) -> None:
    """Close what a DFReader that failed half-way through its constructor had opened."""
    for name in ('data_map', 'filehandle'):
        handle = log.__dict__.get(name)
        if handle is not None:
            handle.close()


def _present(log: Any, name: str) -> bool:
    type_id = log.name_to_id.get(name)
    return type_id is not None and log.counts[type_id] > 0


def _dataflash_rows(file: Path, log: Any,
                    instance: int) -> tuple[str, list[tuple[float, ...]]]:
    """The message name read and (TimeUS, Volt, Curr, Temp, CurrTot) of each of its samples."""
    batteries = [n for n in ('BAT', 'BAT2') if _present(log, n)]
    if not batteries:
        names = sorted(n for n in log.name_to_id if _present(log, n))
        shown = ', '.join(names[:25]) + (', ...' if len(names) > 25 else '')
        msg = (f'{file}: no BAT messages (ArduPilot battery monitor; is BATT_MONITOR set?); the '
               f'log has {shown or f"no messages ({log.data_len} bytes)"}')
        raise RecordingError(msg)
    fmt = log.formats[log.name_to_id[batteries[0]]]
    inst_field = next((f for f in ('Inst', 'Instance') if f in fmt.colhash), None)
    for field in ('TimeUS', 'Volt', 'Curr'):
        if field not in fmt.colhash:
            msg = f'{file}: {fmt.name} has no field {field} (fields: {", ".join(fmt.columns)})'
            raise RecordingError(msg)
    if inst_field is not None:
        wanted = 'BAT'
        found: set[int] = set()
    else:
        # Logs older than ArduPilot 4.0: one message name per battery.
        by_instance = {0: 'BAT', 1: 'BAT2'}
        wanted = by_instance.get(instance, '')
        if wanted not in batteries:
            have = ', '.join(f'{k} ({by_instance[k]})' for k in sorted(by_instance)
                             if by_instance[k] in batteries)
            msg = f'{file}: no battery instance {instance}; the log has instance(s) {have}'
            raise RecordingError(msg)
    has_temp = 'Temp' in fmt.colhash
    has_counter = 'CurrTot' in fmt.colhash
    rows: list[tuple[float, ...]] = []
    while True:
        m = log.recv_match(type=wanted, strict=True)
        if m is None:
            break
        if inst_field is not None:
            inst = int(getattr(m, inst_field))
            found.add(inst)
            if inst != instance:
                continue
        rows.append((float(m.TimeUS), float(m.Volt), float(m.Curr),
                     float(m.Temp) if has_temp else math.nan,
                     float(m.CurrTot) if has_counter else math.nan))
    if inst_field is not None and instance not in found:
        msg = (f'{file}: no battery instance {instance} in the BAT messages; the log has '
               f'{inst_field} ' + ', '.join(str(k) for k in sorted(found)))
        raise RecordingError(msg)
    name = f'BAT {inst_field} {instance}' if inst_field is not None else wanted
    return name, rows


def _dataflash_cut_at(log: Any) -> int | None:
    """Offset of a last message that runs past the end of the file, None if none does."""
    last, length = -1, 0
    for type_id, offsets in enumerate(log.offsets):
        if offsets and offsets[-1] > last and type_id in log.formats:
            last, length = offsets[-1], log.formats[type_id].len
    if last >= 0 and last + length > log.data_len:
        return int(last)
    return None


# --- Both --------------------------------------------------------------------------------------

def _recording(file: Path, where: str, t_us: FloatArray, voltage: FloatArray,
               current: FloatArray, temperature: FloatArray, valid: NDArray[np.bool_],
               unknown: NDArray[np.bool_], counter: FloatArray | None, notes: list[str], *,
               unknown_means: str, counter_name: str) -> Recording:
    """Drop the unusable samples (saying so), check the counter, build the `Recording`."""
    total = int(t_us.size)
    if total == 0:
        msg = f'{file}: {where} has no messages'
        raise RecordingError(msg)
    if not valid.any():
        msg = (f'{file}: {where}: none of the {total} samples has a time stamp and a voltage '
               '(0 or NaN, or the battery not connected)')
        raise RecordingError(msg)
    if not (valid & ~unknown).any():
        msg = (f'{file}: {where}: the current is unknown in all {int(valid.sum())} samples '
               f'({unknown_means}); the estimators need the current')
        raise RecordingError(msg)
    warnings = list(notes)
    if np.all(temperature == 0.0):
        # ArduPilot logs 0 without a temperature sensor (and old PX4 did): not a reading.
        warnings.append(f'{where}: the temperature is 0 in every sample, taken as no sensor')
        temperature = np.full(total, math.nan)
    no_voltage = int((~valid).sum())
    if no_voltage:
        warnings.append(f'{where}: skipped {no_voltage} of {total} samples without a time '
                        'stamp or a voltage (0 or NaN, or the battery not connected)')
    no_current = int((unknown & valid).sum())
    if no_current:
        warnings.append(f'{where}: skipped {no_current} of {total} samples with an unknown '
                        f'current ({unknown_means}), not taken as a charge')
    keep = valid & ~unknown
    t_s = t_us[keep] * 1e-6
    current = current[keep]
    if counter is not None:
        note = _counter_check(t_s, current, counter[keep], counter_name)
        if note:
            warnings.append(f'{where}: {note}')
    temps = temperature[keep]
    return Recording(time_s=t_s, voltage_v=voltage[keep], current_a=current,
                     temperature_c=temps, source=f'{file} ({where})', warnings=warnings)


def _counter_check(t_s: FloatArray, current_a: FloatArray, consumed_mah: FloatArray,
                   name: str) -> str:
    """A note when the autopilot's charge counter and the integrated current disagree."""
    good = np.isfinite(consumed_mah) & (consumed_mah >= 0)
    if good.sum() < 2 or t_s.size < 2:
        return ''
    first, last = np.flatnonzero(good)[[0, -1]]
    counted = float(consumed_mah[last] - consumed_mah[first])
    span = slice(first, last + 1)
    integrated = float(np.sum(np.diff(t_s[span]) * 0.5 * (current_a[span][1:]
                                                           + current_a[span][:-1]))) / 3.6
    if max(abs(counted), abs(integrated)) < COUNTER_MIN_MAH:
        return ''
    if abs(integrated - counted) <= COUNTER_TOLERANCE * max(abs(counted), abs(integrated)):
        return ''
    return (f'the autopilot counted {counted:.0f} mAh ({name}) where the logged current '
            f'integrates to {integrated:.0f} mAh: the log misses samples or is sampled too '
            'slowly for the load, and the SOC estimate will drift by the difference')
