"""Faults injected into one running estimator process: a stamp 10^6 s ahead, bursts of
+-10^9 A, two days without samples, a current in mA, stamps in ms, a stream in reverse order
and a flipped current sign.

Every fault is refused and counted by kind in the diagnostics, or bridged; the SOC is back
within 2 % of the truth after 60 s of good samples (stamps) and the node keeps estimating; the
unit and sign faults make the diagnostics ERROR with the reason, which clears when the input is
good again. The samples are a simulated flight of the packaged battery (5 Hz stamps, a load
stepping every second), published in chunks, each once the last is answered. And
sensor_replay refuses a recording whose current sign the voltage contradicts.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from bhm_msgs.msg import SocEstimate
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.core.battery import load_battery
from bhm_nodes.models import simulate
from bhm_nodes.ros import conversions as conv
from tests.integration.conftest import Probe

from .checkout_nodes import Processes

NAME = 'bhm/b1/estimator'
DT_S = 0.2
DAYS_S = 2 * 86400.0


class Flight:
    """The battery flown from rest: every sample's stamp, voltage, current and true SOC."""

    def __init__(self) -> None:
        self.battery = load_battery(packaged_battery_file())
        self.x = self.battery.model.initial_state(0.95)
        self.t = 1000.0
        self.k = 0

    def fly(self, seconds: float) -> list[tuple[float, float, float, float]]:
        model, capacity = self.battery.model, self.battery.capacity_ah
        n = int(round(seconds / DT_S))
        steps = (self.k + np.arange(n)) // int(round(1.0 / DT_S))   # a new load every second
        current = np.where(steps % 2, 2.0, 0.5) * capacity
        sim = simulate(model, self.x, DT_S, current_a=current)
        rows = [(self.t + DT_S * j, float(sim.voltage_v[j]), float(current[j]),
                 float(model.soc(sim.states[j]))) for j in range(n)]
        self.x, self.t, self.k = sim.states[-1], self.t + DT_S * n, self.k + n
        return rows

    def rest(self, seconds: float) -> None:
        self.x = simulate(self.battery.model, self.x, seconds / 100.0,
                          current_a=np.zeros(100)).states[-1]
        self.t += seconds


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 10 ** 9 + int(stamp.nanosec)


def message(t: float, v: float, i: float) -> BatteryState:
    msg = BatteryState(voltage=v, current=conv.DISCHARGE_SIGN * i, present=True)
    msg.header.stamp = conv.s_to_time(t)
    return msg


