"""QoS, late joiners, gaps, drop-outs and warnings, with real node processes.

The probe in the test process plays the battery driver: it publishes BatteryState itself, with
best-effort QoS (as MAVROS does) or reliable QoS, so the estimator's subscription is tested
against both kinds of publisher.
"""
from __future__ import annotations

import math
import time

import pytest
from bhm_msgs.msg import EodPrediction, SocEstimate
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.tracker import Sample
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.config.share import sample_bag
from bhm_nodes.ros import conversions as conv

from .conftest import Graph, Probe

# 6S pack at mid charge, 15 A: a plausible sample of the default battery.
VOLTAGE_V, CURRENT_A = 22.5, 15.0


def publisher(probe: Probe, reliability: ReliabilityPolicy):
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=reliability,
                     durability=DurabilityPolicy.VOLATILE)
    return probe.node.create_publisher(BatteryState, '/b1/battery/state', qos)


def publish(pub, t0_s: float, n: int, *, dt_s: float = 0.05, wall_period_s: float = 0.01) -> float:
    """Publish `n` samples with stamps from `t0_s`; return the last stamp."""
    t = t0_s
    for k in range(n):
        t = t0_s + k * dt_s
        pub.publish(conv.battery_state_from_sample(Sample(t, VOLTAGE_V, CURRENT_A), frame_id='b1'))
        time.sleep(wall_period_s)
    return t


def wait_matched(probe: Probe, pub, t_s: float, timeout_s: float = 20.0) -> None:
    """Wait until the estimator and the probe have matched both ways: the sample stamped `t_s`
    is sent until its estimate comes back (discovery may lose the first samples or estimates,
    never a later one)."""
    assert probe.wait_for(lambda: pub.get_subscription_count() >= 1, timeout_s), \
        'the estimator never subscribed'
    probe.wait_for_publishers({'/b1/bhm/soc': 1})
    probe.publish_until(lambda: publish(pub, t_s, 1, wall_period_s=0.0),
                        lambda: estimate_at(probe, t_s) is not None)


def estimate_at(probe: Probe, t_s: float) -> SocEstimate | None:
    for m in reversed(probe.get('/b1/bhm/soc')):
        if abs(conv.time_to_s(m.header.stamp) - t_s) < 1e-6:
            return m
    return None


def wait_for_estimate_at(probe: Probe, t_s: float, timeout_s: float = 20.0) -> SocEstimate:
    """The estimate stamped `t_s`, once it has come."""
    assert probe.wait_for(lambda: estimate_at(probe, t_s) is not None, timeout_s), \
        f'no estimate at {t_s} s'
    found = estimate_at(probe, t_s)
    assert found is not None
    return found


def estimator_statuses(probe: Probe) -> list[DiagnosticStatus]:
    return probe.statuses('bhm/b1/estimator')


def warning_levels(probe: Probe) -> set[bytes]:
    """Levels of the estimator's statuses that are not about silence (the SOC and RUL levels)."""
    return {s.level for s in estimator_statuses(probe) if 'no battery/state' not in s.message}


@pytest.mark.parametrize(('reliability', 'executor'), [
    (ReliabilityPolicy.BEST_EFFORT, 'single_threaded'),
    (ReliabilityPolicy.RELIABLE, 'single_threaded'),
    (ReliabilityPolicy.BEST_EFFORT, 'events')])
