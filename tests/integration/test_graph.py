"""The three nodes as real processes, fed by the sample bag, observed by a separate subscriber."""
from __future__ import annotations

import math
import os
import time

import numpy as np
from bhm_msgs.msg import EodPrediction, SocEstimate
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.battery import load_battery
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.config.share import packaged_battery_file, sample_bag

from .conftest import Graph, Probe

# Stated tolerance of the EKF on the sample flight (measured 1.9 % RMSE; SOC truth from a richer
# model than the estimator's, see bhm_nodes/sim/truth.py).
SOC_RMSE_TOLERANCE = 0.03


def stamp(msg: object) -> float:
    s = msg.header.stamp  # type: ignore[attr-defined]
    return s.sec + 1e-9 * s.nanosec


def test_replay_estimator_prognoser_on_the_sample_bag(graph: Graph, probe: Probe) -> None:
    for topic, kind in (('/b1/bhm/soc', SocEstimate), ('/b1/bhm/eod', EodPrediction),
                        ('/b1/bhm/battery_state', BatteryState)):
        probe.subscribe(topic, kind, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)
    probe.subscribe('/b1/truth/battery_state', BatteryState)
    graph.start('estimator', 'estimator', {'estimator': 'ekf'})
    graph.start('prognoser', 'prognoser', {'period_s': 20.0})
    probe.wait_for_publishers({'/b1/bhm/soc': 1, '/b1/bhm/eod': 1})
    rate = 25.0
    graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': rate,
                                            'wait_for_subscribers': 1, 'start_delay_s': 1.0})
    recording = read_recording(sample_bag())
    duration = recording.time_s[-1] - recording.time_s[0]
    assert graph.wait('replay', timeout_s=60 + duration / rate) == 0, graph.log('replay')
    n = len(recording)
    probe.wait_for(lambda: len(probe.get('/b1/bhm/soc')) >= n, timeout_s=10)
    time.sleep(1.0)
    socs = probe.get('/b1/bhm/soc')
    assert len(socs) >= 0.98 * n, f'{len(socs)} of {n} estimated; {_debug_counts(probe)}'
    assert graph.procs['estimator'].poll() is None and graph.procs['prognoser'].poll() is None
    # The prognoser yields the CPU to the estimator: every thread of it (the middleware's too)
    # at niceness 10 (its default `nice`), the estimator's as started.
    own = os.getpriority(os.PRIO_PROCESS, 0)
    assert set(thread_niceness(graph.procs['prognoser'].pid)) == {max(10, own)}
    assert set(thread_niceness(graph.procs['estimator'].pid)) == {own}

    truth = {stamp(m): m.percentage for m in probe.get('/b1/truth/battery_state')}
    pairs = np.array([(m.soc, truth[stamp(m)]) for m in socs if stamp(m) in truth])
    # The probe may discover the truth publisher a moment after the replay starts.
    assert len(pairs) >= 0.9 * n
    rmse = math.sqrt(np.mean((pairs[:, 0] - pairs[:, 1]) ** 2))
    assert rmse < SOC_RMSE_TOLERANCE, f'SOC RMSE {rmse:.4f}'
    last = socs[-1]
    assert last.estimator == 'ekf' and last.model == 'thevenin'
    assert len(last.state) == 2 and len(last.covariance) == 4 and last.soc_std > 0
    assert last.header.frame_id == 'b1'

    states = probe.get('/b1/bhm/battery_state')
    assert states and states[-1].percentage == np.float32(last.soc)
    battery = load_battery(packaged_battery_file())
    assert states[-1].capacity == np.float32(battery.capacity_ah)
    assert states[-1].current < 0   # still the ROS convention: discharging

    # Three methods every 20 s of stamps; the prognoser (at niceness 10) may still be at the
    # last set.
    expected = int(duration // 20.0) * 3
    probe.wait_for(lambda: len(probe.get('/b1/bhm/eod')) >= expected - 2, timeout_s=30)
    eods = probe.get('/b1/bhm/eod')
    methods = {m.method for m in eods}
    assert methods == {'unscented', 'voltage_sim_mean_power', 'soc_slope_ema'}
    assert expected - 2 <= len(eods) <= expected + 2
    final = [m for m in eods if m.method == 'voltage_sim_mean_power'][-1]
    assert final.horizon_reached and final.n_simulations == 5   # the 2n+1 state points (Thevenin)
    assert final.rul_lower_s <= final.rul_mean_s <= final.rul_upper_s
    t_end = recording.time_s[-1]
    assert abs(final.eod_mean_s - t_end) < 300.0
    ut = [m for m in eods if m.method == 'unscented'][-1]
    assert ut.n_simulations == 15 and ut.eod_lower_s <= ut.eod_mean_s <= ut.eod_upper_s

    names = {s.name for a in probe.get('/diagnostics') for s in a.status}
    assert {'bhm/b1/estimator', 'bhm/b1/prognoser'} <= names


def thread_niceness(pid: int) -> list[int]:
    """The niceness of each thread of process `pid`."""
    tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    return [os.getpriority(os.PRIO_PROCESS, t) for t in tids]


def _debug_counts(probe: Probe) -> str:
    return f"estimator {probe.estimator_counts('b1')}"
