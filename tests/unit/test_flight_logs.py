"""Flight logs as recordings: PX4 ULog and ArduPilot DataFlash, read into `Recording`.

The logs are written by the tests: ULog files by pyulog's own writer (`ULog.write_ulog`, filled
with `battery_status` instances in PX4 v1.15's field layout, a subset), DataFlash logs packed
here as ArduPilot's AP_Logger writes them (`0xA3 0x95 type`, little-endian fields, `FMT`
first). The real Tarot T18 flights (ArduPilot `BAT` exported to CSV, in
../shared/data/drone_tarot_t18_ardupilot_flights) are packed back into a `.bin` with the
pre-4.0 `BAT` layout their columns have, and read and evaluated from it; that test is skipped,
saying so, when the data are absent.
"""
from __future__ import annotations

import csv
import json
import math
import os
import struct
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pytest
from pyulog import ULog

from bhm_nodes.identify.readers import detect_format, read_test_file
from bhm_nodes.recordings.recording import RecordingError, read_recording
from bhm_nodes.recordings import (DATAFLASH_MAGIC, ULOG_MAGIC, detect_log_format,
                                  read_dataflash, read_flight_log, read_ulog)

# (ULog type, field) of PX4's battery_status, largest first as PX4's logger orders them.
PX4_BATTERY_FIELDS: tuple[tuple[str, str], ...] = (
    ('uint64_t', 'timestamp'), ('float', 'voltage_v'), ('float', 'voltage_filtered_v'),
    ('float', 'current_a'), ('float', 'current_filtered_a'), ('float', 'current_average_a'),
    ('float', 'discharged_mah'), ('float', 'remaining'), ('float', 'temperature'),
    ('uint16_t', 'capacity'), ('bool', 'connected'), ('uint8_t', 'cell_count'),
    ('uint8_t', 'id'), ('uint8_t[5]', '_padding0'))
OTHER_TOPIC_FIELDS = (('uint64_t', 'timestamp'), ('uint8_t', 'arming_state'),
                      ('uint8_t[7]', '_padding0'))


def px4_battery(t_s: Sequence[float] | np.ndarray, voltage_v: Sequence[float] | np.ndarray,
                current_a: Sequence[float] | np.ndarray, *, battery_id: int = 1,
                temperature_c: float = 31.5, boot_s: float = 0.0) -> dict[str, np.ndarray]:
    """battery_status columns: a connected 6S battery, discharged_mah integrated as PX4 does."""
    t = np.asarray(t_s, dtype=float) + boot_s
    i = np.asarray(current_a, dtype=float)
    counted = np.concatenate([[0.0], np.cumsum(np.diff(t) * np.where(i[1:] > 0, i[1:], 0.0))])
    return {'timestamp': np.round(t * 1e6).astype(np.uint64),
            'voltage_v': np.asarray(voltage_v, dtype=float),
            'voltage_filtered_v': np.asarray(voltage_v, dtype=float),
            'current_a': i, 'current_filtered_a': i, 'current_average_a': i,
            'discharged_mah': counted / 3.6, 'remaining': np.full(t.size, 0.5),
            'temperature': np.full(t.size, temperature_c), 'capacity': np.full(t.size, 5000),
            'connected': np.ones(t.size), 'cell_count': np.full(t.size, 6),
            'id': np.full(t.size, battery_id)}


def write_ulog(path: Path, instances: Mapping[int, Mapping[str, np.ndarray]], *,
               fields: Sequence[tuple[str, str]] = PX4_BATTERY_FIELDS,
               topic: str = 'battery_status', other_topic: bool = True) -> Path:
    """Write a ULog with `topic` instances {multi_id: columns}, and a vehicle_status topic."""
    ulog = ULog(None)
    formats = ulog._message_formats
    topics: list[tuple[str, int, Mapping[str, np.ndarray]]] = [
        (topic, multi_id, cols) for multi_id, cols in sorted(instances.items())]
    formats[topic] = ULog.MessageFormat(
        (topic + ':' + ''.join(f'{t} {n};' for t, n in fields)).encode(), None)
    if other_topic:
        formats['vehicle_status'] = ULog.MessageFormat(
            ('vehicle_status:' + ''.join(f'{t} {n};' for t, n in OTHER_TOPIC_FIELDS)).encode(),
            None)
        stamps = np.arange(1, 21, dtype=np.uint64) * np.uint64(500_000)
        topics.append(('vehicle_status', 0, {'timestamp': stamps,
                                             'arming_state': np.full(20, 2)}))
    for msg_id, (name, multi_id, cols) in enumerate(topics):
        added = ULog._MessageAddLogged(struct.pack('<BH', multi_id, msg_id) + name.encode(),
                                       None, formats)
        rows = np.zeros(len(cols['timestamp']), dtype=added.dtype)
        for field in rows.dtype.names or ():
            if field in cols:
                rows[field] = cols[field]
        added.buffer = bytearray(rows.tobytes())
        ulog._data_list.append(ULog.Data(added))
    ulog._start_timestamp = 1
    ulog.write_ulog(str(path))
    return path


