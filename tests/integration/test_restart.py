"""An estimator killed with SIGKILL mid-flight: the launch script reports it and restarts it, and
the new process, told not to resume from its saved estimate, re-initializes from the voltage
under load (no memory of the old one). Resuming: tests/nodes/test_crash_recovery.py."""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import yaml
from bhm_msgs.msg import SocEstimate
from sensor_msgs.msg import BatteryState

from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.config.share import sample_bag

from .conftest import BIN, Probe


def stamp(msg: object) -> float:
    s = msg.header.stamp  # type: ignore[attr-defined]
    return s.sec + 1e-9 * s.nanosec


class Lines:
    """Collects a process's output lines in a thread."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self.thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line)

    def find(self, pattern: str) -> re.Match[str] | None:
        for line in list(self.lines):
            m = re.search(pattern, line)
            if m:
                return m
        return None

    def text(self) -> str:
        return ''.join(self.lines)


RATE = 20.0   # the replay's speed-up: 300 s of the flight in 15 s, then 418 s after the kill


def test_sigkilled_estimator_is_restarted_and_reinitializes_from_the_voltage(
        ros_env: dict[str, str], probe: Probe, tmp_path: Path) -> None:
    probe.subscribe('/b1/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/b1/truth/battery_state', BatteryState)
    desc = tmp_path / 'graph.yaml'
    desc.write_text(yaml.safe_dump({'nodes': [
        {'name': 'estimator', 'executable': 'estimator', 'namespace': '/b1',
         'parameters': [{'estimator': 'ekf', 'resume': False}], 'on_exit': 'restart',
         'max_restarts': 2},
        {'name': 'replay', 'executable': 'sensor_replay', 'namespace': '/b1',
         'parameters': [{'file': str(sample_bag()), 'rate': RATE, 'wait_for_subscribers': 1,
                         'start_delay_s': 1.0}], 'on_exit': 'shutdown'}]}))
    launch = subprocess.Popen([str(BIN / 'bhm-launch'), str(desc)], env=ros_env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = Lines(launch)
    try:
        rec = read_recording(sample_bag())
        t0 = rec.time_s[0]
        assert probe.wait_for(lambda: out.find(r'estimator \(pid (\d+)\)') is not None, 30.0)
        pid = int(out.find(r'estimator \(pid (\d+)\)').group(1))
        # Mid-flight (300 s in, the pack well below full and under load): kill it.
        assert probe.wait_for(lambda: any(stamp(m) > t0 + 300.0
                                          for m in probe.get('/b1/bhm/soc')[-5:]), 120.0), \
            out.text()
        t_kill = max(stamp(m) for m in probe.get('/b1/bhm/soc'))
        os.kill(pid, signal.SIGKILL)
        assert probe.wait_for(lambda: out.find('restarted as pid') is not None, 30.0), out.text()
        assert out.find(r'estimator was killed by SIGKILL \(exit code -9\)') is not None
        assert launch.wait(timeout=120) == 0, out.text()
    finally:
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)
            launch.wait(timeout=30)
        out.thread.join(timeout=5.0)
        assert launch.stdout is not None
        launch.stdout.close()
    time.sleep(0.5)
    truth = {stamp(m): m.percentage for m in probe.get('/b1/truth/battery_state')}
    after = [(stamp(m), m.soc, truth[stamp(m)]) for m in probe.get('/b1/bhm/soc')
             if stamp(m) > t_kill + 1e-6 and stamp(m) in truth]
    assert len(after) > 1000, out.text()[-3000:]
    t_restart = after[0][0]
    # Back within 8 s of wall time: a new Python process, its imports and discovery.
    assert t_restart - t_kill < 8.0 * RATE, (t_restart - t_kill) / RATE
    settled = np.array([(s, q) for t, s, q in after if t > t_restart + 60.0])
    rmse = math.sqrt(np.mean((settled[:, 0] - settled[:, 1]) ** 2))
    # From the voltage alone, with no memory of the killed process: the polarization is found
    # settled under the load, so the SOC is within the model's bias under load. Offline, the
    # same tracker restarted anywhere from 300 s to 470 s (every 1.5 s) settles to 1.0-6.6 %
    # RMSE, depending on the instant (a live restart adds dropped or late samples under load:
    # 7.7 % seen once); taken as rested, the start would be 13-38 % low and stay ~13 % off.
    assert rmse < 0.10, rmse
