"""Dual polarization 2RC model (paper 001 eq 2.1): exactness, fine reference, Jacobians, shapes."""
from __future__ import annotations

import numpy as np
import pytest

from bhm_nodes.models import RcModel, simulate
from bhm_nodes.models.ocv import PolynomialOcv, TableOcv
from tests.unit.model_references import central_jacobian, drone_legs, integrate_legs

PAPER000_OCV = (3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319)
SOC_BP = (0.0, 0.1, 0.3, 0.6, 0.9, 1.0)
TABLES = {
    'r0_ohm': (0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
    'r1_ohm': (0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
    'c1_f': (15000.0, 20000.0, 26000.0, 27000.0, 25000.0, 22000.0),
    'r2_ohm': (0.060, 0.035, 0.026, 0.025, 0.030, 0.045),
    'c2_f': (4000.0, 8000.0, 10000.0, 11000.0, 9000.0, 6000.0),
}
CAPACITY_AH = 4.18


@pytest.fixture
def table_model() -> RcModel:
    return RcModel.from_parameters(ocv=PolynomialOcv(PAPER000_OCV), capacity_ah=CAPACITY_AH,
                    soc_breakpoints=SOC_BP, **TABLES)


@pytest.fixture
def paper001_cell() -> RcModel:
    """Paper 001 Table 2 (R1 assumed = R2, as the preset), constants."""
    return RcModel.from_time_constants(ocv=PolynomialOcv(PAPER000_OCV), capacity_ah=4.18,
                                       r0_ohm=0.044, r_ohm=(0.0253, 0.0253),
                                       tau_s=(668.0, 270.0), coulombic_efficiency=0.99)


def test_interface_names(table_model: RcModel) -> None:
    assert table_model.name == 'rc2'
    assert table_model.state_names == ('soc', 'v1_v', 'v2_v')
    assert table_model.n_states == 3
    np.testing.assert_array_equal(table_model.initial_state([0.5, 1.0]),
                                  [[0.5, 0, 0], [1.0, 0, 0]])


def test_constant_current_matches_the_analytic_solution(paper001_cell: RcModel) -> None:
    m = paper001_cell
    tau1, tau2 = m.time_constants_s(0.5)
    assert (float(tau1), float(tau2)) == pytest.approx((668.0, 270.0))
    i, n = 10.0, 1200
    x0 = np.array([0.95, 0.05, -0.02])
    res = simulate(m, x0, 1.0, current_a=np.full(n, i))
    t = res.time_s
    v1 = 0.05 * np.exp(-t / 668.0) + 0.0253 * i * (1 - np.exp(-t / 668.0))
    v2 = -0.02 * np.exp(-t / 270.0) + 0.0253 * i * (1 - np.exp(-t / 270.0))
    soc = 0.95 - 0.99 * i * t / (4.18 * 3600)
    np.testing.assert_allclose(res.states[:, 0], soc, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.states[:, 1], v1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.states[:, 2], v2, rtol=0, atol=1e-12)
    v = m.ocv.voltage(soc) - 0.044 * i - v1 - v2
    np.testing.assert_allclose(res.voltage_v, v[:-1], rtol=0, atol=1e-11)


@pytest.mark.parametrize('dt_s', [1.0, 0.1])
def test_drone_discharge_within_1_mv_of_a_fine_reference(table_model: RcModel,
                                                         dt_s: float) -> None:
    m = table_model
    rng = np.random.default_rng(1001)
    legs = drone_legs(rng, mean_current_a=2.6 * CAPACITY_AH,
                      charge_c=0.93 * CAPACITY_AH * 3600)
    q_c = CAPACITY_AH * 3600.0

    def table(key: str, s: float) -> float:
        return float(np.interp(s, SOC_BP, TABLES[key]))

    def rhs(_t: float, y: np.ndarray, i: float) -> np.ndarray:
        s, v1, v2 = y
        r1, c1, r2, c2 = (table(k, s) for k in ('r1_ohm', 'c1_f', 'r2_ohm', 'c2_f'))
        return np.array([-i / q_c, -v1 / (r1 * c1) + i / c1, -v2 / (r2 * c2) + i / c2])

    ref = integrate_legs(rhs, np.array([1.0, 0.0, 0.0]), legs, dt_s)
    current = legs.sampled(dt_s)
    res = simulate(m, m.initial_state(1.0), dt_s, current_a=current)
    s_ref = ref[:-1, 0]
    v_ref = (m.ocv.voltage(s_ref) - np.interp(s_ref, SOC_BP, TABLES['r0_ohm']) * current
             - ref[:-1, 1] - ref[:-1, 2])
    err = np.max(np.abs(res.voltage_v - v_ref))
    assert res.states[-1, 0] < 0.1
    assert err < 1e-3, f'max voltage error {err * 1e3:.4f} mV at dt {dt_s} s'


@pytest.mark.parametrize('current_a', [15.0, -3.0, 0.0])
def test_jacobians_match_central_differences(table_model: RcModel, current_a: float) -> None:
    m = table_model
    rng = np.random.default_rng(17)
    x = np.stack([rng.uniform(0.02, 0.98, 30), rng.uniform(-0.1, 0.4, 30),
                  rng.uniform(-0.1, 0.4, 30)], axis=-1)
    num_f = central_jacobian(lambda z: m.step(z, current_a, 1.0), x, abs_step=1e-7)
    np.testing.assert_allclose(m.state_jacobian(x, current_a, 1.0), num_f, rtol=1e-6,
                               atol=1e-9)
    num_h = central_jacobian(lambda z: m.voltage(z, current_a), x, abs_step=1e-7)
    jac_h = m.output_jacobian(x, current_a)
    np.testing.assert_allclose(jac_h, num_h, rtol=1e-6, atol=1e-8)
    # Paper 001's eq 2.4 in this state order: [dOCV/dsoc - i dRi/dsoc, -1, -1].
    s = x[:, 0]
    np.testing.assert_array_equal(jac_h[:, 1:], -1.0)
    if current_a == 0.0:
        np.testing.assert_allclose(jac_h[:, 0], m.ocv.slope(s), rtol=1e-12)


def test_state_jacobian_with_per_sample_time_steps(table_model: RcModel) -> None:
    m = table_model
    x = np.array([[0.5, 0.1, 0.05], [0.2, 0.3, 0.1]])
    dt = np.array([0.5, 2.0])
    jac = m.state_jacobian(x, 10.0, dt)
    for k in range(2):
        np.testing.assert_array_equal(jac[k], m.state_jacobian(x[k], 10.0, dt[k]))


def test_batch_shapes_and_broadcasting(table_model: RcModel) -> None:
    m = table_model
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(0.1, 0.9, (3, 7, 1)), rng.uniform(0, 0.2, (3, 7, 2))],
                       axis=-1)
    i = rng.uniform(0.0, 20.0, (3, 1))
    assert m.step(x, i, 0.5).shape == (3, 7, 3)
    assert m.voltage(x, i).shape == (3, 7)
    assert m.state_jacobian(x, i, 0.5).shape == (3, 7, 3, 3)
    assert m.output_jacobian(x, i).shape == (3, 7, 3)
    np.testing.assert_array_equal(m.step(x, i, 0.5)[1, 4], m.step(x[1, 4], i[1, 0], 0.5))
    # One state, many currents: the batch comes from the current.
    assert m.step(x[0, 0], np.array([1.0, 2.0, 3.0]), 1.0).shape == (3, 3)
    res = simulate(m, m.initial_state(np.array([0.9, 0.6])), 1.0,
                   current_a=np.ones((10, 4, 1)))
    assert res.states.shape == (11, 4, 2, 3)
    assert res.voltage_v.shape == (10, 4, 2)


