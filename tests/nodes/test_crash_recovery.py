"""Fault injection through the real node processes: the recorder and the estimator killed with
SIGKILL mid-flight. Each asserts its recovery figure: the bag loses at most the last 2 s, and the
restarted estimator's SOC error stays within 0.5 % of that of an estimator never stopped."""
from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_nodes.config.share import packaged_battery_file, sample_bag
from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.tracker import Sample, SocEstimate, SocTracker, TrackerConfig
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.ros import conversions as conv
from tests.integration.conftest import Probe

from .checkout_nodes import Processes, wait_for

RATE_HZ = 100.0   # samples published per second of wall time: the 10 Hz flight at 10x


def _stamp(msg: SocEstimateMsg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_sigkill_of_recorder_and_estimator(procs: Processes, probe: Probe,
                                           tmp_path: Path) -> None:
    rec = read_recording(sample_bag())
    assert rec.soc_true is not None
    samples = [Sample(float(t), float(v), float(i)) for t, v, i in
               zip(rec.time_s, rec.voltage_v, rec.current_a)]
    bag = tmp_path / 'bag'
    procs.start('recorder', 'recorder', {'output': str(bag), 'topics': ['/b1/battery/state']})
    estimator_params = {'estimator': 'ekf', 'sample_path': 'rcl'}
    estimator = procs.start('estimator', 'estimator_node', estimator_params)
    probe.subscribe('/b1/bhm/soc', SocEstimateMsg, latched=True)
    pub = probe.node.create_publisher(BatteryState, '/b1/battery/state', QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE))
    assert wait_for(lambda: pub.get_subscription_count() >= 2, 30.0), \
        procs.log('recorder') + procs.log('estimator')
    time.sleep(0.5)   # the matches seen from the other side too
    published_wall: list[float] = []

    def publish(ks: range) -> None:
        start = time.monotonic()
        for n, k in enumerate(ks):
            delay = start + n / RATE_HZ - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.publish(conv.battery_state_from_sample(samples[k]))
            published_wall.append(time.monotonic())

    n_before = 300
    publish(range(n_before))
    time.sleep(0.2)
    t_kill = time.monotonic()
    for name in ('recorder', 'estimator'):
        os.kill(procs.procs[name].pid, signal.SIGKILL)
    for name in ('recorder', 'estimator'):
        assert procs.procs[name].wait(timeout=10) == -signal.SIGKILL
    assert estimator.returncode == -signal.SIGKILL

    # The bag as the killed recorder left it: no metadata.yaml, an MCAP without summary.
    assert not (bag / 'metadata.yaml').exists()
    recorded = read_recording(bag, topic='/b1/battery/state')
    assert len(recorded.warnings) == 1 and 'unfinished bag' in recorded.warnings[0]
    assert recorded.voltage_v.tolist() == rec.voltage_v[:len(recorded)].tolist()
    lost_s = t_kill - published_wall[len(recorded) - 1]
    assert lost_s <= 2.0, (lost_s, len(recorded))

    # The estimator restarted where it was saved.
    state_file = tmp_path / 'ros_home' / 'bhm' / 'b1' / 'estimator.json'
    assert state_file.is_file()
    procs.start('estimator', 'estimator_node', estimator_params)
    assert wait_for(lambda: 'estimator ekf' in procs.log('estimator'), 30.0), \
        procs.log('estimator')
    # The samples of the downtime are lost to it, as many as a live 10 Hz battery sends in
    # that time (the flight plays at 10x here to keep the test short; the downtime does not).
    # The killed readers stay matched until their lease ends: the new one is there when it
    # answers (a sample sent again is a duplicate to it, skipped).
    k_back = n_before + round((time.monotonic() - t_kill) * 10.0)
    answered = False
    for _ in range(40):
        pub.publish(conv.battery_state_from_sample(samples[k_back]))
        if wait_for(lambda: any(abs(_stamp(m) - samples[k_back].t_s) < 1e-6
                                for m in probe.get('/b1/bhm/soc')), 0.25):
            answered = True
            break
    assert answered, procs.log('estimator')
    k_back += 1
    n_after = 200
    publish(range(k_back, k_back + n_after))
    t_back = samples[k_back].t_s
    assert wait_for(lambda: any(_stamp(m) >= samples[k_back + n_after - 1].t_s - 1e-6
                                for m in probe.get('/b1/bhm/soc')), 10.0), procs.log('estimator')
    assert 'resumed from' in procs.log('estimator'), procs.log('estimator')

    truth = dict(zip(rec.time_s.tolist(), rec.soc_true.tolist()))
    after = [(m.soc, truth[_stamp(m)]) for m in probe.get('/b1/bhm/soc')
             if _stamp(m) >= t_back - 1e-6 and _stamp(m) in truth]
    print(f'lost {lost_s:.2f} s of the bag; back after {k_back - n_before} samples')
    assert len(after) >= 0.9 * n_after
    node_rmse = math.sqrt(np.mean([(s - q) ** 2 for s, q in after]))
    # An estimator never stopped, over every sample, on the same samples after the restart.
    tracker = SocTracker(load_battery(packaged_battery_file()), TrackerConfig(estimator='ekf'))
    never_stopped = [tracker.update(s) for s in samples[:k_back + n_after]]
    ref = [(e.soc, truth[e.t_s]) for e in never_stopped[k_back:]
           if isinstance(e, SocEstimate)]
    ref_rmse = math.sqrt(np.mean([(s - q) ** 2 for s, q in ref]))
    assert abs(node_rmse - ref_rmse) < 0.005, (node_rmse, ref_rmse)


def test_recorder_output_it_cannot_create_is_one_line(private_ros: None, tmp_path: Path) -> None:
    import subprocess
    import sys

    from .checkout_nodes import REPO

    (tmp_path / 'file').write_text('')
    out = subprocess.run(
        [sys.executable, '-m', 'bhm_nodes.ros.recorder', '--ros-args', '-p',
         f'output:={tmp_path / "file" / "bag"}'], cwd=REPO, capture_output=True, text=True,
        timeout=60)
    assert out.returncode == 1
    lines = (out.stdout + out.stderr).strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in out.stderr, out.stderr
    assert "cannot record: parameter 'output': cannot create the bag" in lines[0]
    assert f"{str(tmp_path / 'file')!r} is a file, not a directory" in lines[0]


def test_recorder_bag_it_may_not_write_is_one_line(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.rosbag2 import Writer

    from bhm_nodes.ros.common import ConfigError
    from bhm_nodes.ros.recorder import open_bag

    def refused(self: Writer) -> None:   # what a directory of another user gives (not root)
        raise PermissionError(13, 'Permission denied', str(self.path))
    monkeypatch.setattr(Writer, 'open', refused)
    with pytest.raises(ConfigError) as err:
        open_bag(tmp_path / 'bag')
    assert str(err.value) == (f"parameter 'output': cannot create the bag "
                              f"{str(tmp_path / 'bag')!r}: Permission denied")
