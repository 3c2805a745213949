"""Thevenin 1RC model: analytic solution, fine-step reference, Jacobians, SOC tables, shapes."""
from __future__ import annotations

import numpy as np
import pytest

from bhm_nodes.models import current_for_power, RcModel, simulate
from bhm_nodes.models.ocv import PolynomialOcv
from tests.unit.model_references import central_jacobian, drone_legs, integrate_legs

PAPER000_OCV = (3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319)
SOC_BP = (0.0, 0.2, 0.5, 0.8, 1.0)
R0_TABLE = (0.030, 0.022, 0.020, 0.021, 0.024)
RP_TABLE = (0.025, 0.015, 0.012, 0.013, 0.016)
CP_TABLE = (1200.0, 2000.0, 2500.0, 2400.0, 2000.0)
CAPACITY_AH = 3.0


@pytest.fixture
def constant_model() -> RcModel:
    return RcModel.from_parameters(ocv=PolynomialOcv(PAPER000_OCV, scale=6.0), r0_ohm=0.0703,
                                   r1_ohm=0.0481, c1_f=750.6747, capacity_ah=6.0,
                                   coulombic_efficiency=0.98)


@pytest.fixture
def table_model() -> RcModel:
    return RcModel.from_parameters(ocv=PolynomialOcv(PAPER000_OCV), r0_ohm=R0_TABLE, r1_ohm=RP_TABLE,
                         c1_f=CP_TABLE, capacity_ah=CAPACITY_AH, soc_breakpoints=SOC_BP)


