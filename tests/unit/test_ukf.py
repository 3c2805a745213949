"""UKF: sigma-point invariants, convergence, and filterpy's UKF as an independent reference."""
from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints
from filterpy.kalman import UnscentedKalmanFilter as FilterpyUkf

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import UnscentedKalmanFilter, guarded_cholesky, merwe_weights
from bhm_nodes.config.share import packaged_battery_file


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


@pytest.mark.parametrize('n, alpha, kappa', [(2, 1.0, 0.0), (3, 0.5, 0.0), (3, 1.0, 0.0),
                                             (2, 0.1, 1.0)])
def test_weights_and_linear_maps_are_exact(n: int, alpha: float, kappa: float) -> None:
    wm, wc, c = merwe_weights(n, alpha, 2.0, kappa)
    assert wm.sum() == pytest.approx(1.0)
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    p = a @ a.T + n * np.eye(n)
    x = rng.normal(size=n)
    root, repaired = guarded_cholesky(p)
    assert not repaired
    off = np.sqrt(c) * root.T
    sigmas = np.concatenate([x[None], x + off, x - off])
    m = rng.normal(size=(n, n))
    y = sigmas @ m.T
    mean = wm @ y
    cov = ((wc[:, None] * (y - mean)).T @ (y - mean))
    assert mean == pytest.approx(m @ x)
    assert cov == pytest.approx(m @ p @ m.T)


def test_guarded_cholesky_repairs_an_indefinite_matrix() -> None:
    root, repaired = guarded_cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]))
    assert repaired and np.all(np.isfinite(root))


def simulate(battery: Battery, rng: np.random.Generator, n: int = 2500,
             dt: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model = battery.model
    current = np.repeat(rng.uniform(5.0, 35.0, n // 20 + 1), 20)[:n]
    x = model.initial_state(0.92)
    socs, volts = np.empty(n), np.empty(n)
    for k, i in enumerate(current):
        x = model.step(x, i, dt)
        socs[k] = float(model.soc(x))
        volts[k] = float(model.voltage(x, i)) + rng.normal(0.0, 0.02)
    return current, volts, socs


def test_ukf_converges_and_agrees_with_filterpy(battery: Battery) -> None:
    rng = np.random.default_rng(11)
    dt = 0.1
    current, volts, socs = simulate(battery, rng)
    model, tuning = battery.model, battery.tuning
    ours = UnscentedKalmanFilter(model, tuning)
    x0 = model.initial_state(0.82)
    p0 = np.diag(np.square(tuning.initial_std))
    ours.reset(x0, p0)
    points = MerweScaledSigmaPoints(2, alpha=1.0, beta=2.0, kappa=0.0)
    ref = FilterpyUkf(dim_x=2, dim_z=1, dt=dt, points=points,
                      fx=lambda x, dt, i: model.step(x, i, dt),
                      hx=lambda x, i: np.atleast_1d(model.voltage(x, i)))
    ref.x, ref.P = x0.copy(), p0.copy()
    ref.R = np.array([[tuning.voltage_noise_std_v ** 2]])
    ref.Q = ours.process_noise(dt)
    est_ours, est_ref = np.empty(len(current)), np.empty(len(current))
    for k, (i, v) in enumerate(zip(current, volts)):
        ours.step(dt, i, v)
        ref.predict(i=i)
        ref.update(np.array([v]), i=i)
        est_ours[k], est_ref[k] = ours.soc, ref.x[0]
    err_ours = np.sqrt(np.mean((est_ours[300:] - socs[300:]) ** 2))
    err_ref = np.sqrt(np.mean((est_ref[300:] - socs[300:]) ** 2))
    assert err_ours < 0.005
    assert abs(err_ours - err_ref) < 0.002
    assert np.max(np.abs(est_ours[300:] - est_ref[300:])) < 0.01
    assert ours.repairs == 0
    assert np.all(np.linalg.eigvalsh(ours.p) > 0)


def test_ukf_parameter_validation(battery: Battery) -> None:
    with pytest.raises(ValueError, match=r'alpha must be in \(0, 1\]'):
        UnscentedKalmanFilter(battery.model, battery.tuning, alpha=0.0)
    with pytest.raises(ValueError, match='n \\+ kappa must be > 0'):
        UnscentedKalmanFilter(battery.model, battery.tuning, kappa=-5.0)