# DataFlash format characters -> struct codes, and the scale pymavlink divides by on reading.
_DF_STRUCT = {'Q': 'Q', 'q': 'q', 'B': 'B', 'b': 'b', 'H': 'H', 'h': 'h', 'I': 'I', 'i': 'i',
              'f': 'f', 'd': 'd', 'c': 'h', 'C': 'H', 'e': 'i', 'E': 'I', 'L': 'i', 'M': 'B',
              'n': '4s', 'N': '16s', 'Z': '64s'}
_DF_SCALE = {'c': 100.0, 'C': 100.0, 'e': 100.0, 'E': 100.0, 'L': 1e7}
FMT_TYPE = 0x80

# ArduPilot's BAT since 4.2, and the pre-4.0 one (one message per battery: BAT, BAT2).
BAT_FORMAT = ('QBfffffcfBBB', 'TimeUS,Inst,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res,RemPct,H,SH')
BAT_FORMAT_OLD = ('Qfffffcf', 'TimeUS,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res')


class DataFlashWriter:
    """Packs an ArduPilot DataFlash (.bin) log in memory: FMT messages, then data messages."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.types: dict[str, tuple[int, str]] = {}
        self._next_type = 0x81
        self._format(FMT_TYPE, 'FMT', 'BBnNZ', 'Type,Length,Name,Format,Columns')

    def _format(self, type_id: int, name: str, fmt: str, columns: str) -> None:
        body = '<' + ''.join(_DF_STRUCT[c] for c in fmt)
        length = 3 + struct.calcsize(body)
        self.types[name] = (type_id, fmt)
        self.chunks.append(b'\xa3\x95' + bytes([FMT_TYPE]) + struct.pack(
            '<BB4s16s64s', type_id, length, name.encode(), fmt.encode(), columns.encode()))

    def define(self, name: str, fmt: str, columns: str) -> None:
        """Declare a message type (an FMT message)."""
        self._format(self._next_type, name, fmt, columns)
        self._next_type += 1

    def write(self, name: str, *values: float | int | str) -> None:
        """Append one message of type `name` (scaled fields given in their units)."""
        type_id, fmt = self.types[name]
        packed = []
        for c, v in zip(fmt, values, strict=True):
            if c in _DF_SCALE:
                packed.append(int(round(float(v) * _DF_SCALE[c])))
            elif c in 'nNZ':
                packed.append(str(v).encode())
            elif c in 'fd':
                packed.append(float(v))
            else:
                packed.append(int(v))
        body = struct.pack('<' + ''.join(_DF_STRUCT[c] for c in fmt), *packed)
        self.chunks.append(b'\xa3\x95' + bytes([type_id]) + body)

    def save(self, path: Path) -> Path:
        path.write_bytes(b''.join(self.chunks))
        return path


def write_bin(path: Path, batteries: Mapping[int, Mapping[str, np.ndarray]], *,
              old: bool = False, temperature_c: float = 28.25) -> Path:
    """A DataFlash log with one BAT stream per battery {instance: {t_s, voltage_v, current_a}}.

    CurrTot is integrated from the current, as ArduPilot does; a MODE and a GPS-less ATT
    message are mixed in, as in a real log. `old` writes the pre-4.0 BAT / BAT2 messages.
    """
    w = DataFlashWriter()
    w.define('MODE', 'QMBB', 'TimeUS,Mode,ModeNum,Rsn')
    w.define('ATT', 'Qcc', 'TimeUS,Roll,Pitch')
    if old:
        w.define('BAT', *BAT_FORMAT_OLD)
        w.define('BAT2', *BAT_FORMAT_OLD)
    else:
        w.define('BAT', *BAT_FORMAT)
    w.write('MODE', 1_000_000, 0, 0, 1)
    streams = []
    for inst, cols in sorted(batteries.items()):
        t = np.asarray(cols['t_s'], dtype=float)
        i = np.asarray(cols['current_a'], dtype=float)
        with np.errstate(invalid='ignore'):
            tot = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (i[1:] + i[:-1]))]) / 3.6
        streams.append((inst, t, np.asarray(cols['voltage_v'], dtype=float), i, tot))
    n = max((len(s[1]) for s in streams), default=0)
    for k in range(n):
        for inst, t, v, i, tot in streams:
            if k >= t.size:
                continue
            us = int(round(t[k] * 1e6))
            if old:
                w.write('BAT' if inst == 0 else 'BAT2', us, v[k], v[k] + 0.3, i[k], tot[k], 0.0,
                        temperature_c, 0.02)
            else:
                w.write('BAT', us, inst, v[k], v[k] + 0.3, i[k], tot[k], 0.0, temperature_c,
                        0.02, 50, 1, 100)
        w.write('ATT', int(round(streams[0][1][min(k, streams[0][1].size - 1)] * 1e6)), 1.5, -2.0)
    return w.save(path)


# --- Tests -------------------------------------------------------------------------------------

BOOT_S = 83.4   # autopilots log time since boot: the first sample is not at 0


def flight(n: int = 300, dt_s: float = 0.2, seed: int = 3) -> dict[str, np.ndarray]:
    """A 6S pack under a varying load: time (s from the first sample), voltage, current."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt_s
    i = 18.0 + 6.0 * np.sin(0.3 * t) + rng.normal(0.0, 0.5, n)
    v = 24.6 - 0.004 * t - 0.02 * i
    return {'t_s': t, 'voltage_v': v, 'current_a': i}


