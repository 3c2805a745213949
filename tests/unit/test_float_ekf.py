"""The filters on floats (`FloatExtendedKalmanFilter`, `FloatCoulombCounter`) are the array ones.

`make_estimator` runs the EKF and Coulomb counting on tuples of floats for the models with the
`FloatStateModel` methods. These tests hold them to the array filters (`ExtendedKalmanFilter`,
`CoulombCounter`) step by step over long runs with irregular time steps, charge, discharge and
rest, a separate output current, noisy voltages, both clamped ends of the SOC range, resets and
assignments of the state and covariance. The two sum their small products in different orders
(OpenBLAS fuses multiply-adds), so they agree to round-off (1e-12), not bit for bit.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
import warnings

import numpy as np
from numpy.typing import NDArray
import pytest

from bhm_nodes.core.adaptive import ResistanceAugmentedModel
from bhm_nodes.core.battery import FilterTuning, load_battery
from bhm_nodes.core.estimators import (CoulombCounter, ExtendedKalmanFilter, FloatCoulombCounter,
                                       FloatExtendedKalmanFilter, StepResult, _float_kernels,
                                       make_estimator)
from bhm_nodes.core.models import (BatteryModel, NasaCircuitModel, Rc2Model, TheveninModel,
                                   has_float_state)
from bhm_nodes.core.ocv import PolynomialOcv, TableOcv
from bhm_nodes.core.tracker import SocEstimate, SocTracker, TrackerConfig, Sample

FloatArray = NDArray[np.float64]

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SOC_BP = (0.0, 0.1, 0.3, 0.6, 0.9, 1.0)
N_STEPS = 10_000
RTOL = 1e-12


def _thevenin_tables() -> TheveninModel:
    """A 4S Thevenin model whose r0, rp and cp all follow SOC tables."""
    return TheveninModel(ocv=PolynomialOcv((3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319),
                                           scale=4.0),
                         r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                         rp_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                         cp_f=(900.0, 1200.0, 1500.0, 1600.0, 1400.0, 1000.0),
                         capacity_ah=2.0, coulombic_efficiency=0.98, soc_breakpoints=SOC_BP)


def _rc2_tables() -> Rc2Model:
    """A 4S 2RC model with SOC tables and a tabulated OCV (piecewise-constant slope)."""
    ocv = TableOcv(soc=SOC_BP, voltage_v=(3.0, 3.45, 3.62, 3.80, 4.05, 4.18), scale=4.0)
    return Rc2Model(ocv=ocv, capacity_ah=2.0, soc_breakpoints=SOC_BP,
                    r0_ohm=(0.060, 0.048, 0.044, 0.043, 0.045, 0.050),
                    r1_ohm=(0.040, 0.030, 0.025, 0.024, 0.026, 0.030),
                    c1_f=(15000.0, 20000.0, 26000.0, 27000.0, 25000.0, 22000.0),
                    r2_ohm=(0.060, 0.035, 0.026, 0.025, 0.030, 0.045),
                    c2_f=(400.0, 800.0, 1000.0, 1100.0, 900.0, 600.0), coulombic_efficiency=0.99)


TUNING_2 = FilterTuning(initial_std=(0.05, 0.05), process_noise_density=(1e-7, 1e-3),
                        voltage_noise_std_v=0.03, current_noise_std_a=0.2)
TUNING_3 = FilterTuning(initial_std=(0.05, 0.05, 0.05), process_noise_density=(1e-7, 1e-4, 1e-3),
                        voltage_noise_std_v=0.03, current_noise_std_a=0.3)


def _cases() -> dict[str, tuple[BatteryModel, FilterTuning]]:
    pack = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    uav = load_battery(CONFIG / 'battery_paper001_uav.yaml')
    edge = load_battery(CONFIG / 'battery_paper002_edge540t.yaml')
    return {
        'thevenin_constant': (pack.model, pack.tuning),
        'thevenin_tables': (_thevenin_tables(), TUNING_2),
        # Without the current-sensor term: the process noise is diagonal.
        'thevenin_tables_no_current_noise': (
            _thevenin_tables(), dataclasses.replace(TUNING_2, current_noise_std_a=0.0)),
        'rc2_pack': (uav.model, uav.tuning),
        'rc2_tables': (_rc2_tables(), TUNING_3),
        'nasa_edge540t': (edge.model, edge.tuning),
    }


CASES = _cases()


@dataclass(frozen=True)
class Inputs:
    """The inputs of every step of a run, and where the run resets or assigns the filter."""

    dt_s: list[float]
    current_a: list[float]
    voltage_v: list[float]
    output_current_a: list[float | None]
    resets: dict[int, tuple[FloatArray, FloatArray | None]]
    assignments: dict[int, tuple[FloatArray, FloatArray]]


def _inputs(model: BatteryModel, tuning: FilterTuning, seed: int, n: int = N_STEPS) -> Inputs:
    """A flight that charges past full, rests, and discharges past empty, with noisy voltages.

    Current legs of 1-60 steps at C-rates from -1.5 (charge) to 4, one in ten at zero;
    irregular steps from 5 ms to 2 s with a few gaps of 5-20 s. The truth is the filter's own
    model (clamped), its voltage offset upwards while it charges past full and downwards once
    it is empty, so the filter is pushed against both ends of the SOC range. The second half
    measures the output current separately (with its own noise).
    """
    rng = np.random.default_rng(seed)
    capacity = model.capacity_ah
    dt, current = [], []
    while len(dt) < n:
        legs = int(rng.integers(1, 61))
        level = 0.0 if rng.random() < 0.1 else float(rng.uniform(-1.5, 4.0)) * capacity
        for _ in range(legs):
            gap = rng.random() < 0.003
            dt.append(float(rng.uniform(5.0, 20.0)) if gap else float(rng.uniform(0.005, 2.0)))
            current.append(level)
    dt, current = dt[:n], current[:n]
    # Charge for the first 6 %, then the drawn profile (a mean of about 1.25 C: empty after
    # some 3000 steps of 1 s on average, so the run ends well past empty).
    n_charge = n // 16
    current[:n_charge] = [-0.5 * capacity] * n_charge
    x = model.initial_state(0.97)
    volts = []
    for k in range(n):
        x = model.clamp(model.step(x, current[k], dt[k]))
        soc = float(model.soc(x))
        offset = 0.3 if k < n_charge else -0.3 if soc <= 1e-9 else 0.0
        volts.append(float(model.voltage(x, current[k])) + offset + float(rng.normal(0.0, 0.02)))
    i_out: list[float | None] = [None] * (n // 2) + [
        i + float(rng.normal(0.0, 0.05 * capacity)) for i in current[n // 2:]]
    # A correlated covariance on the tuning's scale of each state (positive definite).
    a = rng.normal(size=(model.n_states, model.n_states))
    std = np.asarray(tuning.initial_std)
    p_full = (a @ a.T + np.eye(model.n_states)) * np.outer(std, std)
    resets = {n // 3: (model.initial_state(0.5), p_full),
              2 * n // 3: (model.initial_state(0.2), None)}
    assignments = {n // 2: (model.initial_state(0.35), 0.5 * p_full)}
    return Inputs(dt, current, volts, i_out, resets, assignments)


@dataclass
class Trace:
    """Everything a run produced, step by step."""

    x: FloatArray
    p: FloatArray
    results: FloatArray   # voltage_pred_v, innovation_v, innovation_std_v
    soc: FloatArray
    soc_std: FloatArray


def _run(est: CoulombCounter, inputs: Inputs) -> Trace:
    n = len(inputs.dt_s)
    xs, ps = np.empty((n, est.model.n_states)), np.empty((n, est.model.n_states,
                                                             est.model.n_states))
    results, socs, stds = np.empty((n, 3)), np.empty(n), np.empty(n)
    est.reset(est.model.initial_state(0.9))
    for k in range(n):
        if k in inputs.resets:
            est.reset(*inputs.resets[k])
        if k in inputs.assignments:
            est.x, est.p = inputs.assignments[k]
        r = est.step(inputs.dt_s[k], inputs.current_a[k], inputs.voltage_v[k],
                     inputs.output_current_a[k])
        assert type(r) is StepResult
        xs[k], ps[k] = est.x, est.p
        results[k] = (r.voltage_pred_v, r.innovation_v, r.innovation_std_v)
        socs[k], stds[k] = est.soc, est.soc_std
    return Trace(xs, ps, results, socs, stds)


def _assert_close(got: FloatArray, want: FloatArray, scale: FloatArray | float,
                  label: str) -> None:
    """`|got - want| <= RTOL * (|want| + scale)` everywhere (`scale` broadcasts)."""
    excess = np.abs(got - want) - RTOL * (np.abs(want) + scale)
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    assert np.all(excess <= 0.0), (f'{label}: at {worst} got {got[worst]!r}, want '
                                   f'{want[worst]!r}')


def _assert_traces_agree(got: Trace, want: Trace, voltage_v: list[float]) -> None:
    """Agreement to `RTOL` of every quantity, relative to its natural scale.

    A state component against the largest it gets in the run (a polarization voltage crosses
    zero), a covariance entry against `sqrt(P_ii P_jj)` of its step, the innovation against the
    measured voltage it is the difference from, the SOC against 1.
    """
    _assert_close(got.x, want.x, np.max(np.abs(want.x), axis=0), 'x')
    d = np.sqrt(np.abs(np.diagonal(want.p, axis1=1, axis2=2)))
    _assert_close(got.p, want.p, d[:, :, None] * d[:, None, :], 'p')
    assert np.array_equal(got.p, np.swapaxes(got.p, 1, 2)), 'p is symmetric'
    _assert_close(got.results[:, 0], want.results[:, 0], 0.0, 'voltage_pred_v')
    _assert_close(got.results[:, 1], want.results[:, 1], np.abs(np.asarray(voltage_v)),
                  'innovation_v')
    _assert_close(got.results[:, 2], want.results[:, 2], 0.0, 'innovation_std_v')
    _assert_close(got.soc, want.soc, 1.0, 'soc')
    _assert_close(got.soc_std, want.soc_std, 0.0, 'soc_std')


@pytest.mark.parametrize('key', sorted(CASES))
def test_float_ekf_is_the_array_ekf(key: str) -> None:
    model, tuning = CASES[key]
    inputs = _inputs(model, tuning, seed=sorted(CASES).index(key))
    float_ekf = make_estimator('ekf', model, tuning)
    assert type(float_ekf) is FloatExtendedKalmanFilter
    got = _run(float_ekf, inputs)
    want = _run(ExtendedKalmanFilter(model, tuning), inputs)
    assert len(got.soc) >= 10_000
    _assert_traces_agree(got, want, inputs.voltage_v)
    # The run covers what it is meant to: both clamped ends (many steps each), charge, rest.
    assert np.sum(np.abs(got.soc - 1.0) < 1e-12) > 10
    assert np.sum(np.abs(got.soc) < 1e-12) > 10
    assert min(inputs.current_a) < 0.0 and 0.0 in inputs.current_a
    assert np.all(np.isfinite(got.p))


@pytest.mark.parametrize('key', ['thevenin_constant', 'rc2_tables', 'nasa_edge540t'])
def test_float_coulomb_counter_is_the_array_one(key: str) -> None:
    model, tuning = CASES[key]
    inputs = _inputs(model, tuning, seed=11, n=3000)
    cc = make_estimator('cc', model, tuning)
    assert type(cc) is FloatCoulombCounter
    got, want = _run(cc, inputs), _run(CoulombCounter(model, tuning), inputs)
    _assert_traces_agree(got, want, inputs.voltage_v)
    assert np.all(got.results[:, 2] == 0.0)


def test_make_estimator_picks_floats_only_where_the_model_has_them() -> None:
    for model, tuning in CASES.values():
        assert has_float_state(model)
        ekf = make_estimator('ekf', model, tuning)
        assert type(ekf) is FloatExtendedKalmanFilter
        assert isinstance(ekf, ExtendedKalmanFilter) and ekf.name == 'ekf'
        assert ekf.model is model and ekf.tuning is tuning
        assert type(make_estimator('cc', model, tuning)) is FloatCoulombCounter
    model, tuning = CASES['thevenin_constant']
    # The resistance-augmented model (the joint estimators) has no float methods.
    joint = make_estimator('ekf_joint', model, tuning)
    assert type(joint) is ExtendedKalmanFilter and joint.name == 'ekf'
    assert isinstance(joint.model, ResistanceAugmentedModel)
    # A model with the array methods alone gets the array filters.
    plain = _Plain(model)
    assert not has_float_state(plain)
    assert type(make_estimator('ekf', plain, tuning)) is ExtendedKalmanFilter
    assert type(make_estimator('cc', plain, tuning)) is CoulombCounter
    with pytest.raises(TypeError, match='no FloatStateModel methods'):
        FloatExtendedKalmanFilter(plain, tuning)  # type: ignore[arg-type]


class _Plain:
    """A model offering the `BatteryModel` methods alone (no float methods)."""

    def __init__(self, model: BatteryModel) -> None:
        for name in ('name', 'state_names', 'capacity_ah', 'n_states', 'initial_state', 'step',
                     'voltage', 'source_and_resistance', 'soc', 'soc_gradient', 'clamp',
                     'state_jacobian', 'output_jacobian'):
            setattr(self, name, getattr(model, name))


def test_state_and_covariance_read_and_assign_as_arrays() -> None:
    model, tuning = CASES['rc2_tables']
    est = make_estimator('ekf', model, tuning)
    ref = ExtendedKalmanFilter(model, tuning)
    x0 = model.initial_state(0.6)
    p0 = np.diag([1e-3, 2e-4, 3e-4]) + 1e-5
    for e in (est, ref):
        e.reset(x0, p0)
    x, p = est.x, est.p
    assert isinstance(x, np.ndarray) and x.shape == (3,) and x.dtype == np.float64
    assert isinstance(p, np.ndarray) and p.shape == (3, 3) and p.dtype == np.float64
    np.testing.assert_array_equal(x, ref.x)
    np.testing.assert_array_equal(p, ref.p)
    # A copy: changing it leaves the filter alone; assigning it does not.
    x[0] = 0.1
    p[0, 0] = 1.0
    assert est.soc == 0.6 and est.p[0, 0] != 1.0
    est.x, ref.x = x, x.copy()
    est.p, ref.p = p, p.copy()
    assert est.soc == pytest.approx(0.1, abs=0.0) and est.soc_std == 1.0
    for _ in range(50):
        r_est, r_ref = est.step(0.5, 3.0, 14.2), ref.step(0.5, 3.0, 14.2)
        assert r_est.innovation_v == pytest.approx(r_ref.innovation_v, rel=RTOL, abs=RTOL * 14.2)
    np.testing.assert_allclose(est.x, ref.x, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(est.p, ref.p, rtol=1e-11, atol=RTOL * np.abs(ref.p).max())
    # Ill-shaped values are refused rather than stored.
    with pytest.raises(ValueError, match=r'state of shape \(3,\)'):
        est.x = np.zeros(2)
    with pytest.raises(ValueError, match=r'covariance of shape \(3, 3\)'):
        est.p = np.eye(2)
    with pytest.raises(ValueError, match=r'state of shape \(3,\)'):
        est.reset(np.zeros(4))


def test_a_nan_voltage_gives_what_the_array_filter_gives() -> None:
    model, tuning = CASES['thevenin_tables']
    est, ref = make_estimator('ekf', model, tuning), ExtendedKalmanFilter(model, tuning)
    for e in (est, ref):
        e.reset(model.initial_state(0.7))
    for v in (14.9, float('nan'), 14.8, 14.8):
        r_est, r_ref = est.step(1.0, 5.0, v), ref.step(1.0, 5.0, v)
        for a, b in zip(dataclasses.astuple(r_est), dataclasses.astuple(r_ref)):
            np.testing.assert_allclose(a, b, rtol=RTOL, equal_nan=True)
        np.testing.assert_allclose(est.x, ref.x, rtol=RTOL, equal_nan=True)
        np.testing.assert_allclose(est.p, ref.p, rtol=1e-11, equal_nan=True)
    assert np.isnan(est.soc)


def _numpy_reference(f: FloatArray, p: FloatArray, q: FloatArray, x: FloatArray, h: FloatArray,
                     innovation: float, r: float) -> tuple[FloatArray, FloatArray, float]:
    """The EKF's covariance arithmetic, written with numpy as `ExtendedKalmanFilter` does."""
    p = f @ p @ f.T + q
    p = 0.5 * (p + p.T)
    ph = p @ h
    s = float(h @ ph) + r
    gain = ph / s
    i_kh = np.eye(len(x)) - np.outer(gain, h)
    p = i_kh @ p @ i_kh.T + r * np.outer(gain, gain)
    return x + gain * innovation, 0.5 * (p + p.T), s


