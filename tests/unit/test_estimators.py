"""Coulomb counting and the EKF on the Thevenin model (docs/equations.md)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bhm_nodes.core.battery import Battery, FilterTuning, load_battery
from bhm_nodes.core.estimators import CoulombCounter, ExtendedKalmanFilter, make_estimator
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.sim.truth import TruthCell, simulate_power


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


def drone_current(n: int, rng: np.random.Generator) -> np.ndarray:
    """A drone-like current: 20 A mean with 2 s steps between 10 and 30 A."""
    levels = rng.uniform(10.0, 30.0, n // 20 + 1)
    return np.repeat(levels, 20)[:n]


def test_coulomb_counting_under_constant_current(battery: Battery) -> None:
    cc = CoulombCounter(battery.model, battery.tuning)
    cc.reset(battery.model.initial_state(0.9))
    for _ in range(600):
        cc.step(1.0, 12.0, 20.0)   # 600 s at 12 A = 2 Ah of the 6 Ah
    assert cc.soc == pytest.approx(0.9 - 2.0 / 6.0, abs=1e-12)
    # The uncertainty only grows: no correction from the voltage.
    assert cc.soc_std > battery.tuning.initial_std[0]


def test_coulomb_counting_keeps_initial_error(battery: Battery) -> None:
    rng = np.random.default_rng(1)
    current = drone_current(3000, rng)
    x = battery.model.initial_state(0.95)
    cc = CoulombCounter(battery.model, battery.tuning)
    cc.reset(battery.model.initial_state(0.85))
    for i in current:
        x = battery.model.step(x, i, 0.1)
        cc.step(0.1, i, float(battery.model.voltage(x, i)))
    assert cc.soc - float(x[0]) == pytest.approx(-0.10, abs=1e-9)


def _simulate_thevenin(battery: Battery, soc0: float, n: int, dt: float, noise_v: float,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    current = drone_current(n, rng)
    x = battery.model.initial_state(soc0)
    soc, volt = np.empty(n), np.empty(n)
    for k, i in enumerate(current):
        x = battery.model.step(x, i, dt)
        soc[k] = x[0]
        volt[k] = float(battery.model.voltage(x, i)) + rng.normal(0.0, noise_v)
    return current, volt, soc


def test_ekf_converges_from_a_10_percent_soc_error(battery: Battery) -> None:
    rng = np.random.default_rng(2)
    dt = 0.1
    current, volt, soc = _simulate_thevenin(battery, 0.9, 6000, dt, 0.02, rng)
    ekf = ExtendedKalmanFilter(battery.model, battery.tuning)
    ekf.reset(battery.model.initial_state(0.8), np.diag([0.1 ** 2, 0.05 ** 2]))
    est = np.empty(len(current))
    for k, (i, v) in enumerate(zip(current, volt)):
        ekf.step(dt, i, v)
        est[k] = ekf.soc
    err = np.abs(est - soc)
    assert abs(0.8 - soc[0]) > 0.099   # the filter started 10 % off
    # Converged within a minute of flight and stays there.
    assert err[600:].max() < 0.01
    assert np.sqrt(np.mean((est[600:] - soc[600:]) ** 2)) < 0.005
    # The reported uncertainty covers the error once converged.
    assert err[-1] < 3 * ekf.soc_std


def test_ekf_beats_coulomb_counting_on_a_detailed_truth(battery: Battery) -> None:
    """Truth from a richer model (2RC, Butler-Volmer, other OCV and capacity)."""
    rng = np.random.default_rng(3)
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=0.97 * battery.capacity_ah,
                     series=battery.series, initial_soc=0.95)
    power = np.repeat(rng.uniform(300.0, 550.0, 300), 20)   # 600 s at 10 Hz
    truth = simulate_power(cell, power, 0.1)
    volt = truth['voltage_v'] + rng.normal(0.0, 0.02, len(power))
    results = {}
    for name in ('cc', 'ekf'):
        est = make_estimator(name, battery.model, battery.tuning)
        est.reset(battery.model.initial_state(0.85))
        socs = []
        for i, v in zip(truth['current_a'], volt):
            est.step(0.1, i, v)
            socs.append(est.soc)
        results[name] = np.sqrt(np.mean((np.array(socs) - truth['soc']) ** 2))
    assert results['cc'] > 0.09
    assert results['ekf'] < 0.035
    assert results['ekf'] < results['cc'] / 3


def test_soc_clamped_without_breaking_the_covariance(battery: Battery) -> None:
    ekf = ExtendedKalmanFilter(battery.model, battery.tuning)
    ekf.reset(battery.model.initial_state(0.999))
    v_full = float(battery.model.voltage(battery.model.initial_state(1.0), -5.0))
    for _ in range(200):   # charging past full with a voltage that says "more than full"
        ekf.step(1.0, -5.0, v_full + 0.5)
    assert 0.0 <= ekf.soc <= 1.0
    assert np.allclose(ekf.p, ekf.p.T)
    assert np.all(np.linalg.eigvalsh(ekf.p) > 0)


def test_unknown_estimator_and_bad_tuning_are_rejected(battery: Battery) -> None:
    with pytest.raises(ValueError, match='unknown estimator .ukx.; expected one of cc, ekf'):
        make_estimator('ukx', battery.model, battery.tuning)
    bad = dataclasses.replace(battery.tuning, initial_std=(0.1,), process_noise_density=(1.0,))
    with pytest.raises(ValueError, match='tuning has 1 values per state'):
        ExtendedKalmanFilter(battery.model, bad)
    with pytest.raises(ValueError, match='voltage_noise_std_v must be > 0'):
        FilterTuning(initial_std=(0.1, 0.1), process_noise_density=(0.0, 0.0),
                     voltage_noise_std_v=0.0)
