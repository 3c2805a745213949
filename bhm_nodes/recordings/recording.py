"""Reading and writing recordings: CSV files and rosbag2 bags (MCAP or sqlite3), without ROS.

A `Recording` holds time (s), voltage (V) and current (A, **discharge positive**) as arrays,
with optional temperature and true SOC. `read_recording(path)` accepts the recording formats of docs/formats.md
formats: a CSV with a header row holding at least `time_s, voltage_v, current_a`, or a bag (a
directory, a `.mcap` or a `.db3` file) with `sensor_msgs/BatteryState` on a topic. Bag I/O uses
`rosbags`; the bhm_msgs types are registered from the `.msg` files of `msg_schemas/`. It also
reads PX4 ULog and ArduPilot DataFlash flight logs, through `bhm_nodes.recordings`.
"""
from __future__ import annotations

import csv
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from bhm_nodes.core.tracker import Sample

FloatArray = NDArray[np.float64]

BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
DEFAULT_TOPIC = '/battery/state'
TRUTH_TOPIC = '/truth/battery_state'
REQUIRED_COLUMNS = ('time_s', 'voltage_v', 'current_a')
CURRENT_SIGNS = ('discharge-positive', 'discharge-negative')


class RecordingError(ValueError):
    """A recording cannot be read: missing file, wrong format, missing column or topic."""


@dataclass
class Recording:
    """A time series of one battery. Current is positive when discharging."""

    time_s: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    temperature_c: FloatArray | None = None
    soc_true: FloatArray | None = None
    source: str = ''
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time_s)

    def samples(self) -> Iterator[Sample]:
        """Yield the recording as samples, in file order (bad ones included: the tracker judges)."""
        temps = self.temperature_c if self.temperature_c is not None else np.full(len(self), np.nan)
        for t, v, i, temp in zip(self.time_s, self.voltage_v, self.current_a, temps):
            yield Sample(float(t), float(v), float(i), float(temp))


def msg_schema_dir() -> Path:
    """Return the directory of the bhm_msgs `.msg` files (installed, or in the source tree)."""
    candidates = []
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        candidates.append(Path(prefix) / 'share' / 'bhm_msgs' / 'msg')
    candidates.append(Path(sys.prefix) / 'share' / 'bhm_msgs' / 'msg')
    candidates.append(Path(__file__).resolve().parents[2] / 'msg_schemas' / 'bhm_msgs' / 'msg')
    for path in candidates:
        if (path / 'SocEstimate.msg').is_file():
            return path
    msg = f'bhm_msgs message definitions not found (looked in {[str(c) for c in candidates]})'
    raise RecordingError(msg)


def typestore() -> Typestore:
    """Return a ROS 2 Jazzy typestore with the bhm_msgs types registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for file in sorted(msg_schema_dir().glob('*.msg')):
        types.update(get_types_from_msg(file.read_text(encoding='utf-8'),
                                        f'bhm_msgs/msg/{file.stem}'))
    store.register(types)
    return store


def _is_bag(path: Path) -> bool:
    return path.is_dir() or path.suffix in ('.mcap', '.db3')


def read_recording(path: str | Path, *, topic: str | None = DEFAULT_TOPIC,
                   truth_topic: str | None = None, current_sign: str = 'discharge-positive',
                   instance: int = 0) -> Recording:
    """Read a CSV, a bag or a flight log into a `Recording` (see the module docstring).

    `topic` and `truth_topic` apply to bags (see `read_bag`).

    `current_sign` applies to CSV files only; bags carry `BatteryState`, whose current is
    negative when discharging by definition, and flight logs log it positive. `instance` picks
    the battery of a PX4 ULog or ArduPilot DataFlash log (`bhm_nodes.recordings`), recognised
    from the file's first bytes; a CSV or a bag holds one battery, instance 0.
    """
    from bhm_nodes.recordings.flight_logs import detect_log_format, read_flight_log

    file = Path(path)
    if not file.exists():
        msg = f'recording {str(file)!r} does not exist'
        raise RecordingError(msg)
    if current_sign not in CURRENT_SIGNS:
        msg = f'current_sign must be one of {CURRENT_SIGNS}, got {current_sign!r}'
        raise RecordingError(msg)
    kind = detect_log_format(file)
    if kind is not None:
        return read_flight_log(file, instance=instance, kind=kind)
    if instance != 0:
        msg = (f'{file}: battery instance {instance} asked for, but a CSV or a bag holds one '
               'battery (instance 0); the instance selects a battery in a flight log')
        raise RecordingError(msg)
    if _is_bag(file):
        return read_bag(file, topic=topic, truth_topic=truth_topic)
    return read_csv(file, current_sign=current_sign)


def read_csv(path: Path, *, current_sign: str = 'discharge-positive') -> Recording:
    """Read a CSV time series; every non-numeric cell is reported with its line number."""
    try:
        with path.open(newline='', encoding='utf-8') as handle:
            reader = csv.reader(handle)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in REQUIRED_COLUMNS if c not in header]
            if missing:
                msg = (f'{path}: missing column(s) {", ".join(missing)}; the header has '
                       f'{", ".join(header) or "nothing"} and needs at least '
                       f'{", ".join(REQUIRED_COLUMNS)}')
                raise RecordingError(msg)
            wanted = list(REQUIRED_COLUMNS) + [c for c in ('temperature_c', 'soc_true')
                                               if c in header]
            index = {c: header.index(c) for c in wanted}
            columns: dict[str, list[float]] = {c: [] for c in wanted}
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                for name, col in index.items():
                    try:
                        columns[name].append(float(row[col]))
                    except (IndexError, ValueError) as err:
                        cell = row[col] if col < len(row) else '<missing>'
                        msg = f'{path}:{line_no}: column {name} is not a number: {cell!r}'
                        raise RecordingError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f'cannot read CSV {str(path)!r}: {err}'
        raise RecordingError(msg) from err
    if not columns['time_s']:
        msg = f'{path}: no data rows after the header'
        raise RecordingError(msg)
    sign = -1.0 if current_sign == 'discharge-negative' else 1.0
    arrays = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    return Recording(
        time_s=arrays['time_s'], voltage_v=arrays['voltage_v'],
        current_a=sign * arrays['current_a'], temperature_c=arrays.get('temperature_c'),
        soc_true=arrays.get('soc_true'), source=str(path))


def stamp_to_s(stamp: Any) -> float:
    """Seconds of a `builtin_interfaces/Time` (rosbags or rclpy object)."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _battery_messages(reader: AnyReader, topic: str) -> Iterator[tuple[int, Any]]:
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, log_ns, raw in reader.messages(connections=conns):
        yield log_ns, reader.deserialize(raw, conn.msgtype)


