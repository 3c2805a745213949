"""Reading the messages of a rosbag2 bag in log order, including a bag its recorder never closed.

A recorder killed (SIGKILL, power loss) leaves an MCAP file without its summary and footer, and
a bag directory without `metadata.yaml`; rosbags cannot open either. `BagReader` then reads the
MCAP's records from the start, as a stream, up to the last complete record: every chunk that
was flushed is recovered, the incomplete tail is dropped, and `recovered` says so in one line.
A finished bag (MCAP or sqlite3, a directory or a single file) is read through rosbags.
"""
from __future__ import annotations

import io
import os
from pathlib import Path
from types import TracebackType
from typing import Any, Collection, Iterator

from rosbags.highlevel import AnyReader
from rosbags.typesys.store import Typestore

MCAP_MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = 9   # opcode (1 byte) and length (8 bytes, little endian)


def _finished(mcap: Path) -> bool:
    """True when the MCAP file ends with its footer's magic (its writer closed it)."""
    with mcap.open('rb') as handle:
        size = os.fstat(handle.fileno()).st_size
        if size < 2 * len(MCAP_MAGIC):
            return False
        handle.seek(size - len(MCAP_MAGIC))
        return handle.read() == MCAP_MAGIC


def _complete_prefix(mcap: Path) -> tuple[int, int]:
    """The end offset of the last complete top-level record, and the file size."""
    with mcap.open('rb') as handle:
        size = os.fstat(handle.fileno()).st_size
        pos = len(MCAP_MAGIC)
        while pos + _RECORD_HEAD <= size:
            handle.seek(pos)
            head = handle.read(_RECORD_HEAD)
            end = pos + _RECORD_HEAD + int.from_bytes(head[1:], 'little')
            if end > size:
                break
            pos = end
        return min(pos, size), size


class _Prefix(io.RawIOBase):
    """The first `end` bytes of a file, as a stream (the mcap reader then ends cleanly)."""

    def __init__(self, handle: io.BufferedReader, end: int) -> None:
        super().__init__()
        self.handle = handle
        self.left = end

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast('B')
        data = self.handle.read(min(len(view), self.left))
        view[:len(data)] = data
        self.left -= len(data)
        return len(data)


def _mcap_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(path.glob('*.mcap'))
    return [path] if path.suffix == '.mcap' else []


class BagReader:
    """The messages of a bag, finished or not (a context manager).

    `topics` maps each topic to its message type: known on entering for a finished bag, and
    for an unfinished one filled as its records are read (complete once `raw_messages` is
    exhausted). `recovered` is '' for a finished bag, else one line saying what was read.
    """

    def __init__(self, path: Path, *, store: Typestore) -> None:
        self.path = path
        self.store = store
        self.topics: dict[str, str] = {}
        self.recovered = ''
        self._reader: AnyReader | None = None
        self._unfinished: list[Path] = []

    def __enter__(self) -> BagReader:
        files = _mcap_files(self.path)
        no_metadata = self.path.is_dir() and not (self.path / 'metadata.yaml').exists()
        if files and (no_metadata or not all(_finished(f) for f in files)):
            self._unfinished = [f for f in files if not _finished(f)]
            if self._unfinished:
                why = 'no metadata.yaml, ' if no_metadata else ''
                self.recovered = (f'{self.path}: an unfinished bag ({why}an MCAP without its '
                                  'summary)')
            else:   # finished MCAP files, only the metadata.yaml missing: nothing lost
                self._reader = AnyReader(files, default_typestore=self.store)
        else:
            self._reader = AnyReader([self.path], default_typestore=self.store)
        if self._reader is not None:
            self._reader.open()
            self.topics = {c.topic: c.msgtype for c in self._reader.connections}
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def topics_known(self) -> bool:
        """True when `topics` is complete before reading the messages."""
        return self._reader is not None

    def raw_messages(self, topics: Collection[str]) -> Iterator[tuple[str, str, int, bytes]]:
        """`(topic, msgtype, log time ns, CDR bytes)` of the messages on `topics`, in order."""
        if self._reader is not None:
            conns = [c for c in self._reader.connections if c.topic in topics]
            for conn, log_ns, raw in self._reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, log_ns, bytes(raw)
            return
        for file in self._unfinished:
            yield from self._recover(file, topics)

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """`(topic, log time ns, message)` of the messages on `topics`, in order."""
        deserialize = self.store.deserialize_cdr
        for topic, msgtype, log_ns, raw in self.raw_messages(topics):
            yield topic, log_ns, deserialize(raw, msgtype)

    def _recover(self, file: Path, topics: Collection[str]) -> Iterator[tuple[str, str, int,
                                                                               bytes]]:
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        end, size = _complete_prefix(file)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        count = 0
        last_ns = 0
        with file.open('rb') as handle:
            stream = StreamReader(io.BufferedReader(_Prefix(handle, end)))
            records = stream.records
            while True:
                try:
                    record = next(records)
                except (StopIteration, EndOfFile):
                    break
                if isinstance(record, Message):
                    topic, msgtype = channels.get(record.channel_id, ('', ''))
                    if topic in topics:
                        count += 1
                        last_ns = record.log_time
                        yield topic, msgtype, record.log_time, bytes(record.data)
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    msgtype = schemas.get(record.schema_id, '')
                    channels[record.id] = (record.topic, msgtype)
                    self.topics.setdefault(record.topic, msgtype)
        lost = f', the last {size - end} bytes (an incomplete chunk) dropped' if size > end else ''
        self.recovered += (f'; read {file.name} from its records: {count} messages up to log '
                           f'time {last_ns * 1e-9:.3f} s{lost}')
