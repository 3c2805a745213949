"""Recordings: CSV and bag reading, and their error messages (docs/formats.md)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.recordings.recording import RecordingError, read_recording
from bhm_nodes.config.share import sample_bag


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding='utf-8')
    return path


def test_csv_with_extra_and_optional_columns(tmp_path: Path) -> None:
    f = write(tmp_path / 'f.csv', 'time_s,voltage_v,current_a,extra,soc_true\n'
                                  '0.0,24.0,1.5,x,0.9\n0.1,23.9,20.0,y,0.89\n')
    rec = read_recording(f)
    assert rec.time_s.tolist() == [0.0, 0.1]
    assert rec.current_a.tolist() == [1.5, 20.0]
    assert rec.soc_true is not None and rec.soc_true.tolist() == [0.9, 0.89]
    assert rec.temperature_c is None


def test_csv_current_sign_option(tmp_path: Path) -> None:
    f = write(tmp_path / 'f.csv', 'time_s,voltage_v,current_a\n0,24,-20\n')
    assert read_recording(f, current_sign='discharge-negative').current_a.tolist() == [20.0]
    with pytest.raises(RecordingError, match='current_sign must be one of'):
        read_recording(f, current_sign='negative')


def test_csv_missing_column_names_what_is_there_and_what_is_needed(tmp_path: Path) -> None:
    f = write(tmp_path / 'f.csv', 'time_s,volts,current_a\n0,24,20\n')
    with pytest.raises(RecordingError) as err:
        read_recording(f)
    text = str(err.value)
    assert 'missing column(s) voltage_v' in text
    assert 'the header has time_s, volts, current_a' in text


def test_csv_bad_cell_gives_its_line(tmp_path: Path) -> None:
    f = write(tmp_path / 'f.csv', 'time_s,voltage_v,current_a\n0,24,20\n0.1,abc,20\n')
    with pytest.raises(RecordingError, match=r'f.csv:3: column voltage_v is not a number'):
        read_recording(f)


def test_csv_nan_cells_are_kept_for_the_tracker_to_judge(tmp_path: Path) -> None:
    f = write(tmp_path / 'f.csv', 'time_s,voltage_v,current_a\n0,24,20\n0.1,nan,20\n')
    assert np.isnan(read_recording(f).voltage_v[1])


def test_empty_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match='no data rows'):
        read_recording(write(tmp_path / 'e.csv', 'time_s,voltage_v,current_a\n'))
    with pytest.raises(RecordingError, match='does not exist'):
        read_recording(tmp_path / 'nope.csv')


def test_sample_bag_has_sensor_and_truth() -> None:
    rec = read_recording(sample_bag())
    assert len(rec) > 5000
    assert np.all(np.diff(rec.time_s) > 0)
    assert rec.current_a.mean() > 10.0          # discharge positive after the sign flip
    assert rec.soc_true is not None and np.all(np.isfinite(rec.soc_true))
    assert rec.soc_true[0] > rec.soc_true[-1]


def test_bag_as_a_single_mcap_file() -> None:
    mcap = next(sample_bag().glob('*.mcap'))
    assert len(read_recording(mcap)) == len(read_recording(sample_bag()))


def test_bag_without_the_topic(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"no topic '/other'; the bag has /battery/state"):
        read_recording(sample_bag(), topic='/other')


def test_corrupt_bag_gets_a_clear_error(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(sample_bag(), bag)
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:1000] + b'\x00garbage' * 100 + data[-500:])
    with pytest.raises(RecordingError, match='cannot read bag'):
        read_recording(bag)
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(data[: len(data) // 3])   # inside the first chunk: nothing complete
    with pytest.raises(RecordingError, match="unfinished bag .*no complete record no topic"):
        read_recording(truncated)


def test_unfinished_bag_is_read_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    """A recorder killed leaves no metadata.yaml and an MCAP without summary: read what it
    flushed, say so once."""
    ref = read_recording(sample_bag())
    data = next(sample_bag().glob('*.mcap')).read_bytes()
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed.mcap').write_bytes(data[: 2 * len(data) // 3])   # in the second chunk
    rec = read_recording(bag)
    assert 0 < len(rec) < len(ref)
    assert rec.voltage_v.tolist() == ref.voltage_v[:len(rec)].tolist()
    assert rec.soc_true is not None and rec.soc_true.tolist() == ref.soc_true[:len(rec)].tolist()
    assert len(rec.warnings) == 1
    assert 'unfinished bag (no metadata.yaml, an MCAP without its summary)' in rec.warnings[0]
    assert 'dropped' in rec.warnings[0]
    # A finished MCAP whose metadata.yaml is missing reads whole.
    whole = tmp_path / 'no_metadata'
    whole.mkdir()
    (whole / 'no_metadata.mcap').write_bytes(data)
    rec = read_recording(whole)
    assert len(rec) == len(ref) and rec.warnings == []


def test_sqlite3_bag_reads_like_the_mcap_one(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from bhm_nodes.recordings.recording import typestore

    store = typestore()
    out = tmp_path / 'sqlite_bag'
    with AnyReader([sample_bag()], default_typestore=store) as reader, \
            Writer(out, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {}
        for conn in reader.connections:
            conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype, typestore=store)
        for k, (conn, stamp, raw) in enumerate(reader.messages()):
            if k >= 400:
                break
            writer.write(conns[conn.topic], stamp, raw)
    rec = read_recording(out)
    ref = read_recording(sample_bag())
    assert len(rec) == 200
    assert rec.voltage_v.tolist() == ref.voltage_v[:200].tolist()
    assert rec.soc_true is not None
    db3 = next(out.glob('*.db3'))
    assert len(read_recording(db3)) == 200
