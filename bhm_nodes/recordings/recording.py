"""Reading and writing recordings: CSV files and rosbag2 bags (MCAP or sqlite3), without ROS.

A `Recording` holds time (s), voltage (V) and current (A, **discharge positive**) as arrays,
with optional temperature and true SOC. `read_recording(path)` accepts the recording formats of docs/formats.md
formats: a CSV with a header row holding at least `time_s, voltage_v, current_a`, or a bag (a
directory, a `.mcap` or a `.db3` file) with `sensor_msgs/BatteryState` on a topic. Bag I/O uses
`rosbags`; the bhm_msgs types are registered from the `.msg` files of `msg_schemas/`. It also
reads PX4 ULog and ArduPilot DataFlash flight logs, through `bhm_nodes.recordings`.

`iter_recording(path)` reads a CSV or a bag incrementally, as `Recording` chunks of at most
`CHUNK_ROWS` rows, so a long recording is processed in bounded memory; `read_recording` joins
the chunks. A bag whose recorder was killed is read from its MCAP records
(`bhm_nodes.recordings.bags`), with a warning.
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
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from bhm_nodes.core.tracker import Sample
from bhm_nodes.recordings.bags import BagReader

FloatArray = NDArray[np.float64]

BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
DEFAULT_TOPIC = '/battery/state'
TRUTH_TOPIC = '/truth/battery_state'
REQUIRED_COLUMNS = ('time_s', 'voltage_v', 'current_a')
CURRENT_SIGNS = ('discharge-positive', 'discharge-negative')
# Rows per chunk of `iter_recording`: a few megabytes of arrays, many samples per Python call.
CHUNK_ROWS = 65536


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

    @classmethod
    def join(cls, chunks: list[Recording]) -> Recording:
        """One recording of the chunks of `iter_recording`, in order."""
        if len(chunks) == 1:
            return chunks[0]

        def column(name: str) -> FloatArray | None:
            parts = [getattr(c, name) for c in chunks]
            if all(part is None for part in parts):
                return None
            return np.concatenate([np.full(len(c), math.nan) if part is None else part
                                   for c, part in zip(chunks, parts)])
        return cls(time_s=np.concatenate([c.time_s for c in chunks]),
                   voltage_v=np.concatenate([c.voltage_v for c in chunks]),
                   current_a=np.concatenate([c.current_a for c in chunks]),
                   temperature_c=column('temperature_c'), soc_true=column('soc_true'),
                   source=chunks[0].source, warnings=[w for c in chunks for w in c.warnings])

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


def _check_options(file: Path, current_sign: str) -> None:
    if not file.exists():
        msg = f'recording {str(file)!r} does not exist'
        raise RecordingError(msg)
    if current_sign not in CURRENT_SIGNS:
        msg = f'current_sign must be one of {CURRENT_SIGNS}, got {current_sign!r}'
        raise RecordingError(msg)


def iter_recording(path: str | Path, *, topic: str | None = DEFAULT_TOPIC,
                   truth_topic: str | None = None, current_sign: str = 'discharge-positive',
                   instance: int = 0, chunk_rows: int = CHUNK_ROWS) -> Iterator[Recording]:
    """Read a CSV, a bag or a flight log as `Recording` chunks of at most `chunk_rows` rows.

    The options are those of `read_recording`. A CSV or a bag is read incrementally; a flight
    log is decoded whole (its decoders need the whole file) and comes as one chunk. Warnings
    (a recovered bag) come in the chunks' `warnings`. Errors are raised when met: a bad cell
    after the chunks before it.
    """
    from bhm_nodes.recordings.flight_logs import detect_log_format, read_flight_log

    file = Path(path)
    _check_options(file, current_sign)
    kind = detect_log_format(file)
    if kind is not None:
        yield read_flight_log(file, instance=instance, kind=kind)
        return
    if instance != 0:
        msg = (f'{file}: battery instance {instance} asked for, but a CSV or a bag holds one '
               'battery (instance 0); the instance selects a battery in a flight log')
        raise RecordingError(msg)
    if _is_bag(file):
        yield from iter_bag(file, topic=topic, truth_topic=truth_topic, chunk_rows=chunk_rows)
    else:
        yield from iter_csv(file, current_sign=current_sign, chunk_rows=chunk_rows)


def read_recording(path: str | Path, *, topic: str | None = DEFAULT_TOPIC,
                   truth_topic: str | None = None, current_sign: str = 'discharge-positive',
                   instance: int = 0) -> Recording:
    """Read a CSV, a bag or a flight log into a `Recording` (see the module docstring).

    `current_sign` applies to CSV files only; bags carry `BatteryState`, whose current is
    negative when discharging by definition, and flight logs log it positive. `instance` picks
    the battery of a PX4 ULog or ArduPilot DataFlash log (`bhm_nodes.recordings`), recognised
    from the file's first bytes; a CSV or a bag holds one battery, instance 0. `topic` and
    `truth_topic` apply to bags (see `iter_bag`).
    """
    return Recording.join(list(iter_recording(path, topic=topic, truth_topic=truth_topic,
                                              current_sign=current_sign, instance=instance)))


def read_csv(path: Path, *, current_sign: str = 'discharge-positive') -> Recording:
    """Read a CSV time series; every non-numeric cell is reported with its line number."""
    return Recording.join(list(iter_csv(path, current_sign=current_sign)))


def iter_csv(path: Path, *, current_sign: str = 'discharge-positive',
             chunk_rows: int = CHUNK_ROWS) -> Iterator[Recording]:
    """`read_csv` in chunks of at most `chunk_rows` rows."""
    sign = -1.0 if current_sign == 'discharge-negative' else 1.0
    n_rows = 0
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
            index = [(c, header.index(c)) for c in wanted]
            block = np.empty((chunk_rows, len(wanted)))
            n = 0
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                for j, (name, col) in enumerate(index):
                    try:
                        block[n, j] = float(row[col])
                    except (IndexError, ValueError) as err:
                        cell = row[col] if col < len(row) else '<missing>'
                        msg = f'{path}:{line_no}: column {name} is not a number: {cell!r}'
                        raise RecordingError(msg) from err
                n += 1
                if n == chunk_rows:
                    yield _csv_chunk(block, wanted, sign, path)
                    n_rows += n
                    block = np.empty((chunk_rows, len(wanted)))
                    n = 0
            if n or not n_rows:
                n_rows += n
                if not n_rows:
                    msg = f'{path}: no data rows after the header'
                    raise RecordingError(msg)
                yield _csv_chunk(block[:n], wanted, sign, path)
    except (OSError, UnicodeDecodeError) as err:
        msg = f'cannot read CSV {str(path)!r}: {err}'
        raise RecordingError(msg) from err


def _csv_chunk(block: FloatArray, names: list[str], sign: float, path: Path) -> Recording:
    columns = {name: block[:, j].copy() for j, name in enumerate(names)}
    return Recording(time_s=columns['time_s'], voltage_v=columns['voltage_v'],
                     current_a=sign * columns['current_a'],
                     temperature_c=columns.get('temperature_c'),
                     soc_true=columns.get('soc_true'), source=str(path))


def stamp_to_s(stamp: Any) -> float:
    """Seconds of a `builtin_interfaces/Time` (rosbags or rclpy object)."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def read_bag(path: Path, *, topic: str | None = DEFAULT_TOPIC,
             truth_topic: str | None = None) -> Recording:
    """Read `BatteryState` messages on `topic` (and on the truth topic, if any) from a bag."""
    return Recording.join(list(iter_bag(path, topic=topic, truth_topic=truth_topic)))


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