def truth_topic_for(topic: str) -> str:
    """The truth topic beside a BatteryState topic: `<ns>/truth/battery_state` for
    `<ns>/battery/state` (as a namespaced sensor_replay publishes and records them), else
    TRUTH_TOPIC."""
    suffix = 'battery/state'
    if topic == DEFAULT_TOPIC or not topic.endswith('/' + suffix):
        return TRUTH_TOPIC
    return topic[:-len(suffix)] + 'truth/battery_state'


def find_battery_topic(topics: dict[str, str], path: Path) -> str:
    """The bag's battery topic: DEFAULT_TOPIC, else the one `<ns>/battery/state` (a run recorded
    in a namespace); RecordingError if there is none or more than one."""
    if topics.get(DEFAULT_TOPIC) == BATTERY_STATE:
        return DEFAULT_TOPIC
    found = sorted(t for t, m in topics.items()
                   if m == BATTERY_STATE and t.endswith('/battery/state'))
    if len(found) == 1:
        return found[0]
    have = ', '.join(f'{t} ({m})' for t, m in topics.items()) or 'no topics'
    if found:
        msg = f'{path}: several battery topics ({", ".join(found)}); name one (topic)'
    else:
        msg = f'{path}: no {BATTERY_STATE} on {DEFAULT_TOPIC} or <namespace>/battery/state; ' \
              f'the bag has {have}'
    raise RecordingError(msg)


def read_bag(path: Path, *, topic: str | None = DEFAULT_TOPIC,
             truth_topic: str | None = None) -> Recording:
    """Read `BatteryState` messages on `topic` (and on `truth_topic`, if the bag has it) from a
    bag.

    `topic` None finds the battery topic (`find_battery_topic`). `truth_topic` None is the one
    beside `topic` (`truth_topic_for`), and may be missing; a truth topic named explicitly
    must be there. The truth is the truth topic's `percentage`, matched by stamp.
    """
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            if topic is None:
                topic = find_battery_topic(topics, path)
            if topic not in topics:
                msg = (f'{path}: no topic {topic!r}; the bag has '
                       f'{", ".join(f"{t} ({m})" for t, m in topics.items()) or "no topics"}')
                raise RecordingError(msg)
            if topics[topic] != BATTERY_STATE:
                msg = f'{path}: topic {topic!r} carries {topics[topic]}, expected {BATTERY_STATE}'
                raise RecordingError(msg)
            rows = []
            for log_ns, m in _battery_messages(reader, topic):
                t = stamp_to_s(m.header.stamp)
                if t == 0.0:
                    t = log_ns * 1e-9
                rows.append((t, m.voltage, -m.current, m.temperature))
            truth: dict[float, float] = {}
            truth_name = truth_topic_for(topic) if truth_topic is None else truth_topic
            if truth_topic is not None and topics.get(truth_topic) != BATTERY_STATE:
                carries = (f'carries {topics[truth_topic]}' if truth_topic in topics
                           else 'is not in the bag')
                msg = (f'{path}: truth topic {truth_topic!r} {carries}; expected '
                       f'{BATTERY_STATE} (the true SOC in percentage)')
                raise RecordingError(msg)
            if topics.get(truth_name) == BATTERY_STATE:
                for _, m in _battery_messages(reader, truth_name):
                    truth[stamp_to_s(m.header.stamp)] = float(m.percentage)
    except RecordingError:
        raise
    except Exception as err:  # rosbags raises many types for a damaged file
        msg = f'cannot read bag {str(path)!r}: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    if not rows:
        msg = f'{path}: topic {topic!r} has no messages'
        raise RecordingError(msg)
    data = np.asarray(rows, dtype=float)
    soc_true = None
    if truth:
        soc_true = np.array([truth.get(t, math.nan) for t in data[:, 0]])
    return Recording(time_s=data[:, 0], voltage_v=data[:, 1], current_a=data[:, 2],
                     temperature_c=data[:, 3], soc_true=soc_true, source=str(path))
