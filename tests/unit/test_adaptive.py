"""Joint SOC and resistance estimation where the resistance drifts during the flight."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bhm_nodes.core.adaptive import ResistanceAugmentedModel, augmented_tuning
from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import (ESTIMATOR_NAMES, ExtendedKalmanFilter,
                                       UnscentedKalmanFilter, make_estimator)
from bhm_nodes.core.tracker import Sample, SocTracker, TrackerConfig
from bhm_nodes.config.share import packaged_battery_file


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


@pytest.fixture(scope='module')
def drifting_flight(battery: Battery) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """15 minutes at 10 Hz; the ohmic resistance grows by 60 % over the flight."""
    model = battery.model
    rng = np.random.default_rng(3)
    n, dt = 9000, 0.1
    current = np.repeat(rng.uniform(8.0, 32.0, n // 20 + 1), 20)[:n]
    x = model.initial_state(0.95)
    soc, volts = np.empty(n), np.empty(n)
    for k, i in enumerate(current):
        drifted = dataclasses.replace(model, r0_ohm=(model.r0_ohm[0] * (1.0 + 0.6 * k / n),))
        x = drifted.step(x, i, dt)
        soc[k] = x[0]
        volts[k] = float(drifted.voltage(x, i)) + rng.normal(0.0, 0.02)
    return current, volts, soc


def test_augmented_model_matches_its_base_at_scale_one(battery: Battery) -> None:
    base = battery.model
    aug = ResistanceAugmentedModel(base)
    xb = base.initial_state(np.array([0.3, 0.8]))
    xb[:, 1] = [0.2, 0.5]
    xa = aug.initial_state(np.array([0.3, 0.8]))
    xa[:, 1] = [0.2, 0.5]
    assert aug.state_names == ('soc', 'v1_v', 'r0_scale')
    assert aug.voltage(xa, 20.0) == pytest.approx(base.voltage(xb, 20.0))
    assert aug.step(xa, 20.0, 1.0)[:, :2] == pytest.approx(base.step(xb, 20.0, 1.0))
    xa[:, 2] = 1.5
    assert aug.voltage(xa, 20.0) == pytest.approx(base.voltage(xb, 20.0)
                                                  - 0.5 * 20.0 * base.r0_ohm[0])


def test_augmented_jacobians_against_finite_differences(battery: Battery) -> None:
    aug = ResistanceAugmentedModel(battery.model)
    x = np.array([0.6, 0.3, 1.3])
    h = aug.output_jacobian(x, 25.0)
    f = aug.state_jacobian(x, 25.0, 0.5)
    eps = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num_h = (aug.voltage(x + d, 25.0) - aug.voltage(x - d, 25.0)) / (2 * eps)
        num_f = (aug.step(x + d, 25.0, 0.5) - aug.step(x - d, 25.0, 0.5)) / (2 * eps)
        assert h[j] == pytest.approx(num_h, rel=1e-6, abs=1e-9)
        assert f[:, j] == pytest.approx(num_f, rel=1e-6, abs=1e-9)
    assert aug.clamp(np.array([1.2, 0.0, 9.0])).tolist() == [1.0, 0.0, 5.0]


@pytest.mark.parametrize('filter_class', [ExtendedKalmanFilter, UnscentedKalmanFilter])
def test_joint_estimation_beats_the_plain_filter_when_resistance_drifts(
        battery: Battery, drifting_flight: tuple, filter_class: type) -> None:
    current, volts, soc = drifting_flight
    results = {}
    for label, model, tuning in (
            ('plain', battery.model, battery.tuning),
            ('joint', ResistanceAugmentedModel(battery.model), augmented_tuning(battery.tuning))):
        est = filter_class(model, tuning)
        est.reset(model.initial_state(0.9))
        trace = np.empty(len(current))
        for k, (i, v) in enumerate(zip(current, volts)):
            est.step(0.1, i, v, i)
            trace[k] = est.soc
        results[label] = (np.sqrt(np.mean((trace - soc) ** 2)), abs(trace[-1] - soc[-1]), est.x)
    plain_rmse, plain_end, _ = results['plain']
    joint_rmse, joint_end, x_joint = results['joint']
    assert plain_end > 0.015           # the fixed-resistance filter reads the sag as lost charge
    assert joint_end < 0.005
    assert joint_rmse < plain_rmse / 2
    assert x_joint[-1] == pytest.approx(1.6, abs=0.08)   # the resistance factor is tracked


def test_augmented_tuning_validation(battery: Battery) -> None:
    t = augmented_tuning(battery.tuning, scale_std=0.1, scale_noise_density=1e-6)
    assert t.initial_std[-1] == 0.1 and len(t.process_noise_density) == 3
    with pytest.raises(ValueError, match='scale_std > 0'):
        augmented_tuning(battery.tuning, scale_std=0.0)


@pytest.mark.parametrize('name', ['ekf_joint', 'ukf_joint'])
def test_joint_estimators_by_name_through_the_tracker(battery: Battery, drifting_flight: tuple,
                                                      name: str) -> None:
    """The node's and bhm-evaluate's path: a name, the tracker, the augmented state."""
    assert name in ESTIMATOR_NAMES
    current, volts, soc = drifting_flight
    tracker = SocTracker(battery, TrackerConfig(estimator=name, initial_soc=0.9))
    for k, (i, v) in enumerate(zip(current, volts)):
        est = tracker.update(Sample(0.1 * k, v, i))
    assert tracker.model.state_names == ('soc', 'v1_v', 'r0_scale')
    assert est.state.shape == (3,) and est.covariance.shape == (3, 3)
    assert abs(est.soc - soc[-1]) < 0.005
    assert est.state[-1] == pytest.approx(1.6, abs=0.1)
    plain = make_estimator(name.removesuffix('_joint'), battery.model, battery.tuning)
    assert plain.model.n_states == 2
