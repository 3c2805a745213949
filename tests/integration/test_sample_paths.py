"""The two sample paths (`sample_path` rcl, the C loops, and rclpy) of the estimator and of the
prognoser publish the same.

Two estimator processes, one per path, get the same BatteryState samples (a slice of the
shipped flight with a NaN, a stamp going backwards and a wrong-unit voltage among them, paced so
that a best-effort subscription loses none) and must answer every good sample with the same
SocEstimate and the same output BatteryState, field for field. The rcl path takes most samples
through the tracker's C step without Python (its diagnostics count them), the rclpy path runs
`process` on each; SOC thresholds inside the flight's SOC range make the warning level (and
the health of the output BatteryState) change on the way, with hysteresis, in both. Likewise
two prognosers fed the same estimates (a malformed one among them) publish the same
predictions.
"""
from __future__ import annotations

import math
import time
from typing import Any

from bhm_msgs.msg import SocEstimate
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.tracker import Sample
from bhm_nodes.core.tracker import SocEstimate as SocEstimateCore
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.config.share import sample_bag
from bhm_nodes.ros import conversions as conv

from .conftest import Graph, Probe

PATHS = ('rcl', 'rclpy')
N_GOOD = 300
BAD_AT = (41, 82, 123)   # where samples() puts the bad ones


def samples() -> list[Sample]:
    """N_GOOD samples of the sample flight with three bad ones put in."""
    rec = read_recording(sample_bag())
    good = [Sample(float(t), float(v), float(i))
            for t, v, i in zip(rec.time_s[:N_GOOD], rec.voltage_v[:N_GOOD], rec.current_a[:N_GOOD])]
    bad = [Sample(good[40].t_s + 1e-3, math.nan, good[40].current_a),       # NaN voltage
           Sample(good[80].t_s - 5.0, good[80].voltage_v, good[80].current_a),  # backwards
           Sample(good[120].t_s + 1e-3, good[120].voltage_v * 1000.0, good[120].current_a)]  # mV
    out = list(good)
    for k, s in zip((121, 81, 41), reversed(bad)):   # after good[40], [80], [120]
        out.insert(k, s)
    assert [out.index(s) for s in bad] == list(BAD_AT)
    return out


def differing_fields(a: Any, b: Any) -> list[str]:
    """The fields of two messages of one type that differ (NaN equal to NaN)."""
    def same(x: Any, y: Any) -> bool:
        if isinstance(x, float) and isinstance(y, float):
            return x == y or (math.isnan(x) and math.isnan(y))
        return x == y
    return [f for f in a.get_fields_and_field_types() if not same(getattr(a, f), getattr(b, f))]


def battery_state(sample: Sample) -> BatteryState:
    """The BatteryState a pack with six cells and a serial number would send for `sample`."""
    msg = conv.battery_state_from_sample(sample, frame_id='pack')
    msg.serial_number = 'SN-1'
    msg.cell_voltage = [sample.voltage_v / 6.0] * 6 if math.isfinite(sample.voltage_v) else []
    return msg


def send_paced(probe: Probe, pubs: list[Any], sent: list[Sample], chunk: int = 25) -> None:
    """Publish `sent` to every estimator, a chunk at a time, each once the last is answered.

    The estimators subscribe best effort, so nothing is resent: the first sample may be lost
    to discovery (it is sent until answered, `Probe.publish_until`), and a burst of hundreds
    can overflow a socket buffer on a slow machine. So chunks of `chunk` follow, each once
    every good sample so far (all but those at BAD_AT) is answered.
    """
    def answered(n: int) -> bool:
        return all(len(probe.get(f'/{p}/bhm/soc')) >= n
                   and len(probe.get(f'/{p}/bhm/battery_state')) >= n for p in PATHS)

    def publish_first() -> None:
        for pub in pubs:
            pub.publish(battery_state(sent[0]))

    assert 0 not in BAD_AT
    probe.publish_until(publish_first, lambda: answered(1))
    for start in range(1, len(sent), chunk):
        end = min(start + chunk, len(sent))
        for sample in sent[start:end]:
            msg = battery_state(sample)
            for pub in pubs:
                pub.publish(msg)
        n = end - sum(1 for k in BAD_AT if k < end)
        assert probe.wait_for(lambda: answered(n), 30.0), \
            (f'{end} samples sent, {n} good: ' + '; '.join(
                f"{p} published {len(probe.get(f'/{p}/bhm/soc'))} estimates "
                f'({probe.estimator_counts(p)})'
                for p in PATHS))