def test_constant_current_matches_the_analytic_solution(constant_model: RcModel) -> None:
    m = constant_model
    i, dt, n = 25.0, 1.0, 600
    up0 = 0.3
    x0 = np.array([0.9, up0])
    res = simulate(m, x0, dt, current_a=np.full(n, i))
    t = res.time_s
    tau = 0.0481 * 750.6747
    soc = 0.9 - 0.98 * i * t / (6.0 * 3600.0)
    up = up0 * np.exp(-t / tau) + 0.0481 * i * (1.0 - np.exp(-t / tau))
    np.testing.assert_allclose(res.states[:, 0], soc, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.states[:, 1], up, rtol=0, atol=1e-12)
    v = m.ocv.voltage(soc[:-1]) - 0.0703 * i - up[:-1]
    np.testing.assert_allclose(res.voltage_v, v, rtol=0, atol=1e-11)
    # Irregular steps land on the same exact solution (zero-order hold is exact here).
    dts = np.full(n // 2, 2.0)
    dts[::3] = 0.5
    res2 = simulate(m, x0, dts, current_a=np.full(n // 2, i))
    t2 = res2.time_s[-1]
    expected = up0 * np.exp(-t2 / tau) + 0.0481 * i * (1.0 - np.exp(-t2 / tau))
    assert res2.states[-1, 1] == pytest.approx(expected, abs=1e-12)


def test_constant_parameters_keep_the_previous_behaviour(constant_model: RcModel) -> None:
    m = constant_model
    (tau,) = m.time_constants_s(0.5)
    assert (m.name, m.state_names, tau) == ('thevenin', ('soc', 'v1_v'),
                                            pytest.approx(0.0481 * 750.6747))
    jac = m.state_jacobian(np.array([0.5, 0.1]), 10.0, 2.0)
    np.testing.assert_allclose(jac, [[1.0, 0.0], [0.0, np.exp(-2.0 / tau)]], atol=1e-15)
    e, r = m.source_and_resistance(np.array([0.5, 0.1]))
    assert r == pytest.approx(0.0703)
    assert e == pytest.approx(float(m.ocv.voltage(0.5)) - 0.1)


@pytest.mark.parametrize('dt_s', [1.0, 0.1])
def test_drone_discharge_within_1_mv_of_a_fine_reference(table_model: RcModel,
                                                         dt_s: float) -> None:
    m = table_model
    rng = np.random.default_rng(20240601)
    legs = drone_legs(rng, mean_current_a=3.0 * CAPACITY_AH, charge_c=0.93 * CAPACITY_AH * 3600)
    q_c = CAPACITY_AH * 3600.0

    def rhs(_t: float, y: np.ndarray, i: float) -> np.ndarray:
        s, up = y
        rp = np.interp(s, SOC_BP, RP_TABLE)
        cp = np.interp(s, SOC_BP, CP_TABLE)
        return np.array([-i / q_c, -up / (rp * cp) + i / cp])

    ref = integrate_legs(rhs, np.array([1.0, 0.0]), legs, dt_s)
    current = legs.sampled(dt_s)
    res = simulate(m, m.initial_state(1.0), dt_s, current_a=current)
    v_ref = (m.ocv.voltage(ref[:-1, 0]) - np.interp(ref[:-1, 0], SOC_BP, R0_TABLE) * current
             - ref[:-1, 1])
    err = np.max(np.abs(res.voltage_v - v_ref))
    assert res.states[-1, 0] < 0.1      # a full discharge
    assert err < 1e-3, f'max voltage error {err * 1e3:.4f} mV at dt {dt_s} s'


def test_soc_tables_interpolate_and_clamp(table_model: RcModel) -> None:
    m = table_model
    soc = np.array([-0.2, 0.0, 0.1, 0.2, 0.65, 1.0, 1.3])
    r0 = m.resistance_ohm(soc)
    np.testing.assert_allclose(r0, [0.030, 0.030, 0.026, 0.022, 0.0205, 0.024, 0.024])
    (tau,) = m.time_constants_s(soc)
    np.testing.assert_allclose(tau[[0, 1, -1]], [0.025 * 1200, 0.025 * 1200, 0.016 * 2000])
    # Voltage uses r0 at the state's SOC.
    x = m.initial_state(0.1)
    assert float(m.voltage(x, 10.0)) == pytest.approx(float(m.ocv.voltage(0.1)) - 0.26)


def test_tables_of_equal_values_reproduce_the_constant_model() -> None:
    ocv = PolynomialOcv(PAPER000_OCV)
    const = RcModel.from_parameters(ocv=ocv, r0_ohm=0.02, r1_ohm=0.015, c1_f=2000.0,
                                    capacity_ah=3.0)
    table = RcModel(ocv=ocv, capacity_ah=3.0, r0_ohm=(0.02,) * 3, r_ohm=((0.015,) * 3,),
                    c_f=((2000.0,) * 3,), soc_breakpoints=(0.0, 0.5, 1.0))
    x = np.array([[0.7, 0.05], [0.2, 0.01]])
    np.testing.assert_allclose(table.step(x, 8.0, 1.0), const.step(x, 8.0, 1.0), rtol=1e-15)
    np.testing.assert_allclose(table.state_jacobian(x, 8.0, 1.0),
                               const.state_jacobian(x, 8.0, 1.0), rtol=1e-15)


@pytest.mark.parametrize('current_a', [12.0, -4.0])
def test_jacobians_match_central_differences(table_model: RcModel,
                                             current_a: float) -> None:
    m = table_model
    rng = np.random.default_rng(7)
    x = np.stack([rng.uniform(0.03, 0.97, 20), rng.uniform(-0.05, 0.2, 20)], axis=-1)
    dt = 1.0
    num_f = central_jacobian(lambda z: m.step(z, current_a, dt), x, abs_step=1e-7)
    np.testing.assert_allclose(m.state_jacobian(x, current_a, dt), num_f, rtol=1e-6, atol=1e-9)
    num_h = central_jacobian(lambda z: m.voltage(z, current_a), x, abs_step=1e-7)
    np.testing.assert_allclose(m.output_jacobian(x, current_a), num_h, rtol=1e-6, atol=1e-8)
    # The dR/dsoc terms are really there (not a diagonal Jacobian).
    assert np.all(np.abs(m.state_jacobian(x, current_a, dt)[:, 1, 0]) > 0)


def test_batch_shapes_and_broadcasting(table_model: RcModel) -> None:
    m = table_model
    rng = np.random.default_rng(3)
    x = np.stack([rng.uniform(0.1, 0.9, (4, 5)), rng.uniform(0, 0.1, (4, 5))], axis=-1)
    i = rng.uniform(1, 10, 5)
    assert m.step(x, i, 1.0).shape == (4, 5, 2)
    assert m.voltage(x, i).shape == (4, 5)
    assert m.state_jacobian(x, i, 1.0).shape == (4, 5, 2, 2)
    assert m.output_jacobian(x, i).shape == (4, 5, 2)
    assert m.soc_gradient(x).shape == (4, 5, 2)
    one = m.step(x[2, 3], i[3], 1.0)
    np.testing.assert_array_equal(m.step(x, i, 1.0)[2, 3], one)
    np.testing.assert_array_equal(m.state_jacobian(x, i, 1.0)[2, 3],
                                  m.state_jacobian(x[2, 3], i[3], 1.0))
    with pytest.raises(ValueError, match=r'shape \(\.\.\., 2\)'):
        m.step(np.zeros(3), 1.0, 1.0)


def test_power_input_draws_the_requested_power(table_model: RcModel) -> None:
    m = table_model
    rng = np.random.default_rng(11)
    power = rng.uniform(10.0, 40.0, 900)
    res = simulate(m, m.initial_state(np.array([1.0, 0.8])), 1.0, power_w=power[:, None])
    assert res.current_a.shape == (900, 2)
    np.testing.assert_allclose(res.power_w, np.broadcast_to(power[:, None], (900, 2)),
                               rtol=1e-12)
    # Higher root excluded: the current is the one with the higher terminal voltage.
    e, r = m.source_and_resistance(res.states[:-1])
    assert np.all(res.current_a < e / (2 * r))
    # A power beyond e^2/(4r) cannot be drawn: NaN.
    x = m.initial_state(0.5)
    e, r = m.source_and_resistance(x)
    assert np.isnan(current_for_power(m, x, 1.01 * e * e / (4 * r)))


@pytest.mark.parametrize(('kwargs', 'message'), [
    ({'r0_ohm': -0.01}, 'r0_ohm must be positive'),
    ({'r1_ohm': (0.01, 0.02)},
     r'r1_ohm needs 1 value \(a constant: fewer than 2 SOC breakpoints\), got 2'),
    ({'capacity_ah': 0.0}, 'capacity_ah must be a positive'),
    ({'coulombic_efficiency': 1.2}, 'coulombic_efficiency must be in'),
    ({'soc_breakpoints': (0.0, 0.5, 0.4), 'r0_ohm': (0.1, 0.1, 0.1)}, 'increase strictly'),
    ({'soc_breakpoints': (0.0, 1.0), 'c1_f': (1.0, 2.0, 3.0)},
     r'c1_f needs 1 value or 2 \(one per SOC breakpoint\), got 3'),
])
def test_invalid_parameters_are_rejected(kwargs: dict, message: str) -> None:
    args = {'ocv': PolynomialOcv(PAPER000_OCV), 'r0_ohm': 0.02, 'r1_ohm': 0.01, 'c1_f': 1000.0,
            'capacity_ah': 3.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        RcModel.from_parameters(**args)