def f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(float)


def two_battery_ulog(path: Path, **changes: np.ndarray) -> tuple[Path, dict[str, np.ndarray]]:
    f = flight()
    first = px4_battery(f['t_s'], f['voltage_v'], f['current_a'], boot_s=BOOT_S)
    first.update(changes)
    second = px4_battery(f['t_s'], f['voltage_v'] - 0.5, 0.5 * f['current_a'], battery_id=2,
                         temperature_c=math.nan, boot_s=BOOT_S)
    return write_ulog(path, {0: first, 1: second}), first


def test_ulog_battery_status_units_signs_and_instances(tmp_path: Path) -> None:
    path, cols = two_battery_ulog(tmp_path / 'flight.ulg')
    assert path.read_bytes().startswith(ULOG_MAGIC)
    rec = read_recording(path)
    assert len(rec) == 300 and rec.warnings == []
    # Boot time kept (as bag stamps are), from the us timestamps.
    assert rec.time_s[0] == pytest.approx(BOOT_S) and np.all(np.diff(rec.time_s) > 0)
    assert rec.time_s == pytest.approx(cols['timestamp'] * 1e-6, abs=1e-9)
    assert rec.voltage_v.tolist() == f32(cols['voltage_v']).tolist()
    # PX4's current is discharge positive, as the Recording's.
    assert rec.current_a.tolist() == f32(cols['current_a']).tolist() and rec.current_a.min() > 0
    assert rec.temperature_c is not None and rec.temperature_c.tolist() == [31.5] * 300
    assert 'battery_status instance 0 (battery id 1)' in rec.source
    second = read_recording(path, instance=1)
    assert second.current_a == pytest.approx(0.5 * rec.current_a, rel=1e-6)
    assert 'instance 1 (battery id 2)' in second.source
    assert second.temperature_c is not None and np.isnan(second.temperature_c).all()
    with pytest.raises(RecordingError, match=r'flight\.ulg: no battery_status instance 2; the '
                                             r'log has instance 0 \(battery id 1\), instance 1 '
                                             r'\(battery id 2\)$'):
        read_recording(path, instance=2)


def test_ulog_unknown_current_is_skipped_and_said(tmp_path: Path) -> None:
    f = flight()
    current = f['current_a'].copy()
    current[[5, 6, 100]] = -1.0              # PX4: no current measurement
    path, _ = two_battery_ulog(tmp_path / 'f.ulg', current_a=current)
    rec = read_ulog(path)
    assert len(rec) == 297 and rec.current_a.min() > 0     # never taken as a 1 A charge
    assert not np.isin(rec.time_s, [BOOT_S + 1.0, BOOT_S + 1.2, BOOT_S + 20.0]).any()
    assert any('skipped 3 of 300 samples with an unknown current (PX4 writes -1 A' in w
               for w in rec.warnings), rec.warnings
    path, _ = two_battery_ulog(tmp_path / 'none.ulg', current_a=np.full(300, -1.0))
    with pytest.raises(RecordingError, match=r'none\.ulg: battery_status instance 0 \(battery '
                                             r'id 1\): the current is unknown in all 300 '
                                             r'samples \(PX4 writes -1 A'):
        read_recording(path)