def test_rcl_and_rclpy_sample_paths_publish_the_same(graph: Graph, probe: Probe) -> None:
    probe.subscribe('/diagnostics', DiagnosticArray)
    for path in PATHS:
        probe.subscribe(f'/{path}/bhm/soc', SocEstimate, latched=True)
        probe.subscribe(f'/{path}/bhm/battery_state', BatteryState, latched=True)
        # The SOC of this slice falls from 0.985 to 0.953: ok, low, critical on the way.
        graph.start(f'estimator_{path}', 'estimator',
                    {'sample_path': path, 'estimator': 'ekf', 'soc_warn': 0.975,
                     'soc_critical': 0.96, 'soc_hysteresis': 0.002,
                     'diagnostics_period_s': 0.2}, namespace=f'/{path}')
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = [probe.node.create_publisher(BatteryState, f'/{path}/battery/state', qos)
            for path in PATHS]
    probe.wait_for_publishers({f'/{p}/bhm/{t}': 1 for p in PATHS for t in ('soc', 'battery_state')})
    assert probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 20.0)
    sent = samples()
    send_paced(probe, pubs, sent)
    soc = {p: probe.get(f'/{p}/bhm/soc') for p in PATHS}
    state = {p: probe.get(f'/{p}/bhm/battery_state') for p in PATHS}
    assert [len(soc[p]) for p in PATHS] == [N_GOOD, N_GOOD]   # the three bad ones skipped
    for a, b in zip(soc['rcl'], soc['rclpy']):
        assert differing_fields(a, b) == ['header']   # the frame_id is the battery id
        assert a.header.stamp == b.header.stamp
        assert (a.header.frame_id, b.header.frame_id) == ('rcl', 'rclpy')
    good = [s for k, s in enumerate(sent) if k not in BAD_AT]
    assert len(good) == N_GOOD
    for a, b, s in zip(state['rcl'], state['rclpy'], good):
        assert differing_fields(a, b) == []   # the source's own fields too (cells, serial)
        assert a.header.stamp == conv.s_to_time(s.t_s)
        assert a.serial_number == 'SN-1' and len(a.cell_voltage) == 6
        assert a.header.frame_id == 'pack'
        assert 0.0 <= a.percentage <= 1.0
    healths = [m.power_supply_health for m in state['rcl']]
    assert {BatteryState.POWER_SUPPLY_HEALTH_GOOD, BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE,
            BatteryState.POWER_SUPPLY_HEALTH_DEAD} == set(healths)
    # The estimates answer the samples' stamps exactly.
    assert [m.header.stamp for m in soc['rcl']] == [conv.s_to_time(s.t_s) for s in good]

    def fast_samples(path: str) -> int:
        return max((int(v['samples_fast_path']) for v in probe.values(f'bhm/{path}/estimator')),
                   default=-1)

    # All but the first, the three bad ones and those changing the level: a few dozen at most.
    assert probe.wait_for(lambda: fast_samples('rcl') > N_GOOD - 60, 10.0), fast_samples('rcl')
    assert probe.wait_for(lambda: fast_samples('rclpy') == 0, 10.0)


def estimates() -> list[Any]:
    """SocEstimate messages of the sample flight's first 600 samples, from the offline tracker."""
    from bhm_nodes.core.battery import load_battery
    from bhm_nodes.core.tracker import SocTracker, TrackerConfig
    from bhm_nodes.config.share import packaged_battery_file

    battery = load_battery(packaged_battery_file())
    tracker = SocTracker(battery, TrackerConfig(estimator='ekf'))
    out = []
    for sample in samples()[:600]:
        result = tracker.update(sample)
        if isinstance(result, SocEstimateCore):
            out.append(conv.soc_estimate_msg(
                result, frame_id='b1', capacity_ah=battery.capacity_ah, model='thevenin',
                estimator='ekf', state_names=tracker.model.state_names))
    return out


def test_the_prognosers_sample_paths_predict_the_same(graph: Graph, probe: Probe) -> None:
    from bhm_msgs.msg import EodPrediction

    for path in PATHS:
        probe.subscribe(f'/{path}/bhm/eod', EodPrediction, latched=True)
        graph.start(f'prognoser_{path}', 'prognoser', {'sample_path': path, 'period_s': 5.0},
                    namespace=f'/{path}')
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = [probe.node.create_publisher(SocEstimate, f'/{path}/bhm/soc', qos) for path in PATHS]
    probe.wait_for_publishers({f'/{p}/bhm/eod': 1 for p in PATHS})
    assert probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 20.0)
    sent = estimates()
    broken = SocEstimate()   # a covariance that does not fit the state: refused, no crash
    broken.header.stamp = sent[10].header.stamp
    broken.state, broken.covariance = [0.5, 0.0], [1.0]
    for k, msg in enumerate(sent):
        for pub in pubs:
            pub.publish(msg)
            if k == 10:
                pub.publish(broken)
    span = conv.time_to_s(sent[-1].header.stamp) - conv.time_to_s(sent[0].header.stamp)
    n_expected = 3 * int(span // 5.0)   # three methods every 5 s of stamps
    assert n_expected >= 9
    assert probe.wait_for(lambda: all(len(probe.get(f'/{p}/bhm/eod')) >= n_expected
                                      for p in PATHS), 90.0), \
        {p: len(probe.get(f'/{p}/bhm/eod')) for p in PATHS}
    time.sleep(0.5)
    eod = {p: probe.get(f'/{p}/bhm/eod') for p in PATHS}
    assert len(eod['rcl']) == len(eod['rclpy'])
    for a, b in zip(eod['rcl'], eod['rclpy']):
        assert differing_fields(a, b) == ['header'] and a.header.stamp == b.header.stamp
        assert (a.header.frame_id, b.header.frame_id) == ('rcl', 'rclpy')