def test_power_input_draws_the_requested_power(paper001_cell: RcModel) -> None:
    m = paper001_cell
    rng = np.random.default_rng(23)
    power = rng.uniform(10.0, 45.0, 1500)   # one cell of a 7S8P pack at 0.6-2.7 kW
    res = simulate(m, m.initial_state(1.0), 1.0, power_w=power)
    np.testing.assert_allclose(res.power_w, power, rtol=1e-12)
    assert np.all(np.diff(res.states[:, 0]) < 0)
    # Beyond what can be drawn (the voltage collapses), NaN, and NaN thereafter.
    res2 = simulate(m, m.initial_state(0.2), 1.0, power_w=np.full(5, 1.0e3))
    assert np.all(np.isnan(res2.current_a))


def test_table_ocv_and_clamp(table_model: RcModel) -> None:
    m = RcModel.from_parameters(ocv=TableOcv((0.0, 0.5, 1.0), (3.0, 3.7, 4.2)), capacity_ah=2.0,
                 soc_breakpoints=(), r0_ohm=(0.05,), r1_ohm=(0.01,), c1_f=(1000.0,),
                 r2_ohm=(0.02,), c2_f=(5000.0,))
    assert float(m.voltage(m.initial_state(0.25), 0.0)) == pytest.approx(3.35)
    x = np.array([[1.2, 0.1, 0.2], [-0.1, 0.3, 0.4]])
    np.testing.assert_array_equal(m.clamp(x), [[1.0, 0.1, 0.2], [0.0, 0.3, 0.4]])
    assert m.clamp(x) is not x
    np.testing.assert_array_equal(table_model.soc_gradient(x), [[1, 0, 0], [1, 0, 0]])


@pytest.mark.parametrize(('change', 'message'), [
    ({'r1_ohm': (0.01, 0.02)}, r'r1_ohm needs 1 value or 6 \(one per SOC breakpoint\), got 2'),
    ({'c2_f': (1.0, 2.0, 3.0, 4.0, 5.0, -6.0)}, 'c2_f must be positive finite'),
    ({'r0_ohm': (0.0,)}, 'r0_ohm must be positive finite'),
    ({'soc_breakpoints': (0.0, 0.1, 0.3, 0.6, 0.9, 1.1)}, r'SOC fractions in \[0, 1\]'),
    ({'capacity_ah': -1.0}, 'capacity_ah must be a positive finite number, got -1.0'),
    ({'coulombic_efficiency': 0.2}, r'coulombic_efficiency must be in \[0.5, 1\], got 0.2'),
])
def test_invalid_parameters_are_rejected(change: dict, message: str) -> None:
    args = {'ocv': PolynomialOcv(PAPER000_OCV), 'capacity_ah': CAPACITY_AH,
            'soc_breakpoints': SOC_BP, **TABLES}
    args.update(change)
    with pytest.raises(ValueError, match=message):
        RcModel.from_parameters(**args)


def test_a_single_breakpoint_cannot_hold_a_table() -> None:
    with pytest.raises(ValueError, match='needs 1 value'):
        RcModel.from_parameters(ocv=PolynomialOcv(PAPER000_OCV), capacity_ah=1.0,
                                soc_breakpoints=(0.5,), r0_ohm=(0.1, 0.2), r1_ohm=(0.1,),
                                c1_f=(1.0,), r2_ohm=(0.1,), c2_f=(1.0,))
