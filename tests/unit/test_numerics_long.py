"""Long runs: a million UKF steps (and 10^5 EKF, 2 10^4 joint UKF steps) without the covariance
losing definiteness.

The run is built to be hard for the filters: SOC swept past both ends so the clamp acts hundreds
of times, the current switching between charge and 10C discharge, irregular steps from 10 ms to
2 s, a 10-minute gap every 100 000 steps, and occasional voltage outliers. The truth is cheap
(Coulomb-counted SOC, OCV minus an ohmic drop, computed vectorized), so the time goes to the
filter. The covariance is checked every 1000 steps and at the end: finite, symmetric, positive
definite, SOC inside [0, 1].
"""
from __future__ import annotations

import numpy as np
import pytest

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import make_estimator
from bhm_nodes.config.share import packaged_battery_file

N_STEPS = 1_000_000


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


def hard_run(battery: Battery, n: int, seed: int = 11) -> tuple[np.ndarray, ...]:
    """(dt, current, voltage) of an `n`-step run that sweeps SOC past both ends."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.01, 2.0, n)
    dt[::100_000] = 600.0
    q_as = battery.capacity_ah * 3600.0
    rates = rng.uniform(0.5, 1.0, n)
    current, soc = np.empty(n), np.empty(n)
    level, discharging = 0.9, True
    for k in range(n):   # 10C discharge to SOC -0.05, then 2C charge to 1.05, and again
        i = (10.0 if discharging else -2.0) * battery.capacity_ah * rates[k]
        level -= i * dt[k] / q_as
        discharging = level > -0.05 if discharging else level > 1.05
        current[k], soc[k] = i, level
    ocv = battery.model.ocv.voltage(np.clip(soc, 0.0, 1.0))
    voltage = ocv - 0.07 * current + rng.normal(0.0, 0.03, n)
    outliers = rng.random(n) < 1e-3
    voltage[outliers] += rng.choice([-2.0, 2.0], outliers.sum())
    return dt, current, voltage


def assert_healthy(p: np.ndarray, soc: float, step: int) -> None:
    assert np.all(np.isfinite(p)), f'non-finite covariance at step {step}'
    assert np.array_equal(p, p.T), f'asymmetric covariance at step {step}'
    assert np.linalg.eigvalsh(p)[0] > 0, f'covariance not positive definite at step {step}'
    assert 0.0 <= soc <= 1.0, f'SOC {soc} outside [0, 1] at step {step}'


@pytest.mark.timeout(900)
@pytest.mark.parametrize(('name', 'n'), [('ukf', N_STEPS), ('ekf', N_STEPS // 10),
                                         ('ukf_joint', N_STEPS // 50)])
def test_covariance_stays_positive_definite_over_long_runs(battery: Battery, name: str,
                                                           n: int) -> None:
    dt, current, voltage = hard_run(battery, n)
    est = make_estimator(name, battery.model, battery.tuning)
    est.reset(est.model.initial_state(0.9))
    step = est.step
    for k in range(n):
        step(dt[k], current[k], voltage[k], current[k])
        if k % 1000 == 0:
            assert_healthy(est.p, est.soc, k)
    assert_healthy(est.p, est.soc, n)
    assert est.soc_std > 0
