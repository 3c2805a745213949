"""`ekf_ffrls`: the EKF whose Thevenin parameters follow the FFRLS identification.

The truth is the packaged Thevenin pack whose R0 and Rp drift from the battery file's values to
2.5 times them over the flight (a cold or aged pack); the filters know only the file.
"""
from __future__ import annotations

import numpy as np
import pytest

from bhm_nodes.config.share import packaged_battery_file, share_file
from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES, make_estimator
from bhm_nodes.models import kernels, rc_kernels

DT_S = 0.1
DURATION_S = 1500.0


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


def drifting_flight(battery: Battery) -> dict[str, np.ndarray]:
    """Truth of a 1500 s flight at 10 Hz: a throttle stepping every 15 s around 1.5C, the pack's
    R0 and Rp rising linearly to 2.5x the file's (Cp kept, so tau rises too)."""
    rng = np.random.default_rng(7)
    nominal = np.array(battery.model.params)
    k = int(nominal[4])
    at = [float(nominal[rc_kernels.HEADER + k * (w + 1)]) for w in range(3)]
    truth = nominal.copy()
    n = int(DURATION_S / DT_S)
    levels = rng.uniform(0.6, 2.4, size=int(DURATION_S / 15.0) + 1) * battery.model.capacity_ah
    current = levels[(np.arange(n) * DT_S // 15.0).astype(int)]
    x = battery.model.initial_state(0.95)
    out = np.empty_like(x)
    soc, volts = np.empty(n), np.empty(n)
    for j in range(n):
        if j % 100 == 0:       # the drift, every 10 s
            f = 1.0 + 1.5 * j / n
            rc_kernels.retune(nominal, truth, 0.5, at[0] * f, (at[1] * f,), (at[2],))
        kernels.step(truth, x, float(current[j]), DT_S, out)
        x = out.copy()
        soc[j] = x[0]
        volts[j] = float(kernels.voltage(truth, x, float(current[j])))
    return {'current': current, 'soc': soc, 'voltage': volts + rng.normal(0.0, 0.01, n),
            'r0_end': np.array(at[0] * 2.5)}


def run(battery: Battery, name: str, flight: dict[str, np.ndarray]) -> tuple[np.ndarray, object]:
    est = make_estimator(name, battery.model, battery.tuning)
    est.reset(battery.model.initial_state(0.85))          # 10 % initial SOC error
    socs = np.empty(len(flight['soc']))
    for j, (i, v) in enumerate(zip(flight['current'], flight['voltage'])):
        est.step(DT_S, float(i), float(v))
        socs[j] = est.soc
    return socs, est


def test_ffrls_follows_drifting_resistances_where_the_plain_ekf_is_misled(
        battery: Battery) -> None:
    flight = drifting_flight(battery)
    late = slice(len(flight['soc']) // 3, None)          # after the first 500 s
    errors = {}
    for name in ('ekf', 'ekf_ffrls'):
        socs, est = run(battery, name, flight)
        errors[name] = float(np.sqrt(np.mean((socs[late] - flight['soc'][late]) ** 2)))
    assert errors['ekf_ffrls'] < 0.02, errors
    assert errors['ekf_ffrls'] < 0.5 * errors['ekf'], errors
    found = est.last_identification            # the ekf_ffrls run's
    assert found is not None
    assert found.r0_ohm == pytest.approx(float(flight['r0_end']), rel=0.15)
    assert battery.model.params is not est._params   # the battery's own model is not retuned


def test_ekf_ffrls_is_an_estimator_name_and_needs_one_rc_branch() -> None:
    assert 'ekf_ffrls' in ESTIMATOR_NAMES
    rc2 = load_battery(share_file('config', 'battery_paper001_uav.yaml'))
    with pytest.raises(ValueError, match='needs a Thevenin model'):
        make_estimator('ekf_ffrls', rc2.model, rc2.tuning)
