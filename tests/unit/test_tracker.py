"""SocTracker: the shared live/offline path, and how it treats bad samples."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.tracker import (SKIP_BACKWARDS, SKIP_DUPLICATE, SKIP_IMPLAUSIBLE,
                                    SKIP_NON_FINITE, STATUS_OK, STATUS_WARN, Sample, Skipped,
                                    SocEstimate, SocTracker, TrackerConfig, polarized_states,
                                    state_from_voltage)
from bhm_nodes.config.share import packaged_battery_file


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


def rested_voltage(battery: Battery, soc: float, current: float = 0.0) -> float:
    return float(battery.model.voltage(battery.model.initial_state(soc), current))


@pytest.mark.parametrize('soc', [0.1, 0.5, 0.93])
@pytest.mark.parametrize('current', [0.0, 20.0])
def test_initial_soc_from_the_first_voltage(battery: Battery, soc: float, current: float) -> None:
    """Rested at zero current; polarization settled under a steady current otherwise."""
    model = battery.model
    settled = polarized_states(model, np.array([soc]), current)[0]
    if current:
        assert float(settled[1]) == pytest.approx(model.r_ohm[0][0] * current, rel=1e-6)
    x = state_from_voltage(model, float(model.voltage(settled, current)), current)
    assert float(model.soc(x)) == pytest.approx(soc, abs=1e-3)
    # The tracker takes the battery as rested at its first sample (take-off).
    tracker = SocTracker(battery, TrackerConfig(estimator='ekf'))
    est = tracker.update(Sample(10.0, rested_voltage(battery, soc, current), current))
    assert isinstance(est, SocEstimate)
    assert est.soc == pytest.approx(soc, abs=1e-3)


def test_given_initial_soc_is_used(battery: Battery) -> None:
    tracker = SocTracker(battery, TrackerConfig(estimator='cc', initial_soc=0.42))
    est = tracker.update(Sample(0.0, rested_voltage(battery, 0.9), 0.0))
    assert isinstance(est, SocEstimate) and est.soc == pytest.approx(0.42)


@pytest.mark.parametrize('bad, reason, kind', [
    (Sample(1.0, math.nan, 10.0), 'non-finite', SKIP_NON_FINITE),
    (Sample(1.0, 22.0, math.inf), 'non-finite', SKIP_NON_FINITE),
    (Sample(math.nan, 22.0, 10.0), 'non-finite', SKIP_NON_FINITE),
    (Sample(0.5, 22.0, 10.0), 'going backwards', SKIP_BACKWARDS),
    (Sample(0.9, 22.0, 10.0), 'going backwards', SKIP_BACKWARDS),
    (Sample(1.0, 22.0, 10.0), 'duplicate', SKIP_DUPLICATE),
    (Sample(1.5, 22000.0, 10.0), 'wrong unit', SKIP_IMPLAUSIBLE),
    (Sample(1.5, 0.0, 10.0), 'plausible range', SKIP_IMPLAUSIBLE),
])
def test_bad_samples_are_skipped_with_a_reason_and_the_state_is_kept(
        battery: Battery, bad: Sample, reason: str, kind: str) -> None:
    tracker = SocTracker(battery, TrackerConfig())
    tracker.update(Sample(0.0, rested_voltage(battery, 0.8), 5.0))
    good = tracker.update(Sample(1.0, rested_voltage(battery, 0.8, 10.0), 10.0))
    assert isinstance(good, SocEstimate)
    out = tracker.update(bad)
    assert isinstance(out, Skipped)
    assert reason in out.reason
    assert out.kind == kind
    after = tracker.update(Sample(2.0, rested_voltage(battery, 0.8, 10.0), 10.0))
    assert isinstance(after, SocEstimate)
    assert abs(after.soc - good.soc) < 0.01
    assert np.all(np.isfinite(after.covariance))


def test_a_gap_is_flagged_and_grows_the_uncertainty(battery: Battery) -> None:
    tracker = SocTracker(battery, TrackerConfig(estimator='cc', max_gap_s=5.0))
    tracker.update(Sample(0.0, rested_voltage(battery, 0.8), 10.0))
    a = tracker.update(Sample(1.0, rested_voltage(battery, 0.8), 10.0))
    b = tracker.update(Sample(61.0, rested_voltage(battery, 0.8), 10.0))
    assert isinstance(a, SocEstimate) and isinstance(b, SocEstimate)
    assert a.status == STATUS_OK
    assert b.status == STATUS_WARN and 'gap of 60.0 s' in b.status_message
    assert b.soc_std > a.soc_std
    # Coulomb counting over the gap with the current held: 60 s at 10 A.
    assert a.soc - b.soc == pytest.approx(600.0 / (6.0 * 3600.0), rel=1e-9)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match=r'initial_soc must be in \[0, 1\] \(a fraction\), got 95'):
        TrackerConfig(initial_soc=95.0)
    with pytest.raises(ValueError, match='max_gap_s must be > 0'):
        TrackerConfig(max_gap_s=0.0)


@pytest.mark.parametrize('name', ['ekf', 'ukf'])
def test_a_diverged_filter_is_detected_and_reinitialized(battery: Battery, name: str) -> None:
    model = battery.model
    tracker = SocTracker(battery, TrackerConfig(estimator=name, initial_soc=0.9))
    tracker.update(Sample(0.0, rested_voltage(battery, 0.9), 10.0))
    # Force a confident, wrong state: SOC 0.9 with a tiny covariance, while the battery is at 0.4
    # and has been flying at 10 A for a while (polarization settled).
    tracker.estimator.p = np.diag([1e-12, 1e-12])
    x = polarized_states(model, np.array([0.4]), 10.0)[0]
    messages = []
    for k in range(1, 600):
        x = model.step(x, 10.0, 0.1)
        est = tracker.update(Sample(0.1 * k, float(model.voltage(x, 10.0)), 10.0))
        assert isinstance(est, SocEstimate)
        messages.append(est.status_message)
    assert tracker.reinitializations == 1
    assert any('filter diverged' in m for m in messages)
    assert est.soc == pytest.approx(float(x[0]), abs=0.02)


@pytest.mark.parametrize('name', ['ekf', 'ukf'])
def test_no_false_divergence_on_a_consistent_flight(battery: Battery, name: str) -> None:
    rng = np.random.default_rng(5)
    model = battery.model
    tracker = SocTracker(battery, TrackerConfig(estimator=name))
    x = model.initial_state(0.95)
    for k in range(3000):
        i = 20.0 + 10.0 * np.sin(k / 50.0)
        x = model.step(x, i, 0.1)
        tracker.update(Sample(0.1 * k, float(model.voltage(x, i)) + rng.normal(0, 0.03), i))
    assert tracker.reinitializations == 0


def loaded_flight(battery: Battery, start_s: float,
                  end_s: float) -> tuple[list[Sample], float]:
    """10 Hz samples from `start_s` of a 15-25 A flight from SOC 0.95 at rest; the end SOC."""
    model, rng = battery.model, np.random.default_rng(5)
    n = int(end_s / 0.1)
    current = np.repeat(rng.uniform(15.0, 25.0, n // 50 + 1), 50)[:n]
    x = model.initial_state(0.95)
    samples = []
    for k, i in enumerate(current):
        x = model.step(x, i, 0.1)
        if 0.1 * k >= start_s:
            v = float(model.voltage(x, i)) + rng.normal(0.0, 0.01)
            samples.append(Sample(0.1 * k, v, float(i)))
    return samples, float(model.soc(x))


@pytest.mark.parametrize(('start_s', 'hypothesis'), [(0.0, 'rested'), (300.0, 'settled')])
def test_start_under_load_takes_the_likelier_polarization(battery: Battery, start_s: float,
                                                          hypothesis: str) -> None:
    """Take-off under load (rested) and a restart in flight (settled) are told apart."""
    samples, true_soc = loaded_flight(battery, start_s, start_s + 120.0)
    tracker = SocTracker(battery, TrackerConfig(estimator='ekf'))
    first = tracker.update(samples[0])
    for s in samples[1:]:
        est = tracker.update(s)
    assert tracker.start_hypothesis == hypothesis
    assert est.soc == pytest.approx(true_soc, abs=0.01)
    if hypothesis == 'settled':   # the rested start alone would be far off
        assert abs(first.soc - est.soc) > 0.05
