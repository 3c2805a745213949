"""Two batteries in their own namespaces, and the aircraft-level summary."""
from __future__ import annotations

import subprocess
from pathlib import Path

from bhm_msgs.msg import EodPrediction
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rosbags.highlevel import AnyReader

from bhm_nodes.recordings.recording import read_recording, typestore
from bhm_nodes.config.share import sample_bag, share_file
from bhm_nodes.ros import conversions as conv

from .conftest import BIN, Graph, Probe


def test_two_batteries_and_the_aircraft_summary(ros_env: dict[str, str], tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = subprocess.run(
        [str(BIN / 'bhm-launch'), str(share_file('config', 'launch_two_batteries.yaml')),
         '--set', f'recorder.output={bag}', '--set', 'replay.rate=20.0'],
        env=ros_env, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    n = len(read_recording(sample_bag()))
    with AnyReader([bag], default_typestore=typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        conns = [c for c in reader.connections if c.topic == '/bhm/aircraft/eod']
        summary = [reader.deserialize(raw, c.msgtype)
                   for c, _, raw in reader.messages(connections=conns)]
        eod_conns = [c for c in reader.connections if c.topic in ('/b1/bhm/eod', '/b2/bhm/eod')]
        # Every prediction of the summary's method: battery -> EOD times (mean, lower, upper).
        eods: dict[str, list[tuple[float, float, float]]] = {'b1': [], 'b2': []}
        for c, _, raw in reader.messages(connections=eod_conns):
            m = reader.deserialize(raw, c.msgtype)
            if m.method == 'unscented':
                t = conv.time_to_s(m.header.stamp)
                eods[c.topic.split('/')[1]].append(
                    (t + m.rul_mean_s, t + m.rul_lower_s, t + m.rul_upper_s))
        diag_conns = [c for c in reader.connections if c.topic == '/diagnostics']
        names = {s.name for c, _, raw in reader.messages(connections=diag_conns)
                 for s in reader.deserialize(raw, c.msgtype).status}
    for battery in ('b1', 'b2'):
        assert counts[f'/{battery}/bhm/soc'] >= 0.9 * n, counts
        assert counts[f'/{battery}/bhm/eod'] > 10
    assert len(summary) > 10
    late = summary[len(summary) // 2:]
    # b2 has the higher cut-off: it runs out first and limits the aircraft.
    assert all(m.header.frame_id == 'b2' for m in late), [m.header.frame_id for m in late]
    assert all(m.rul_lower_s <= m.rul_mean_s <= m.rul_upper_s for m in late)
    # Each summary is made of the batteries' own predictions: its EOD is one of the limiting
    # battery's, its bounds bounds of some battery, counted from its stamp (0 once past).
    for m in summary:
        assert m.method == 'aircraft_min(unscented)'
        t = conv.time_to_s(m.header.stamp)
        mine = eods[m.header.frame_id]
        everyone = eods['b1'] + eods['b2']
        assert min(abs(m.rul_mean_s - max(e[0] - t, 0.0)) for e in mine) < 1e-3, m
        assert min(abs(m.rul_lower_s - max(e[1] - t, 0.0)) for e in everyone) < 1e-3, m
        assert min(abs(m.rul_upper_s - max(e[2] - t, 0.0)) for e in everyone) < 1e-3, m
    assert {'bhm/b1/estimator', 'bhm/b2/estimator', 'bhm/b1/prognoser', 'bhm/b2/prognoser',
            'bhm/aircraft'} <= names


def test_the_aircraft_diagnostics_say_when_every_battery_fell_silent(graph: Graph,
                                                                    probe: Probe) -> None:
    probe.subscribe('/diagnostics', DiagnosticArray)
    pub = probe.node.create_publisher(EodPrediction, '/b1/bhm/eod', 10)
    graph.start('aircraft', 'aircraft_summary', {'batteries': ['/b1', '/b2'],
                                                 'silence_timeout_s': 1.5,
                                                 'diagnostics_period_s': 0.2})
    probe.wait_for(lambda: pub.get_subscription_count() >= 1, timeout_s=20)
    msg = EodPrediction(method='unscented', rul_mean_s=300.0, rul_lower_s=250.0,
                        rul_upper_s=350.0, horizon_reached=True)
    msg.header.stamp.sec = 100
    pub.publish(msg)

    def aircraft() -> list[DiagnosticStatus]:
        return probe.statuses('bhm/aircraft')

    assert probe.wait_for(lambda: any('limited by b1' in s.message for s in aircraft()), 10)
    assert probe.wait_for(lambda: aircraft()[-1].level == DiagnosticStatus.ERROR, 10)
    last = aircraft()[-1]
    assert last.message.startswith('no prediction from any battery for '), last.message
    assert 'limited by b1: RUL 300 s' in last.message
    assert graph.procs['aircraft'].poll() is None
