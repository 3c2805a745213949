"""NASA Edge-540T circuit (paper 002 Table 1): fine reference, Jacobians, shapes."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bhm_nodes.models import NasaCircuitModel, current_for_power, simulate
from tests.unit.model_references import central_jacobian, drone_legs, integrate_legs

TABLE1 = {
    'qmax_c': 2.88e4, 'cmax_c': 2.85e4, 'ccb0_f': 19.4, 'ccb1_f': 1576.0, 'ccb2_f': 41.7,
    'ccb3_f': -203.0, 'rs_ohm': 2.77e-2, 'cs_f': 89.3, 'rcp0_ohm': 1.60e-3, 'rcp1_ohm': 8.45,
    'rcp2': -61.9, 'ccp0_f': 2689.0, 'ccp1_f': -2285.0, 'ccp2': -0.73, 'rp_ohm': 1.0e4,
}


@pytest.fixture
def edge() -> NasaCircuitModel:
    return NasaCircuitModel(**TABLE1)


def reference_rhs(p: dict[str, float]):
    """The continuous dynamics of docs/equations.md, written out again for the reference."""
    def rhs(_t: float, y: np.ndarray, i: float) -> np.ndarray:
        qb, qcp, qcs = y
        s = 1.0 - (p['qmax_c'] - qb) / p['cmax_c']
        cb = p['ccb0_f'] + p['ccb1_f'] * s + p['ccb2_f'] * s**2 + p['ccb3_f'] * s**3
        ccp = p['ccp0_f'] + p['ccp1_f'] * math.exp(p['ccp2'] * s)
        rcp = p['rcp0_ohm'] + p['rcp1_ohm'] * math.exp(p['rcp2'] * s)
        v = qb / cb - qcp / ccp - qcs / p['cs_f']
        ib = i + v / p['rp_ohm']
        return np.array([-ib, ib - qcp / (rcp * ccp), ib - qcs / (p['rs_ohm'] * p['cs_f'])])
    return rhs


def reference_voltage(p: dict[str, float], y: np.ndarray) -> np.ndarray:
    qb, qcp, qcs = y[..., 0], y[..., 1], y[..., 2]
    s = 1.0 - (p['qmax_c'] - qb) / p['cmax_c']
    cb = p['ccb0_f'] + p['ccb1_f'] * s + p['ccb2_f'] * s**2 + p['ccb3_f'] * s**3
    ccp = p['ccp0_f'] + p['ccp1_f'] * np.exp(p['ccp2'] * s)
    return qb / cb - qcp / ccp - qcs / p['cs_f']


def test_interface_and_table1_checks(edge: NasaCircuitModel) -> None:
    assert edge.name == 'nasa_circuit'
    assert edge.state_names == ('qb_c', 'qcp_c', 'qcs_c')
    assert edge.capacity_ah == pytest.approx(2.85e4 / 3600)
    x = edge.initial_state(np.array([0.0, 0.4, 1.0]))
    np.testing.assert_allclose(x[:, 0], [300.0, 0.4 * 2.85e4 + 300.0, 2.88e4])
    np.testing.assert_allclose(edge.soc(x), [0.0, 0.4, 1.0], atol=1e-15)
    # At SOC 1, Cb = 1434 F and Vb = qmax/Cb = 20.1 V.
    assert float(edge.voltage(edge.initial_state(1.0), 0.0)) == pytest.approx(
        2.88e4 / (19.4 + 1576 + 41.7 - 203), rel=1e-12)
    assert float(edge.open_circuit_voltage(1.0)) == pytest.approx(20.08, abs=0.01)
    g = edge.soc_gradient(x)
    np.testing.assert_allclose(g, np.broadcast_to([1 / 2.85e4, 0, 0], (3, 3)))
    clamped = edge.clamp(np.array([[3.0e4, 5.0, 1.0], [100.0, 2.0, 3.0]]))
    np.testing.assert_allclose(clamped, [[2.88e4, 5.0, 1.0], [300.0, 2.0, 3.0]])
    np.testing.assert_allclose(edge.soc(clamped), [1.0, 0.0])
    _, r = edge.source_and_resistance(x)
    np.testing.assert_array_equal(r, 0.0)


def test_cs_branch_and_charge_are_exact_without_self_discharge() -> None:
    m = NasaCircuitModel(**{**TABLE1, 'rp_ohm': math.inf})
    i, n = 30.0, 300
    res = simulate(m, m.initial_state(0.9), 1.0, current_a=np.full(n, i))
    t = res.time_s
    tau_s = 2.77e-2 * 89.3
    np.testing.assert_allclose(res.states[:, 0], m.initial_state(0.9)[0] - i * t, rtol=1e-14)
    np.testing.assert_allclose(res.states[:, 2], tau_s * i * (1 - np.exp(-t / tau_s)),
                               rtol=1e-12)
    # At rest nothing moves, and with Rp the battery slowly self-discharges through v/Rp.
    x = m.initial_state(0.5)
    np.testing.assert_array_equal(m.step(x, 0.0, 3600.0), x)
    leaky = NasaCircuitModel(**TABLE1)
    drop = leaky.initial_state(0.5)[0] - leaky.step(x, 0.0, 10.0)[0]
    assert drop == pytest.approx(10.0 * float(leaky.voltage(x, 0.0)) / 1.0e4, rel=1e-12)


@pytest.mark.parametrize('dt_s', [1.0, 0.1])
def test_drone_discharge_within_1_mv_of_a_fine_reference(edge: NasaCircuitModel,
                                                         dt_s: float) -> None:
    rng = np.random.default_rng(540)
    legs = drone_legs(rng, mean_current_a=25.0, charge_c=0.9 * TABLE1['cmax_c'])
    ref = integrate_legs(reference_rhs(TABLE1), edge.initial_state(1.0), legs, dt_s,
                         rtol=1e-12, atol=1e-9)
    current = legs.sampled(dt_s)
    res = simulate(edge, edge.initial_state(1.0), dt_s, current_a=current)
    v_ref = reference_voltage(TABLE1, ref[:-1])
    err = np.max(np.abs(res.voltage_v - v_ref))
    assert res.voltage_v.min() < 17.0      # through the 17 V cut-off of paper 002
    assert err < 1e-3, f'max voltage error {err * 1e3:.4f} mV at dt {dt_s} s'


@pytest.mark.parametrize('rp_ohm', [1.0e4, 20.0])
def test_jacobians_match_central_differences(rp_ohm: float) -> None:
    m = NasaCircuitModel(**{**TABLE1, 'rp_ohm': rp_ohm})
    rng = np.random.default_rng(99)
    soc = rng.uniform(0.03, 0.99, 40)
    x = m.initial_state(soc)
    x[:, 1] = rng.uniform(0.0, 1.0, 40) * 2000.0 * rng.uniform(0, 0.05, 40)
    x[:, 2] = rng.uniform(0.0, 100.0, 40)
    current = rng.uniform(-10.0, 60.0, 40)
    # The step and the voltage are linear in qcp and qcs: a large step there avoids cancellation
    # against qb' ~ 1e4 C without any truncation error.
    steps = np.array([1e-3, 1.0, 1.0])
    for dt in (0.1, 1.0, 5.0):
        num_f = central_jacobian(lambda z, d=dt: m.step(z, current, d), x, rel_step=1e-7,
                                 abs_step=steps)
        np.testing.assert_allclose(m.state_jacobian(x, current, dt), num_f, rtol=1e-6,
                                   atol=1e-10)
    num_h = central_jacobian(lambda z: m.voltage(z, current), x, rel_step=1e-7, abs_step=steps)
    np.testing.assert_allclose(m.output_jacobian(x, current), num_h, rtol=1e-6, atol=1e-12)


def test_batch_shapes_and_broadcasting(edge: NasaCircuitModel) -> None:
    x = edge.initial_state(np.linspace(0.2, 0.9, 12).reshape(3, 4))
    i = np.array([5.0, 10.0, 20.0, 40.0])
    assert edge.step(x, i, 1.0).shape == (3, 4, 3)
    assert edge.voltage(x, i).shape == (3, 4)
    assert edge.voltage(x[0, 0], i).shape == (4,)
    assert edge.state_jacobian(x, i, 1.0).shape == (3, 4, 3, 3)
    assert edge.output_jacobian(x, i).shape == (3, 4, 3)
    assert edge.output_jacobian(x[0, 0], i).shape == (4, 3)
    np.testing.assert_array_equal(edge.step(x, i, 1.0)[2, 1], edge.step(x[2, 1], i[1], 1.0))
    np.testing.assert_array_equal(edge.state_jacobian(x, i, 1.0)[2, 1],
                                  edge.state_jacobian(x[2, 1], i[1], 1.0))


def test_power_input_draws_the_requested_power(edge: NasaCircuitModel) -> None:
    rng = np.random.default_rng(8)
    power = rng.uniform(150.0, 450.0, 900)
    res = simulate(edge, edge.initial_state(np.array([1.0, 0.8])), 1.0, power_w=power[:, None])
    np.testing.assert_allclose(res.power_w, np.broadcast_to(power[:, None], (900, 2)),
                               rtol=1e-12)
    # No ohmic term: the current is P / v exactly.
    x = edge.initial_state(0.5)
    assert float(current_for_power(edge, x, 500.0)) == pytest.approx(
        500.0 / float(edge.voltage(x, 0.0)), rel=1e-15)


@pytest.mark.parametrize(('change', 'message'), [
    ({'ccb0_f': -30.0}, r'Cb = .* must be > 0 for SOC in \[0, 1\], got -30 at SOC 0.000'),
    ({'ccp0_f': 2000.0}, r'Ccp = .* must be > 0'),
    ({'rcp0_ohm': -0.01}, r'Rcp = .* must be > 0'),
    ({'cmax_c': 3.0e4}, 'cmax_c must not exceed qmax_c'),
    ({'rp_ohm': 0.0}, 'rp_ohm must be > 0'),
    ({'cs_f': -1.0}, 'cs_f must be a positive finite number, got -1.0'),
    ({'rcp2': math.nan}, 'rcp2 must be a finite number'),
    ({'ccb0_f': 1.0}, 'open-circuit voltage qb/Cb must increase'),
])
def test_invalid_parameters_are_rejected(change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        NasaCircuitModel(**{**TABLE1, **change})


def test_model_is_frozen(edge: NasaCircuitModel) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        edge.rs_ohm = 1.0  # type: ignore[misc]