@pytest.mark.parametrize('n', [1, 2, 3, 4, 5])
def test_the_float_kernels_are_the_matrix_formulas(n: int) -> None:
    """Every state size, full matrices (no zeros to hide a wrong index)."""
    kernels = _float_kernels(n)
    rng = np.random.default_rng(n)
    for _ in range(200):
        f = rng.normal(size=(n, n))
        a = rng.normal(size=(n, n))
        p = a @ a.T + 0.1 * np.eye(n)
        b = rng.normal(size=(n, n))
        q = b @ b.T * 1e-3
        x, h, g = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
        innovation, r = float(rng.normal()), float(rng.uniform(1e-4, 1.0))
        p_prior = kernels.propagate(f.tolist(), p.tolist(), q.tolist())
        want = f @ p @ f.T + q
        np.testing.assert_allclose(p_prior, 0.5 * (want + want.T), rtol=1e-12, atol=1e-13)
        got_x, got_p, got_s = kernels.predict_update(f.tolist(), p.tolist(), q.tolist(),
                                                     x.tolist(), h.tolist(), innovation, r)
        want_x, want_p, want_s = _numpy_reference(f, p, q, x, h, innovation, r)
        scale = np.abs(want_p).max()
        np.testing.assert_allclose(got_x, want_x, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(got_p, want_p, rtol=1e-10, atol=1e-12 * scale)
        assert got_s == pytest.approx(want_s, rel=1e-12)
        assert kernels.quadratic(g.tolist(), p.tolist()) == pytest.approx(float(g @ p @ g),
                                                                          rel=1e-12, abs=1e-13)
        dt = float(rng.uniform(0.01, 2.0))
        qd = rng.uniform(0.0, 1.0, n)
        np.testing.assert_array_equal(kernels.diagonal_noise(qd.tolist(), dt), np.diag(qd) * dt)
        var, norm = float(rng.uniform()), float(rng.uniform(0.5, 2.0))
        np.testing.assert_allclose(kernels.noise(qd.tolist(), dt, np.outer(g, g).tolist(), var,
                                                 norm),
                                   np.diag(qd) * dt + np.outer(g, g) * var / norm, rtol=1e-15)
        # Tuples of rows out, symmetric exactly.
        assert isinstance(got_p, tuple) and all(isinstance(row, tuple) for row in got_p)
        assert np.array_equal(np.array(got_p), np.array(got_p).T)


def test_a_zero_innovation_variance_gives_nan_as_numpy_does() -> None:
    """`ph / s` with `s = 0`: numpy's NaN (and its warning), not Python's ZeroDivisionError."""
    kernels = _float_kernels(2)
    zero = ((0.0, 0.0), (0.0, 0.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        x, p, s = kernels.predict_update(((1.0, 0.0), (0.0, 1.0)), zero, zero, (0.5, 0.0),
                                         (1.0, -1.0), 0.1, 0.0)
    assert s == 0.0 and np.all(np.isnan(x)) and np.all(np.isnan(p))
    assert any(issubclass(w.category, RuntimeWarning) for w in caught)


@pytest.mark.parametrize('key', ['thevenin_tables', 'rc2_tables', 'nasa_edge540t'])
def test_model_float_methods_are_the_array_methods(key: str) -> None:
    """`FloatStateModel` methods against the array methods, bit for bit, inside and outside
    SOC [0, 1] (where the tables and the clamp clip) and for a NaN state."""
    model, _ = CASES[key]
    rng = np.random.default_rng(3)
    socs = np.concatenate([[-0.05, 0.0, 1.0, 1.04], rng.uniform(0.0, 1.0, 12)])
    x = model.initial_state(socs)
    nasa = isinstance(model, NasaCircuitModel)
    x[:, 1:] += rng.normal(0.0, 30.0 if nasa else 0.05, (len(socs), model.n_states - 1))
    for row in x:
        state = tuple(row.tolist())
        i, dt = float(rng.uniform(-10.0, 40.0)), float(rng.uniform(0.05, 2.0))
        x_next, jac = model.predict_floats(state, i, dt)
        assert type(x_next) is tuple and type(jac) is tuple
        np.testing.assert_array_equal(x_next, model.step(row, i, dt))
        np.testing.assert_array_equal(jac, model.state_jacobian(row, i, dt))
        v, h = model.measure_floats(state, i)
        assert v == float(model.voltage(row, i)) == model.voltage_floats(state, i)
        np.testing.assert_array_equal(h, model.output_jacobian(row, i))
        assert model.soc_floats(state) == float(model.soc(row))
        np.testing.assert_array_equal(model.soc_gradient_floats(state), model.soc_gradient(row))
        np.testing.assert_array_equal(model.clamp_floats(state), model.clamp(row))
    nan_state = (float('nan'),) + tuple(x[0, 1:].tolist())
    np.testing.assert_array_equal(model.clamp_floats(nan_state), model.clamp(np.array(nan_state)))


def test_the_tracker_estimate_is_the_filters_state() -> None:
    """Each field of an estimate holds what it names (they are passed by position)."""
    battery = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    for name in ('cc', 'ekf', 'ukf'):
        tracker = SocTracker(battery, TrackerConfig(estimator=name, initial_soc=0.8))
        first = tracker.update(Sample(0.0, 24.5, 12.0))
        assert isinstance(first, SocEstimate)
        est = tracker.update(Sample(0.1, 24.4, 14.0))
        assert isinstance(est, SocEstimate)
        # The same step by hand: the mean of the two currents over the step.
        ref = make_estimator(name, battery.model, battery.tuning)
        ref.reset(battery.model.initial_state(0.8))
        step = ref.step(0.1, 13.0, 24.4, 14.0)
        assert (est.t_s, est.voltage_v, est.current_a) == (0.1, 24.4, 14.0)
        assert (est.voltage_pred_v, est.innovation_v, est.innovation_std_v) == (
            step.voltage_pred_v, step.innovation_v, step.innovation_std_v)
        assert (est.innovation_std_v > 0.0) == (name != 'cc')
        assert est.soc == ref.soc and est.soc_std == ref.soc_std and 0.0 < est.soc_std < 0.1
        f = tracker.estimator
        assert type(est.state) is np.ndarray and type(est.covariance) is np.ndarray
        assert est.state.shape == (2,) and est.covariance.shape == (2, 2)
        np.testing.assert_array_equal(est.state, ref.x)
        np.testing.assert_array_equal(est.covariance, ref.p)
        assert (est.status, est.status_message) == (0, '')
        # The estimate keeps its own copies.
        est.state[0] = -1.0
        est.covariance[0, 0] = -1.0
        assert f.soc != -1.0 and f.p[0, 0] != -1.0