def check_bag_topic(reader: BagReader, topic: str, *, after: bool = False) -> None:
    """Raise a `RecordingError` naming the bag's topics if `topic` is not `BatteryState` in it.

    Checked on opening a finished bag; for a recovered one, `after` reading its messages.
    """
    if reader.topics_known == after:
        return
    topics = reader.topics
    if topic not in topics:
        where = (f'{reader.recovered}: no complete record' if reader.recovered
                 else f'{reader.path}:')
        msg = (f'{where} no topic {topic!r}; the bag has '
               f'{", ".join(f"{t} ({m})" for t, m in topics.items()) or "no topics"}')
        raise RecordingError(msg)
    if topics[topic] != BATTERY_STATE:
        msg = f'{reader.path}: topic {topic!r} carries {topics[topic]}, expected {BATTERY_STATE}'
        raise RecordingError(msg)


# Battery rows held back from a chunk: the truth message of a row may follow it in the bag.
_TRUTH_LAG_ROWS = 64


def iter_bag(path: Path, *, topic: str | None = DEFAULT_TOPIC, truth_topic: str | None = None,
             chunk_rows: int = CHUNK_ROWS) -> Iterator[Recording]:
    """`BatteryState` messages on `topic` (and the truth topic's) from a bag, in chunks of at
    most `chunk_rows` rows.

    `topic` None finds the battery topic (`find_battery_topic`). `truth_topic` None is the one
    beside `topic` (`truth_topic_for`), and may be missing; a truth topic named explicitly
    must be there. The truth of a row is the truth topic's `percentage` with the same stamp,
    wherever it is in the bag within `_TRUTH_LAG_ROWS` rows of the row.
    """
    chunk_rows = max(chunk_rows, 1)
    n_rows = 0
    try:
        with BagReader(path, store=typestore()) as reader:
            if topic is None:
                topic = find_battery_topic(reader.topics, path)
            check_bag_topic(reader, topic)
            truth_name = truth_topic_for(topic) if truth_topic is None else truth_topic
            if truth_topic is not None and reader.topics_known:
                _check_truth_topic(reader.topics, truth_topic, path)

            def truth_of_chunk() -> dict[float, float] | None:
                return truth if reader.topics.get(truth_name) == BATTERY_STATE else None
            rows: list[tuple[float, float, float, float]] = []
            truth: dict[float, float] = {}
            # An unfinished bag's topics are known as they come: ask for the truth anyway.
            wanted = ((topic, truth_name) if reader.topics.get(truth_name, BATTERY_STATE)
                      == BATTERY_STATE else (topic,))
            for name, log_ns, m in reader.messages(wanted):
                t = stamp_to_s(m.header.stamp)
                if name == truth_name and name != topic:
                    truth[t] = float(m.percentage)
                    continue
                if t == 0.0:
                    t = log_ns * 1e-9
                rows.append((t, m.voltage, -m.current, m.temperature))
                if len(rows) >= chunk_rows + _TRUTH_LAG_ROWS:
                    chunk, rows = rows[:chunk_rows], rows[chunk_rows:]
                    n_rows += len(chunk)
                    yield _bag_chunk(chunk, truth_of_chunk(), path)
            check_bag_topic(reader, topic, after=True)
            if truth_topic is not None and not reader.topics_known:
                _check_truth_topic(reader.topics, truth_topic, path)
            n_rows += len(rows)
            if not n_rows:
                msg = f'{reader.recovered or path}: topic {topic!r} has no messages'
                raise RecordingError(msg)
            while rows:
                chunk, rows = rows[:chunk_rows], rows[chunk_rows:]
                last = _bag_chunk(chunk, truth_of_chunk(), path)
                if not rows and reader.recovered:
                    last.warnings.append(f'{reader.recovered}; the last sample at '
                                         f'{last.time_s[-1]:.3f} s')
                yield last
    except RecordingError:
        raise
    except Exception as err:  # rosbags raises many types for a damaged file
        msg = f'cannot read bag {str(path)!r}: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err


def _check_truth_topic(topics: dict[str, str], truth_topic: str, path: Path) -> None:
    if topics.get(truth_topic) != BATTERY_STATE:
        carries = (f'carries {topics[truth_topic]}' if truth_topic in topics
                   else 'is not in the bag')
        msg = (f'{path}: truth topic {truth_topic!r} {carries}; expected '
               f'{BATTERY_STATE} (the true SOC in percentage)')
        raise RecordingError(msg)


def _bag_chunk(rows: list[tuple[float, float, float, float]],
               truth: dict[float, float] | None, path: Path) -> Recording:
    data = np.asarray(rows, dtype=float)
    soc_true = None
    if truth is not None:
        soc_true = np.array([truth.pop(t, math.nan) for t in data[:, 0]])
        # Truth older than this chunk has no row left to match.
        for t in [t for t in truth if t < data[-1, 0]]:
            del truth[t]
    return Recording(time_s=data[:, 0], voltage_v=data[:, 1], current_a=data[:, 2],
                     temperature_c=data[:, 3], soc_true=soc_true, source=str(path))