def test_ulog_disconnected_or_zero_voltage_samples_are_skipped(tmp_path: Path) -> None:
    connected = np.ones(300)
    connected[:10] = 0
    voltage = flight()['voltage_v'].copy()
    voltage[50] = 0.0                        # PX4: voltage unknown
    path, _ = two_battery_ulog(tmp_path / 'f.ulg', connected=connected, voltage_v=voltage)
    rec = read_recording(path)
    assert len(rec) == 289 and rec.voltage_v.min() > 20.0
    assert rec.time_s[0] == pytest.approx(BOOT_S + 2.0)
    assert any('skipped 11 of 300 samples without a time stamp or a voltage' in w
               for w in rec.warnings)
    path, _ = two_battery_ulog(tmp_path / 'dead.ulg', connected=np.zeros(300))
    with pytest.raises(RecordingError, match='none of the 300 samples has a time stamp and a '
                                             'voltage'):
        read_recording(path)


def test_ulog_old_layout_and_counter_check(tmp_path: Path) -> None:
    """A battery_status without voltage_v uses voltage_filtered_v; a discharged_mah far from
    the integrated current is reported."""
    f = flight()
    cols = px4_battery(f['t_s'], f['voltage_v'], f['current_a'], boot_s=BOOT_S)
    cols['discharged_mah'] = 1.2 * cols['discharged_mah']
    fields = [fd for fd in PX4_BATTERY_FIELDS if fd[1] != 'voltage_v']
    fields[-1] = ('uint8_t[1]', '_padding0')
    path = write_ulog(tmp_path / 'old.ulg', {0: cols}, fields=fields)
    rec = read_recording(path)
    assert rec.voltage_v.tolist() == f32(cols['voltage_filtered_v']).tolist()
    counted = float(cols['discharged_mah'][-1])
    [note] = [w for w in rec.warnings if 'discharged_mah' in w]
    assert f'the autopilot counted {counted:.0f} mAh (discharged_mah)' in note


def test_ulog_without_battery_status(tmp_path: Path) -> None:
    path = write_ulog(tmp_path / 'nobat.ulg', {}, other_topic=True)
    with pytest.raises(RecordingError, match=r'nobat\.ulg: no battery_status messages in the '
                                             r'log'):
        read_recording(path)


def test_ulog_temperature_zero_throughout_is_no_sensor(tmp_path: Path) -> None:
    path, _ = two_battery_ulog(tmp_path / 'f.ulg', temperature=np.zeros(300))
    rec = read_recording(path)
    assert rec.temperature_c is not None and np.isnan(rec.temperature_c).all()
    assert any('temperature is 0 in every sample' in w for w in rec.warnings)


def test_ulog_truncated_and_damaged(tmp_path: Path) -> None:
    path, _ = two_battery_ulog(tmp_path / 'f.ulg')
    blob = path.read_bytes()
    # Cut in the data section (power lost while logging): what was written is read, and said.
    cut = tmp_path / 'cut.ulg'
    cut.write_bytes(blob[:int(0.6 * len(blob)) + 5])
    rec = read_recording(cut)
    assert 50 < len(rec) < 300
    assert any('ends in the middle of a message' in w for w in rec.warnings), rec.warnings
    # Cut in the file header, or before any battery_status: an error, one line.
    head = tmp_path / 'head.ulg'
    head.write_bytes(blob[:12])
    with pytest.raises(RecordingError, match=r"cannot read ULog '.*head\.ulg' \(damaged\?\): "
                                             r'ULogException: Invalid file format \(Header '
                                             r'too short\)'):
        read_recording(head)
    defs = tmp_path / 'defs.ulg'
    defs.write_bytes(blob[:200])
    with pytest.raises(RecordingError, match=r'defs\.ulg: no battery_status messages'):
        read_recording(defs)
    # Garbage after the header: an error, never a traceback or pyulog's prints.
    junk = tmp_path / 'junk.ulg'
    junk.write_bytes(blob[:16] + np.random.default_rng(1).bytes(5000))
    with pytest.raises(RecordingError, match=r'junk\.ulg'):
        read_recording(junk)
    # Damage in the middle of the data: the rest is read, and the damage said.
    hole = tmp_path / 'hole.ulg'
    middle = len(blob) // 2
    hole.write_bytes(blob[:middle] + b'\x00' * 64 + blob[middle + 64:])
    rec = read_recording(hole)
    assert len(rec) > 100 and any('damage' in w for w in rec.warnings), rec.warnings


