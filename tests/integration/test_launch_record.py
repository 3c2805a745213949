"""The launch script running the sample graph, and the recorder's bag (the `make demo` path)."""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.battery import load_battery
from bhm_nodes.recordings.recording import read_recording, typestore
from bhm_nodes.config.share import packaged_battery_file, sample_bag, share_file
from bhm_nodes.evaluation.bag_summary import summarize_bag

from .conftest import BIN, Graph, Probe


def topic_counts(bag: Path) -> dict[str, int]:
    with AnyReader([bag], default_typestore=typestore()) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def test_launch_runs_the_sample_graph_and_records_it(ros_env: dict[str, str],
                                                     tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = subprocess.run(
        [str(BIN / 'bhm-launch'), str(share_file('config', 'launch_sample.yaml')),
         '--set', f'recorder.output={bag}', '--set', 'replay.rate=25.0'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    assert '[replay] ' in out and '[estimator] ' in out and '[recorder] ' in out
    assert 'replay exited with code 0: shutting down' in out
    counts = topic_counts(bag)
    n = len(read_recording(sample_bag()))
    assert counts['/b1/battery/state'] == n
    assert counts['/b1/truth/battery_state'] == n
    assert counts['/b1/bhm/soc'] >= 0.98 * n
    assert counts['/b1/bhm/battery_state'] == counts['/b1/bhm/soc']
    assert counts['/b1/bhm/eod'] >= 40 and counts['/diagnostics'] > 0
    summary = summarize_bag(bag, namespace='/b1',
                            v_eod_v=load_battery(packaged_battery_file()).v_eod_v)
    assert summary.soc_rmse < 0.03
    assert abs(summary.eod_true_s - (read_recording(sample_bag()).time_s[-1]
                                     - read_recording(sample_bag()).time_s[0])) < 2.0
    assert set(summary.predictions) == {'unscented', 'voltage_sim_mean_power', 'soc_slope_ema'}
    assert 'lambda 0.50' in summary.format()
    # rosbag2's metadata for Jazzy, with the QoS the publishers offered (as discovery reports
    # them: history unknown, infinite durations).
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy'
    offered = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
               for t in info['topics_with_message_count']}
    [replay] = offered['/b1/battery/state']
    assert (replay['reliability'], replay['durability']) == ('reliable', 'volatile')
    [soc] = offered['/b1/bhm/soc']
    assert (soc['reliability'], soc['durability']) == ('reliable', 'transient_local')
    assert soc['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert all(profiles for profiles in offered.values())


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_recorder_closes_a_valid_bag_on_a_signal_and_loses_nothing(
        graph: Graph, tmp_path: Path, sig: signal.Signals) -> None:
    bag = tmp_path / 'rec'
    rec = graph.start('recorder', 'recorder', {'output': str(bag)})
    graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': 100.0,
                                            'start_delay_s': 3.0})
    assert graph.wait('replay', timeout_s=60) == 0, graph.log('replay')
    rec.send_signal(sig)
    assert rec.wait(timeout=15) == 0, graph.log('recorder')
    assert 'closed' in graph.log('recorder')
    counts = topic_counts(bag)
    n = len(read_recording(sample_bag()))
    assert counts['/b1/battery/state'] == n and counts['/b1/truth/battery_state'] == n
    # The bag replays: its battery/state reads back as the original recording.
    replayed = read_recording(bag, topic='/b1/battery/state')
    assert replayed.voltage_v.tolist() == read_recording(sample_bag()).voltage_v.tolist()


def test_a_replay_at_rate_0_is_recorded_whole(graph: Graph, tmp_path: Path) -> None:
    """Rate 0 goes as fast as the recorder (reliable, keep-all) takes the messages: every one is
    recorded, and the flight's 14 360 messages take seconds, not one heartbeat period (3 s)
    per few dozen as when the replay waited for acknowledgements every 50 messages."""
    bag = tmp_path / 'rec'
    rec = graph.start('recorder', 'recorder', {'output': str(bag)})
    graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': 0.0,
                                            'wait_for_subscribers': 1, 'start_delay_s': 2.0})
    assert graph.wait('replay', timeout_s=90) == 0, graph.log('replay')
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=15) == 0, graph.log('recorder')
    original = read_recording(sample_bag())
    counts = topic_counts(bag)
    n = len(original)
    assert counts['/b1/battery/state'] == n and counts['/b1/truth/battery_state'] == n, counts
    recorded = read_recording(bag, topic='/b1/battery/state')
    assert recorded.time_s.tolist() == original.time_s.tolist()
    assert recorded.voltage_v.tolist() == original.voltage_v.tolist()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_messages_stream_leaves_a_valid_bag_with_no_gap(
        graph: Graph, probe: Probe, tmp_path: Path, sig: signal.Signals) -> None:
    """Stopped in the middle of a flight: the bag opens and holds the flight's first messages,
    every one of them up to where it stopped, at least all that another subscriber had by then."""
    bag = tmp_path / 'rec'
    probe.subscribe('/b1/battery/state', BatteryState)
    rec = graph.start('recorder', 'recorder', {'output': str(bag)})
    graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': 20.0,
                                            'wait_for_subscribers': 2, 'start_delay_s': 2.0})
    assert probe.wait_for(lambda: len(probe.get('/b1/battery/state')) >= 400, timeout_s=60)
    seen = len(probe.get('/b1/battery/state'))
    rec.send_signal(sig)
    assert rec.wait(timeout=15) == 0, graph.log('recorder')
    assert graph.procs['replay'].poll() is None   # the flight was still streaming
    original = read_recording(sample_bag())
    recorded = read_recording(bag, topic='/b1/battery/state')
    k = len(recorded.voltage_v)
    assert seen <= k < len(original.voltage_v)
    assert recorded.voltage_v.tolist() == original.voltage_v[:k].tolist()
    assert recorded.time_s.tolist() == original.time_s[:k].tolist()
    counts = topic_counts(bag)
    assert abs(counts['/b1/truth/battery_state'] - k) <= 50   # the two topics stop together


def test_recorder_refuses_to_overwrite(ros_env: dict[str, str], tmp_path: Path) -> None:
    result = subprocess.run([str(BIN / 'recorder'), '--ros-args', '-p', f'output:={tmp_path}'],
                            env=ros_env, capture_output=True, text=True, timeout=30)
    assert result.returncode == 1
    assert 'exists already' in result.stderr + result.stdout