def test_estimator_takes_either_publisher_and_a_late_subscriber_gets_the_latest(
        graph: Graph, probe: Probe, reliability: ReliabilityPolicy, executor: str) -> None:
    probe.subscribe('/b1/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)   # for estimator_counts on a failure
    graph.start('estimator', 'estimator', {'initial_soc': 0.6, 'executor': executor})
    pub = publisher(probe, reliability)
    wait_matched(probe, pub, 99.95)
    last_stamp = publish(pub, 100.0, 200)
    wait_for_estimate_at(probe, last_stamp)
    # Once matched, every sample is answered: the one that matched and the 200 after it.
    stamps = [conv.time_to_s(m.header.stamp) for m in probe.get('/b1/bhm/soc')]
    assert stamps == pytest.approx([99.95 + 0.05 * k for k in range(201)], abs=1e-6), \
        (len(stamps), probe.estimator_counts('b1'), graph.log('estimator'))
    time.sleep(0.5)

    # A subscriber that joins now (e.g. a ground station) still gets the latest estimates.
    late: list[SocEstimate] = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with probe.lock:
        probe.node.create_subscription(SocEstimate, '/b1/bhm/soc', late.append, qos)
    assert probe.wait_for(lambda: len(late) > 0, 20.0), 'the late joiner got nothing'
    # The history comes oldest first, one message per spin of the probe.
    assert probe.wait_for(
        lambda: abs(conv.time_to_s(late[-1].header.stamp) - last_stamp) < 1e-6, 20.0), \
        f'the late joiner got {len(late)}, the newest stamped {late[-1].header.stamp}'
    time.sleep(0.5)
    assert 1 <= len(late) <= 50     # the publisher keeps the last 50
    assert graph.procs['estimator'].poll() is None


def test_gap_and_drop_out_are_reported_and_the_filter_carries_on(graph: Graph,
                                                                 probe: Probe) -> None:
    probe.subscribe('/b1/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)
    graph.start('estimator', 'estimator', {'initial_soc': 0.6, 'silence_timeout_s': 2.0,
                                           'diagnostics_period_s': 0.2})
    pub = publisher(probe, ReliabilityPolicy.RELIABLE)
    wait_matched(probe, pub, 0.0)
    t = publish(pub, 0.05, 60)
    before = wait_for_estimate_at(probe, t)

    # A 15 s gap in the stamps: reported on the estimate; the filter propagates over it
    # (its covariance growth over a gap is checked in tests/unit/test_tracker.py).
    after_gap = wait_for_estimate_at(probe, publish(pub, t + 15.0, 1))
    assert after_gap.status == SocEstimate.STATUS_WARN
    assert 'gap of 15.0 s' in after_gap.status_message
    q_as = 6.0 * 3600.0
    assert after_gap.soc == pytest.approx(before.soc - 15.0 * CURRENT_A / q_as, abs=0.01)

    # A drop-out: nothing for longer than silence_timeout_s of wall time -> ERROR in the
    # diagnostics, then recovery.
    def silent() -> bool:
        last = (estimator_statuses(probe) or [None])[-1]
        return (last is not None and last.level == DiagnosticStatus.ERROR
                and 'no battery/state' in last.message)

    time.sleep(2.0)
    assert probe.wait_for(silent, 10.0), estimator_statuses(probe)[-1]
    last = wait_for_estimate_at(probe, publish(pub, t + 15.05, 40))
    assert probe.wait_for(lambda: 'no battery/state' not in estimator_statuses(probe)[-1].message,
                          10.0), estimator_statuses(probe)[-1]
    assert last.status == SocEstimate.STATUS_OK and 0.0 < last.soc < 1.0
    assert math.isfinite(last.soc_std) and graph.procs['estimator'].poll() is None


# SOC alone sets the levels (the RUL thresholds are never crossed), then RUL against a reserve
# alone (SOC never below 0): either way ok -> low -> critical reaches every output.
WARNING_THRESHOLDS = {
    'soc': {'soc_warn': 0.5, 'soc_critical': 0.3, 'rul_reserve_s': 0.0, 'rul_warn_s': 0.0,
            'rul_critical_s': 0.0, 'rul_statistic': 'mean'},
    'rul': {'soc_warn': 0.0, 'soc_critical': 0.0, 'rul_reserve_s': 120.0, 'rul_warn_s': 120.0,
            'rul_critical_s': 60.0, 'rul_statistic': 'mean'},
}


@pytest.mark.parametrize('quantity', ['soc', 'rul'])
def test_warnings_reach_battery_state_eod_and_diagnostics(graph: Graph, probe: Probe,
                                                          quantity: str) -> None:
    """Thresholds set so the sample flight crosses them: ok -> low -> critical, no flicker."""
    for topic, kind in (('/b1/bhm/battery_state', BatteryState), ('/b1/bhm/eod', EodPrediction),
                        ('/diagnostics', DiagnosticArray)):
        probe.subscribe(topic, kind)
    thresholds = WARNING_THRESHOLDS[quantity]
    graph.start('estimator', 'estimator', {'eod_timeout_s': 60.0, **thresholds})
    graph.start('prognoser', 'prognoser', {'period_s': 10.0, 'methods': ['unscented'],
                                           **thresholds})
    probe.wait_for_publishers({'/b1/bhm/battery_state': 1, '/b1/bhm/eod': 1})
    rate = 50.0   # the levels need the trend, not every sample
    graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': rate,
                                            'wait_for_subscribers': 1, 'start_delay_s': 1.0})
    rec = read_recording(sample_bag())
    assert graph.wait('replay', timeout_s=60 + (rec.time_s[-1] - rec.time_s[0]) / rate) == 0
    # Diagnostics come every second of wall time: the critical end of the flight (a few
    # seconds at 50x) may fall between two of them on a loaded machine, but the next ones,
    # after the last sample, still say it (before the silence timeout says something else).
    probe.wait_for(lambda: DiagnosticStatus.ERROR in warning_levels(probe), 5.0)
    time.sleep(1.5)

    health = [m.power_supply_health for m in probe.get('/b1/bhm/battery_state')]
    changes = [h for k, h in enumerate(health) if k == 0 or h != health[k - 1]]
    assert changes == [BatteryState.POWER_SUPPLY_HEALTH_GOOD,
                       BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE,
                       BatteryState.POWER_SUPPLY_HEALTH_DEAD], changes
    eods = probe.get('/b1/bhm/eod')
    levels = [m.warning for m in eods]
    assert levels[0] == EodPrediction.WARNING_NONE and levels[-1] == EodPrediction.WARNING_CRITICAL
    assert levels == sorted(levels)     # hysteresis: the level only rises on a discharge
    assert 'critical' in eods[-1].warning_message
    told = eods[-1].warning_message.split(' ')[0]
    assert told == quantity.upper(), eods[-1].warning_message   # it says what set the level
    assert {DiagnosticStatus.WARN, DiagnosticStatus.ERROR} <= warning_levels(probe)
    prog = probe.statuses('bhm/b1/prognoser')
    assert prog[-1].level == DiagnosticStatus.ERROR