def dataflash(tmp_path: Path, name: str = 'flight.bin', old: bool = False,
              **changes: np.ndarray) -> tuple[Path, dict[str, np.ndarray]]:
    f = flight()
    first = {'t_s': f['t_s'] + BOOT_S, 'voltage_v': f['voltage_v'],
             'current_a': f['current_a']}
    first.update(changes)
    second = {'t_s': f['t_s'] + BOOT_S + 0.05, 'voltage_v': f['voltage_v'] - 0.5,
              'current_a': 0.5 * f['current_a']}
    return write_bin(tmp_path / name, {0: first, 1: second}, old=old), first


def test_dataflash_bat_units_signs_and_instances(tmp_path: Path) -> None:
    path, cols = dataflash(tmp_path)
    assert path.read_bytes().startswith(DATAFLASH_MAGIC)
    rec = read_recording(path)
    assert len(rec) == 300 and rec.warnings == []
    assert rec.time_s == pytest.approx(cols['t_s'], abs=1e-6)
    assert rec.time_s[0] == pytest.approx(BOOT_S)
    assert rec.voltage_v.tolist() == f32(cols['voltage_v']).tolist()
    assert rec.current_a.tolist() == f32(cols['current_a']).tolist() and rec.current_a.min() > 0
    # Temp is logged in centidegrees ('c'): pymavlink scales it.
    assert rec.temperature_c is not None and rec.temperature_c.tolist() == [28.25] * 300
    assert rec.source.endswith('(BAT Inst 0)')
    second = read_recording(path, instance=1)
    assert second.current_a == pytest.approx(0.5 * rec.current_a, rel=1e-6)
    assert second.time_s[0] == pytest.approx(BOOT_S + 0.05)
    with pytest.raises(RecordingError, match=r'flight\.bin: no battery instance 3 in the BAT '
                                             r'messages; the log has Inst 0, 1$'):
        read_recording(path, instance=3)


def test_dataflash_before_ardupilot_4_has_bat_and_bat2(tmp_path: Path) -> None:
    path, cols = dataflash(tmp_path, old=True)
    rec = read_recording(path)
    assert rec.source.endswith('(BAT)') and len(rec) == 300
    assert rec.voltage_v.tolist() == f32(cols['voltage_v']).tolist()
    second = read_recording(path, instance=1)
    assert second.source.endswith('(BAT2)')
    assert second.voltage_v == pytest.approx(rec.voltage_v - 0.5, abs=1e-5)
    with pytest.raises(RecordingError, match=r'no battery instance 2; the log has instance\(s\) '
                                             r'0 \(BAT\), 1 \(BAT2\)$'):
        read_recording(path, instance=2)


def test_dataflash_unknown_current_and_temperature(tmp_path: Path) -> None:
    current = flight()['current_a'].copy()
    current[10:20] = math.nan                # ArduPilot: no current sensor
    path, _ = dataflash(tmp_path, current_a=current)
    rec = read_recording(path)
    assert len(rec) == 290 and np.isfinite(rec.current_a).all()
    assert any('skipped 10 of 300 samples with an unknown current (ArduPilot logs NaN' in w
               for w in rec.warnings)
    path, _ = dataflash(tmp_path, 'none.bin', current_a=np.full(300, math.nan))
    with pytest.raises(RecordingError, match=r'none\.bin: BAT Inst 0: the current is unknown in '
                                             r'all 300 samples'):
        read_recording(path)
    f = flight()
    path = write_bin(tmp_path / 'notemp.bin', {0: {'t_s': f['t_s'] + BOOT_S,
                                                   'voltage_v': f['voltage_v'],
                                                   'current_a': f['current_a']}},
                     temperature_c=0.0)
    rec = read_recording(path)
    assert rec.temperature_c is not None and np.isnan(rec.temperature_c).all()
    assert any('temperature is 0 in every sample' in w for w in rec.warnings)


def test_dataflash_without_bat(tmp_path: Path) -> None:
    w = DataFlashWriter()
    w.define('MODE', 'QMBB', 'TimeUS,Mode,ModeNum,Rsn')
    w.define('BAT', *BAT_FORMAT)              # declared, never written: BATT_MONITOR = 0
    w.write('MODE', 1_000_000, 0, 0, 1)
    path = w.save(tmp_path / 'nobat.bin')
    with pytest.raises(RecordingError, match=r'nobat\.bin: no BAT messages \(ArduPilot battery '
                                             r'monitor; is BATT_MONITOR set\?\); the log has '
                                             r'FMT, MODE$'):
        read_recording(path)


