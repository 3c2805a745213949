"""`input_location`: two estimators on one shared topic (MAVROS's `/mavros/battery`, remapped),
each taking only its battery's messages, while the two batteries' messages interleave."""
from __future__ import annotations

from typing import Any

import pytest
from bhm_msgs.msg import SocEstimate
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.battery import load_battery
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import SENSOR_QOS
from tests.integration.conftest import Probe

from .checkout_nodes import Processes, wait_for

N = 150                 # samples of each battery, 10 Hz each
BATTERIES = {'id0': (0.9, 12.0), 'id1': (0.4, 5.0)}   # location: (initial SOC, current A)


def interleaved() -> tuple[list[BatteryState], dict[str, list[float]]]:
    """The two batteries' samples alternating on one topic (stamps 50 ms apart), and each
    battery's true SOC at its samples."""
    battery = load_battery(packaged_battery_file())
    model, capacity = battery.model, battery.capacity_ah
    states = {loc: model.initial_state(soc) for loc, (soc, _) in BATTERIES.items()}
    truth: dict[str, list[float]] = {loc: [] for loc in BATTERIES}
    out = []
    for k in range(N):
        for j, (loc, (soc0, current)) in enumerate(BATTERIES.items()):
            x = states[loc]
            msg = BatteryState(voltage=float(model.voltage(x, current)), current=-current,
                               present=True, location=loc)
            msg.header.stamp = conv.s_to_time(1000.0 + 0.1 * k + 0.05 * j)
            out.append(msg)
            truth[loc].append(soc0 - current * 0.1 * k / 3600.0 / capacity)
            states[loc] = model.step(x, current, 0.1)
    return out, truth


def test_two_interleaved_batteries_on_one_topic_are_tracked_apart(
        procs: Processes, probe: Probe) -> None:
    for loc in BATTERIES:
        procs.start(f'estimator_{loc}', 'estimator_node', {'input_location': loc},
                    namespace=f'/{loc}', remap=('battery/state:=/mavros/battery',))
    procs.start('estimator_all', 'estimator_node', {'sample_path': 'rclpy'}, namespace='/all',
                remap=('battery/state:=/mavros/battery',))
    for ns in (*BATTERIES, 'all'):
        probe.subscribe(f'/{ns}/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)
    probe.wait_for_publishers({f'/{ns}/bhm/soc': 1 for ns in (*BATTERIES, 'all')})
    assert wait_for(lambda: probe.node.count_subscribers('/mavros/battery') >= 3, 20.0)
    pub = probe.node.create_publisher(BatteryState, '/mavros/battery', SENSOR_QOS)  # as MAVROS
    samples, truth = interleaved()

    def answered() -> bool:
        return all(probe.get(f'/{ns}/bhm/soc') for ns in (*BATTERIES, 'all'))
    probe.publish_until(lambda: [pub.publish(m) for m in samples[:2]], answered)
    for msg in samples[2:]:
        pub.publish(msg)
        probe.wait_for(lambda: False, 0.003)
    last = {loc: conv.time_to_s(samples[-2 + j].header.stamp)
            for j, loc in enumerate(BATTERIES)}

    def done(loc: str) -> bool:
        got = probe.get(f'/{loc}/bhm/soc')
        return bool(got) and conv.time_to_s(got[-1].header.stamp) == last[loc]
    assert probe.wait_for(lambda: all(done(loc) for loc in BATTERIES), 20.0)

    for loc, (soc0, _) in BATTERIES.items():
        estimates = probe.get(f'/{loc}/bhm/soc')
        # Every estimate answers a sample of this battery, none of the other's.
        stamps = {round(conv.time_to_s(m.header.stamp) - 1000.0, 3) for m in estimates}
        assert all(round(s * 20) % 2 == list(BATTERIES).index(loc) for s in stamps), loc
        assert len(estimates) >= 0.9 * N
        assert estimates[-1].soc == pytest.approx(truth[loc][-1], abs=0.03), loc
        assert all(abs(m.soc - soc0) < 0.06 for m in estimates), loc
        assert estimates[-1].header.frame_id == loc

    def report(ns: str) -> dict[str, Any]:
        return probe.last_values(f'bhm/{ns}/estimator')
    assert probe.wait_for(lambda: all(int(report(loc).get('samples_used', 0)) >= 0.9 * N
                                      for loc in BATTERIES), 10.0)
    for loc in BATTERIES:
        values = report(loc)
        assert values['reinitializations'] == '0', values
        assert values['input_location'] == loc and values['sample_path'] == 'rclpy', values
        assert int(values['samples_other_location']) >= 0.9 * N, values
        assert int(values['samples_used']) + int(values['samples_skipped']) <= N + 2, values
        assert 'sample_path rclpy (the C sample path cannot filter by location)' in \
            procs.log(f'estimator_{loc}')
    # Without input_location the same topic is two batteries mixed: the estimate is not either.
    mixed = probe.get('/all/bhm/soc')
    values = report('all')
    assert (int(values.get('reinitializations', 0)) > 0 or int(values['samples_skipped']) > N
            or abs(mixed[-1].soc - truth['id0'][-1]) > 0.05), values