class Feed:
    """Publishes rows to the estimator, a chunk at a time, each once the good ones are
    answered (its subscription is best effort: a burst could overflow a socket buffer)."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = probe.node.create_publisher(BatteryState, '/b1/battery/state', qos)
        self.expected = 0
        self.truth: dict[int, float] = {}   # true SOC by stamp (ns)

    def send(self, rows: list[tuple[float, float, float, float]], *, answered: int | None = None,
             chunk: int = 200) -> None:
        """Publish `rows` (t, v, i, true SOC); `answered` of them are answered (default all)."""
        for t, _, _, soc in rows:
            self.truth[stamp_ns(conv.s_to_time(t))] = soc
        for start in range(0, len(rows), chunk):
            for t, v, i, _ in rows[start:start + chunk]:
                self.pub.publish(message(t, v, i))
            if answered is None:
                self.expected += len(rows[start:start + chunk])
                self.wait()
        if answered is not None:
            self.expected += answered
            self.wait()

    def wait(self) -> None:
        assert self.probe.wait_for(lambda: len(self.probe.get('/b1/bhm/soc')) >= self.expected,
                                   20.0), (self.expected, self.probe.estimator_counts('b1'))

    def worst_error(self, since_s: float) -> float:
        """The worst |SOC - truth| of the estimates stamped from `since_s` on."""
        errors = [abs(m.soc - self.truth[stamp_ns(m.header.stamp)])
                  for m in self.probe.get('/b1/bhm/soc')
                  if stamp_ns(m.header.stamp) >= since_s * 1e9]
        assert errors
        return max(errors)


def diagnostics(probe: Probe, condition: Any) -> dict[str, str]:
    assert probe.wait_for(lambda: condition(probe.last_values(NAME)), 10.0), \
        probe.last_values(NAME)
    return probe.last_values(NAME)


def last_status(probe: Probe) -> Any:
    return probe.statuses(NAME)[-1]


def test_every_fault_is_refused_or_bridged_and_the_estimate_recovers(
        procs: Processes, probe: Probe) -> None:
    procs.start('estimator', 'estimator_node', {'diagnostics_period_s': 0.2})
    probe.subscribe('/b1/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)
    probe.wait_for_publishers({'/b1/bhm/soc': 1})
    feed = Feed(probe)
    assert probe.wait_for(lambda: feed.pub.get_subscription_count() >= 1, 20.0)
    flight = Flight()
    first = flight.fly(30.0)
    probe.publish_until(lambda: feed.pub.publish(message(*first[0][:3])),
                        lambda: len(probe.get('/b1/bhm/soc')) >= 1)
    feed.expected = 1
    feed.truth[stamp_ns(conv.s_to_time(first[0][0]))] = first[0][3]
    feed.send(first[1:])
    diagnostics(probe, lambda d: d.get('input_windows_judged', '0') != '0')
    assert feed.worst_error(first[0][0] + 20.0) < 0.02
    assert last_status(probe).level == DiagnosticStatus.OK

    # A stamp 10^6 s ahead, then three samples of +-10^9 A: refused, counted by kind.
    rows = flight.fly(70.0)
    bad = [(rows[0][0] + 1e6, *rows[0][1:])] + [(t, v, i * 1e9 / abs(i) * (-1) ** k, s)
                                                 for k, (t, v, i, s) in enumerate(rows[1:4])]
    feed.send(bad, answered=0)
    feed.send(rows[4:])
    values = diagnostics(probe, lambda d: d.get('skipped_implausible_current') == '3')
    assert values['skipped_stamp_jumping_ahead'] == '1'
    assert values['reinitializations'] == '0'
    assert feed.worst_error(rows[4][0] + 60.0) < 0.02

    # Two days unrecorded: a run of the new stamps re-anchors the clock, the estimator
    # restarts from the voltage of the rested battery.
    flight.rest(DAYS_S)
    rows = flight.fly(70.0)
    feed.send(rows, answered=len(rows) - 4)
    values = diagnostics(probe, lambda d: d.get('skipped_stamp_jumping_ahead') == '5')
    assert values['reinitializations'] == '1'
    assert feed.worst_error(rows[0][0] + 60.0) < 0.02

    # The current in mA: refused (implausible) and, window by window, told as ERROR.
    rows = flight.fly(25.0)
    feed.send([(t, v, 1000.0 * i, s) for t, v, i, s in rows], answered=0)
    values = diagnostics(probe, lambda d: 'in mA' in d.get('input_problem', ''))
    assert last_status(probe).level == DiagnosticStatus.ERROR
    assert 'in mA' in last_status(probe).message
    # Stamps in ms (each 0.2 s step stamped as 200 s): gaps, and ERROR.
    rows = flight.fly(20.0)
    t0 = rows[0][0]
    rows = [(t0 + 1000.0 * (t - t0), v, i, s) for t, v, i, s in rows]
    flight.t = rows[-1][0] + DT_S
    feed.send(rows, answered=len(rows))
    values = diagnostics(probe, lambda d: 'in ms' in d.get('input_problem', ''))
    # A stream in reverse order: all but its first refused, and ERROR.
    rows = flight.fly(30.0)
    feed.send(rows[::-1], answered=1)
    values = diagnostics(probe, lambda d: 'reverse order' in d.get('input_problem', ''))
    assert last_status(probe).level == DiagnosticStatus.ERROR
    # The sign flipped: estimated, but the voltage contradicts it: ERROR with the reason.
    rows = flight.fly(40.0)
    feed.send([(t, v, -i, s) for t, v, i, s in rows], answered=len(rows))
    values = diagnostics(probe, lambda d: 'wrong current sign' in d.get('input_problem', ''))
    assert 'BatteryState current is negative when discharging' in values['input_problem']
    assert last_status(probe).level == DiagnosticStatus.ERROR
    # Good input again: the ERROR clears, the node never stopped.
    rows = flight.fly(40.0)
    feed.send(rows)
    diagnostics(probe, lambda d: d.get('input_problem') == '')
    assert procs.procs['estimator'].poll() is None


def test_sensor_replay_refuses_a_recording_with_the_wrong_sign(procs: Processes,
                                                               tmp_path: Path) -> None:
    rows = Flight().fly(30.0)
    csv = tmp_path / 'flipped.csv'
    csv.write_text('time_s,voltage_v,current_a\n' + ''.join(
        f'{t:.3f},{v:.5f},{-i:.5f}\n' for t, v, i, _ in rows), encoding='utf-8')
    proc = procs.start('replay', 'sensor_replay', {'file': str(csv)})
    assert proc.wait(timeout=30) == 1
    log = procs.log('replay')
    assert 'wrong current sign' in log and "parameter 'current_sign' discharge-negative" in log