def test_dataflash_truncated_and_damaged(tmp_path: Path,
                                         capfd: pytest.CaptureFixture[str]) -> None:
    path, _ = dataflash(tmp_path)
    blob = path.read_bytes()
    cut = tmp_path / 'cut.bin'
    cut.write_bytes(blob[:int(0.5 * len(blob)) + 7])
    rec = read_recording(cut)
    assert 100 < len(rec) < 300
    assert any('ends in the middle of a message' in w for w in rec.warnings), rec.warnings
    for name, data in (('empty.bin', b''), ('fmt.bin', blob[:40]), ('magic.bin', blob[:2])):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RecordingError, match=name.replace('.', r'\.')):
            read_recording(tmp_path / name)
    hole = tmp_path / 'hole.bin'
    middle = len(blob) // 2
    hole.write_bytes(blob[:middle] + b'\xff' * 40 + blob[middle + 40:])
    rec = read_recording(hole)
    assert 280 < len(rec) < 300 and any('damage' in w for w in rec.warnings), rec.warnings
    out, err = capfd.readouterr()
    assert out == '' and err == ''           # pymavlink's prints are caught, not shown


def test_format_from_the_bytes_not_the_name(tmp_path: Path) -> None:
    ulog, _ = two_battery_ulog(tmp_path / 'a.ulg')
    binlog, _ = dataflash(tmp_path)
    renamed = tmp_path / 'log_0042.dat'
    renamed.write_bytes(ulog.read_bytes())
    assert detect_log_format(renamed) == 'ulog' and len(read_recording(renamed)) == 300
    upper = tmp_path / '00000012.BIN'
    upper.write_bytes(binlog.read_bytes())
    assert detect_log_format(upper) == 'dataflash' and detect_format(upper) == 'dataflash'
    csv_file = tmp_path / 'f.csv'
    csv_file.write_text('time_s,voltage_v,current_a\n0,24,2\n')
    assert detect_log_format(csv_file) is None and detect_log_format(tmp_path) is None
    fake = tmp_path / 'fake.ulg'
    fake.write_text('time_s,voltage_v,current_a\n0,24,2\n')
    with pytest.raises(RecordingError, match=r"fake\.ulg: not a PX4 ULog: it starts with "
                                             r"b'time_s,v', a PX4 ULog starts with"):
        read_recording(fake)
    empty = tmp_path / 'empty.bin'
    empty.write_bytes(b'')
    with pytest.raises(RecordingError, match='not an ArduPilot DataFlash log: the file is empty'):
        read_recording(empty)
    with pytest.raises(RecordingError, match=r'not a PX4 ULog \(its first bytes'):
        read_flight_log(binlog, kind='ulog')
    with pytest.raises(RecordingError, match='not a PX4 ULog or ArduPilot DataFlash log'):
        read_flight_log(csv_file)


def test_instance_option_checks(tmp_path: Path) -> None:
    ulog, _ = two_battery_ulog(tmp_path / 'a.ulg')
    with pytest.raises(RecordingError, match='battery instance must be an integer >= 0, got -1'):
        read_recording(ulog, instance=-1)
    csv_file = tmp_path / 'f.csv'
    csv_file.write_text('time_s,voltage_v,current_a\n0,24,2\n')
    assert len(read_recording(csv_file, instance=0)) == 1
    with pytest.raises(RecordingError, match=r'battery instance 1 asked for, but a CSV or a bag '
                                             r'holds one battery'):
        read_recording(csv_file, instance=1)
    assert len(read_test_file(ulog, instance=1)) == 300
    assert read_test_file(ulog, file_format='ulog').source.endswith('(battery id 1))')
    with pytest.raises(RecordingError, match='not an ArduPilot DataFlash log'):
        read_test_file(ulog, file_format='dataflash')
    with pytest.raises(RecordingError, match=r'no battery_status instance 4'):
        read_ulog(ulog, instance=4)
    with pytest.raises(RecordingError, match=r'no BAT messages .* the log has FMT, MODE$'):
        read_dataflash(write_bin(tmp_path / 'a.bin', {}))


# --- The tools on flight logs ------------------------------------------------------------------

@pytest.fixture(scope='module')
def discharge(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A flight from SOC 0.45 past the cut-off (the packaged battery), as ULog, .bin and CSV.

    The CSV holds the float32 values the logs hold, so the three must evaluate alike.
    """
    from bhm_nodes.core.battery import load_battery
    from bhm_nodes.config.share import packaged_battery_file
    from bhm_nodes.sim.truth import TruthCell, simulate_power

    battery = load_battery(packaged_battery_file())
    rng = np.random.default_rng(21)
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=0.97 * battery.capacity_ah,
                     series=battery.series, initial_soc=0.45)
    truth = simulate_power(cell, np.repeat(rng.uniform(380.0, 520.0, 60), 50), 0.1)
    end = int(np.flatnonzero(truth['voltage_v'] <= battery.v_eod_v)[0]) + 20
    t = truth['t_s'][:end]
    v = f32(truth['voltage_v'][:end] + rng.normal(0, 0.02, end))
    i = f32(truth['current_a'][:end] + rng.normal(0, 0.2, end))
    folder = tmp_path_factory.mktemp('discharge')
    files = {'ulg': write_ulog(folder / 'flight.ulg',
                               {0: px4_battery(t, v, i, boot_s=BOOT_S)}),
             'bin': write_bin(folder / 'flight.bin',
                              {0: {'t_s': t + BOOT_S, 'voltage_v': v, 'current_a': i}}),
             'csv': folder / 'flight.csv'}
    files['csv'].write_text('time_s,voltage_v,current_a\n' + ''.join(
        f'{a + BOOT_S:.6f},{float(b)!r},{float(c)!r}\n' for a, b, c in zip(t, v, i)),
        encoding='utf-8')
    return files


def test_bhm_evaluate_on_ulog_and_dataflash(discharge: dict[str, Path], tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.tools.evaluate import main

    metrics = {}
    for kind, path in discharge.items():
        out = tmp_path / kind
        code = main([str(path), '--output', str(out), '--quiet', '--period-s', '15.0',
                     '--estimator', 'ekf', '--methods', 'soc_slope_ema'])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        assert 'ekf: SOC RMSE - %' in captured.out and 'Traceback' not in captured.err
        metrics[kind] = json.loads((out / 'metrics.json').read_text())
        assert (out / 'estimates.csv').read_text().count('\n') > 1000
    m = metrics['ulg']
    assert m['voltage_rmse_v'] < 0.1 and m['eod_true_s'] > 100.0
    assert m['soc_rmse'] is None      # a log carries no true SOC
    for kind in ('bin', 'csv'):
        assert metrics[kind]['voltage_rmse_v'] == pytest.approx(m['voltage_rmse_v'], rel=1e-6)
        assert metrics[kind]['eod_true_s'] == pytest.approx(m['eod_true_s'], abs=1e-3)
        assert metrics[kind]['soc_final'] == pytest.approx(m['soc_final'], abs=1e-6)


def test_bhm_evaluate_bad_logs_exit_2_with_one_line(discharge: dict[str, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.tools.evaluate import main

    head = tmp_path / 'head.bin'
    head.write_bytes(discharge['bin'].read_bytes()[:2])
    unknown, _ = two_battery_ulog(tmp_path / 'unknown.ulg', current_a=np.full(300, -1.0))
    cases = [([str(discharge['ulg']), '--instance', '1'], 'no battery_status instance 1; the '
              'log has instance 0 (battery id 1)'),
             ([str(discharge['bin']), '--instance', '2'], 'no battery instance 2 in the BAT '
              'messages; the log has Inst 0'),
             ([str(head)], 'no BAT messages'),
             ([str(unknown)], 'the current is unknown in all 300 samples'),
             ([str(discharge['csv']), '--instance', '1'], 'a CSV or a bag holds one battery')]
    for argv, text in cases:
        assert main(argv + ['--output', str(tmp_path / 'out'), '--quiet']) == 2
        err = capsys.readouterr().err
        assert err.startswith('bhm-evaluate: ') and text in err and err.count('\n') == 1, err
    with pytest.raises(SystemExit) as stop:
        main([str(discharge['ulg']), '--instance', '-1', '--output', str(tmp_path)])
    assert stop.value.code == 2
    assert "--instance: must be an integer >= 0, got '-1'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(['--help'])
    help_text = ' '.join(capsys.readouterr().out.split())
    assert '--instance INSTANCE battery instance in a flight log' in help_text
    assert '(default: 0, the first battery)' in help_text


def test_bhm_evaluate_says_the_warnings(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.tools.evaluate import main

    current = flight()['current_a'].copy()
    current[:4] = -1.0
    path, _ = two_battery_ulog(tmp_path / 'f.ulg', current_a=current)
    assert main([str(path), '--output', str(tmp_path / 'out'), '--quiet',
                 '--methods', 'soc_slope_ema']) == 0
    err = capsys.readouterr().err
    assert ('bhm-evaluate: warning: battery_status instance 0 (battery id 1): skipped 4 of 300 '
            'samples with an unknown current (PX4 writes -1 A') in err


def test_bhm_identify_on_a_dataflash_log(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.core.battery import load_battery
    from bhm_nodes.tools.identify import main
    from tests.unit.test_identify_inputs import CAPACITY_AH, small_hppc

    rec = small_hppc()
    path = write_bin(tmp_path / 'hppc.bin', {
        0: {'t_s': rec.time_s + BOOT_S, 'voltage_v': rec.voltage_v + 20.0,
            'current_a': np.zeros_like(rec.current_a)},
        1: {'t_s': rec.time_s + BOOT_S, 'voltage_v': rec.voltage_v,
            'current_a': rec.current_a}})
    out_file = tmp_path / 'cell.yaml'
    argv = [str(path), '--model', 'thevenin', '--capacity-ah', str(CAPACITY_AH), '--output',
            str(out_file), '--instance', '1']
    assert main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert 'HPPC identification: ' in out and '(BAT Inst 1)' in out
    battery = load_battery(out_file)
    assert battery.model.name == 'thevenin' and 3.0 < battery.v_max_v < 4.5
    assert main(argv[:-1] + ['3']) == 2
    err = capsys.readouterr().err
    assert err == (f'bhm-identify: error: {path}: no battery instance 3 in the BAT messages; the '
                   'log has Inst 0, 1\n')
    with pytest.raises(SystemExit):
        main(['--help'])
    assert '(default: 0, the first battery)' in ' '.join(capsys.readouterr().out.split())


# --- The real Tarot T18 flights (ArduPilot BAT), packed back into DataFlash -------------------

TAROT = 'drone_tarot_t18_ardupilot_flights'
TAROT_COLUMNS = ('timeus', 'volt', 'voltr', 'curr', 'currtot', 'enrgtot', 'temp', 'res')


def tarot_csv(name: str) -> Path | None:
    root = Path(__file__).resolve().parents[2]
    bases = [Path(os.environ['BHM_SHARED_DATA'])] if os.environ.get('BHM_SHARED_DATA') else []
    bases += [root.parent / 'shared' / 'data', Path('/work/shared/data')]
    for base in bases:
        for folder in (base / TAROT, base):
            if (folder / name).is_file():
                return folder / name
    return None


def tarot_bin(csv_path: Path, out: Path) -> tuple[Path, np.ndarray]:
    """The BAT export as the DataFlash log it came from (no Inst column: BAT before 4.0)."""
    with csv_path.open(newline='', encoding='utf-8') as handle:
        rows = np.array([[float(r[c]) for c in TAROT_COLUMNS] for r in csv.DictReader(handle)])
    w = DataFlashWriter()
    w.define('BAT', *BAT_FORMAT_OLD)
    for r in rows:
        w.write('BAT', int(r[0]), *r[1:])
    return w.save(out), rows


def test_tarot_flight_from_a_dataflash_log(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.tools.evaluate import main

    source = tarot_csv('flight1_BAT.csv')
    if source is None:
        pytest.skip(f'real Tarot data absent: {TAROT}/flight1_BAT.csv not found in '
                    '$BHM_SHARED_DATA, <repo>/../shared/data or /work/shared/data')
    path, rows = tarot_bin(source, tmp_path / 'flight1.bin')
    rec = read_recording(path)
    assert len(rec) == len(rows) == 4289
    assert rec.time_s == pytest.approx(rows[:, 0] * 1e-6, abs=1e-9)   # boot time, 1340 s on
    assert rec.voltage_v == pytest.approx(rows[:, 1], abs=1e-5)
    assert rec.current_a == pytest.approx(rows[:, 3], abs=1e-5)
    assert rec.current_a.mean() == pytest.approx(50.9, abs=0.1)        # the flight's mean current
    # Temp is 0 throughout (no sensor); CurrTot agrees with the integrated current (0.3 %).
    assert rec.warnings == ['BAT: the temperature is 0 in every sample, taken as no sensor']
    out = tmp_path / 'ev'
    battery = Path(__file__).resolve().parents[2] / 'config' / 'battery_tattu_6s_22ah.yaml'
    assert main([str(path), '--battery', str(battery), '--output', str(out), '--quiet',
                 '--methods', 'soc_slope_ema', '--period-s', '30.0']) == 0
    capsys.readouterr()
    with (out / 'estimates.csv').open(newline='', encoding='utf-8') as handle:
        soc = np.array([float(r['soc']) for r in csv.DictReader(handle)])
    assert soc.size == 4289
    # Against ArduPilot's own coulomb count from the rested start (22 Ah assumed, the pack's
    # rating); measured: RMSE 2.1 %, -0.3 % at the end, at most 4.6 % (the EKF; the CSV of
    # the same flight gives the same).
    ref = soc[0] - (rows[:, 4] - rows[0, 4]) / 22000.0
    assert float(np.sqrt(np.mean((soc - ref) ** 2))) < 0.04
    assert abs(soc[-1] - ref[-1]) < 0.03
