"""FFRLS identification of the Thevenin 1RC parameters (`bhm_nodes.core.ffrls`).

The truth is the Thevenin `RcModel` with its exact ZOH step, sampled as the estimators use it: the
current `i_k` is held over `(t_{k-1}, t_k]` and `v_k` is read at `t_k` with `i_k`. The pack is a
6S drone pack: R0 = 20 mOhm, Rp = 15 mOhm, Cp = 1600 F (tau = 24 s), currents 20-60 A.
"""
from __future__ import annotations

import cmath
import math

import numpy as np
from numpy.typing import NDArray
import pytest

from bhm_nodes.core.ffrls import (
    arx_coefficients, Ffrls, FfrlsConfig, FfrlsResult, FfrlsStatus,
    rc_parameters)
from bhm_nodes.models import RcModel
from bhm_nodes.models.ocv import PolynomialOcv

FloatArray = NDArray[np.float64]

OCV = PolynomialOcv((3.3, 1.2, -1.0, 0.7), scale=6.0)
R0_OHM, RP_OHM, CP_F = 0.020, 0.015, 1600.0
TAU_S = RP_OHM * CP_F
TRUTH = np.array([R0_OHM, RP_OHM, CP_F])


def pulse_current(rng: np.random.Generator, n: int, dt_s: float) -> FloatArray:
    """Return random pulses: levels U(20, 60) A held for U(2, 30) s (about tau)."""
    current = np.empty(n)
    k = 0
    while k < n:
        m = max(1, round(rng.uniform(2.0, 30.0) / dt_s))
        current[k:k + m] = 40.0 + rng.uniform(-20.0, 20.0)
        k += m
    return current


def simulate(rng: np.random.Generator, current_a: FloatArray, dt_s: float | FloatArray, *,
             noise_v: float = 0.0, noise_a: float = 0.0, r0_ohm: float = R0_OHM,
             rp_ohm: float = RP_OHM, cp_f: float = CP_F, impedance_sign: float = 1.0,
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return `(t_s, measured current, measured voltage, true OCV)` of the 1RC truth.

    `impedance_sign = -1` mirrors the overpotential (`v = OCV + r0*i + up`): a circuit with
    negative resistances, which no physical parameters can explain.
    """
    n = current_a.size
    dts = np.broadcast_to(np.asarray(dt_s, dtype=float), (n,))
    model = RcModel.from_parameters(ocv=OCV, r0_ohm=r0_ohm, r1_ohm=rp_ohm, c1_f=cp_f,
                                    capacity_ah=20.0)
    x = model.initial_state(1.0)
    voltage = np.empty(n)
    ocv = np.empty(n)
    for k in range(n):
        x = model.step(x, current_a[k], dts[k])
        ocv[k] = float(OCV.voltage(x[0]))
        voltage[k] = ocv[k] - impedance_sign * (ocv[k] - float(model.voltage(x, current_a[k])))
    return (np.cumsum(dts), current_a + rng.normal(0.0, noise_a, n),
            voltage + rng.normal(0.0, noise_v, n), ocv)


def config(dt_s: float, **overrides: object) -> FfrlsConfig:
    """Return a config whose initial guess is 50 %, 33 % and 62 % off the truth."""
    options: dict[str, object] = dict(sample_time_s=dt_s, initial_r0_ohm=0.01,
                                      initial_rp_ohm=0.01, initial_cp_f=1000.0)
    options.update(overrides)
    return FfrlsConfig(**options)  # type: ignore[arg-type]


def run(ffrls: Ffrls, data: tuple[FloatArray, ...]) -> list[FfrlsResult]:
    return [ffrls.update(*sample) for sample in zip(*data)]


def relative_error(ffrls: Ffrls) -> FloatArray:
    p = ffrls.parameters
    return np.array([p.r0_ohm, p.rp_ohm, p.cp_f]) / TRUTH - 1.0


# --- the discretization formulas --------------------------------------------------------------

@pytest.mark.parametrize('discretization', ['zoh', 'bilinear'])
@pytest.mark.parametrize('dt_s', [0.1, 1.0, 10.0])
def test_coefficient_mapping_round_trips(discretization: str, dt_s: float) -> None:
    a = arx_coefficients(R0_OHM, RP_OHM, CP_F, dt_s, discretization=discretization)
    p = rc_parameters(a, dt_s, discretization=discretization)
    np.testing.assert_allclose(p, (R0_OHM, RP_OHM, CP_F, TAU_S), rtol=1e-10)


@pytest.mark.parametrize('dt_s', [0.1, 1.0, 10.0])
def test_bilinear_formulas_are_the_tustin_transform_of_the_circuit(dt_s: float) -> None:
    """Tustin: H(z) = (a2 + a3/z)/(1 - a1/z) equals G(s) = R0 + Rp/(1 + tau s) at Tustin's s."""
    a1, a2, a3 = arx_coefficients(R0_OHM, RP_OHM, CP_F, dt_s, discretization='bilinear')
    for omega in np.geomspace(1e-4, 0.99 * math.pi / dt_s, 25):
        z = cmath.exp(1j * omega * dt_s)
        s = (2.0 / dt_s) * (1.0 - 1.0 / z) / (1.0 + 1.0 / z)
        h = (a2 + a3 / z) / (1.0 - a1 / z)
        g = R0_OHM + RP_OHM / (1.0 + TAU_S * s)
        assert abs(h - g) <= 1e-12 * abs(g)


def test_zoh_coefficients_reproduce_the_model_exactly() -> None:
    rng = np.random.default_rng(1)
    dt_s = 1.0
    current = pulse_current(rng, 500, dt_s)
    _, i, v, ocv = simulate(rng, current, dt_s)
    y = ocv - v
    a1, a2, a3 = arx_coefficients(R0_OHM, RP_OHM, CP_F, dt_s)
    predicted = a1 * y[:-1] + a2 * i[1:] + a3 * i[:-1]
    np.testing.assert_allclose(predicted, y[1:], rtol=0.0, atol=1e-12)


@pytest.mark.parametrize('dt_s', [0.1, 1.0, 10.0])
def test_bilinear_mapping_of_zoh_coefficients_has_the_predicted_bias(dt_s: float) -> None:
    """Bilinear formulas on held-current (ZOH) coefficients, x = T/(2 tau).

    R0 -> R0 + Rp tanh(x) (first order in x), tau -> tau x coth(x), R0 + Rp exact.
    """
    zoh = arx_coefficients(R0_OHM, RP_OHM, CP_F, dt_s)
    p = rc_parameters(zoh, dt_s, discretization='bilinear')
    x = dt_s / (2.0 * TAU_S)
    assert p.r0_ohm == pytest.approx(R0_OHM + RP_OHM * math.tanh(x), rel=1e-12)
    assert p.r0_ohm + p.rp_ohm == pytest.approx(R0_OHM + RP_OHM, rel=1e-12)
    assert p.tau_s == pytest.approx(TAU_S * x / math.tanh(x), rel=1e-12)


def test_bilinear_identification_on_zoh_data_is_biased_as_predicted() -> None:
    """At T = 1 s the bilinear R0 is +1.56 % off: why the ZOH mapping is the default."""
    rng = np.random.default_rng(2)
    dt_s = 1.0
    data = simulate(rng, pulse_current(rng, 1500, dt_s), dt_s)
    ffrls = Ffrls(config(dt_s, discretization='bilinear'))
    run(ffrls, data)
    p = ffrls.parameters
    x = dt_s / (2.0 * TAU_S)
    assert p.r0_ohm == pytest.approx(R0_OHM + RP_OHM * math.tanh(x), rel=1e-4)
    assert p.r0_ohm + p.rp_ohm == pytest.approx(R0_OHM + RP_OHM, rel=1e-4)
    assert p.r0_ohm / R0_OHM - 1.0 > 0.015


def test_bilinear_identification_meets_one_percent_when_t_is_small() -> None:
    """At T = 0.1 s (T/tau = 1/240) the Tustin bias is +0.16 % R0, -0.21 % Rp, +0.21 % Cp."""
    rng = np.random.default_rng(3)
    dt_s = 0.1
    data = simulate(rng, pulse_current(rng, 10000, dt_s), dt_s, noise_v=0.5e-3)
    ffrls = Ffrls(config(dt_s, forgetting=0.9999, discretization='bilinear'))
    run(ffrls, data)
    assert np.all(np.abs(relative_error(ffrls)) < 0.01)


# --- (1) round trip --------------------------------------------------------------------------

@pytest.mark.parametrize(('dt_s', 'forgetting', 'noise_v', 'jitter'), [
    (0.1, 0.9999, 0.5e-3, 0.0),
    (1.0, 0.999, 1.0e-3, 0.0),
    (0.1, 0.9999, 0.5e-3, 0.05),
    (1.0, 0.999, 1.0e-3, 0.05),
])
def test_round_trip_recovers_parameters_within_one_percent(
        dt_s: float, forgetting: float, noise_v: float, jitter: float) -> None:
    """1000 s of random pulses; the ZOH mapping is exact, so only noise and jitter remain.

    Measured errors (R0, Rp, Cp), seed 10: T = 0.1 s: +0.020 %, -0.038 %, -0.17 %; T = 1 s:
    -0.007 %, +0.018 %, -0.32 %. With a uniform +-5 % jitter of each interval (the identifier
    uses the nominal T): T = 0.1 s: +0.020 %, -0.025 %, -0.18 %; T = 1 s: +0.009 %, -0.029 %,
    -0.63 %.
    Noise is what limits: the ARX regressor holds the noisy `y_{k-1}`, which biases `a1`
    towards 0 by about `sigma^2/var(y)`, and `Rp`, `Cp` depend on `1/(1 - a1)` (= 240 at
    T = 0.1 s). At T = 0.1 s a 1 mV noise already gives a Cp bias of about -1.1 % (0.5 mV:
    -0.25 %); at T = 1 s a 5 mV noise about -2.6 %. Over 8 seeds the worst Cp error with the
    settings here is 0.47 % (T = 0.1 s) and 0.72 % (T = 1 s).
    """
    rng = np.random.default_rng(10)
    n = round(1000.0 / dt_s)
    dts = dt_s * (1.0 + rng.uniform(-jitter, jitter, n))
    data = simulate(rng, pulse_current(rng, n, dt_s), dts, noise_v=noise_v)
    ffrls = Ffrls(config(dt_s, forgetting=forgetting))
    results = run(ffrls, data)
    error = relative_error(ffrls)
    assert np.all(np.abs(error) < 0.01), error
    assert ffrls.identified
    assert results[-1].accepted
    assert sum(r.accepted for r in results) > 0.9 * n


@pytest.mark.parametrize('dt_s', [0.1, 1.0])
def test_round_trip_without_noise_is_exact(dt_s: float) -> None:
    """Without noise only the fading prior (finite P0) remains: below 1e-4 relative."""
    rng = np.random.default_rng(11)
    data = simulate(rng, pulse_current(rng, round(1000.0 / dt_s), dt_s), dt_s)
    ffrls = Ffrls(config(dt_s, forgetting=0.9999 if dt_s < 1.0 else 0.999))
    run(ffrls, data)
    assert np.all(np.abs(relative_error(ffrls)) < 1e-4)


# --- (2) wind-up guard -----------------------------------------------------------------------

def flat_after_pulses(seed: int) -> tuple[FloatArray, ...]:
    """600 s of pulses, then 3000 s flat 10 A below the last pulse; 1 mV, 0.1 A noise; T = 1 s.

    The step is there so that the flat level is not within the 1 A threshold of the last pulse:
    otherwise a real 0.5 A change plus noise can re-arm the gate (as designed) for a window.
    """
    rng = np.random.default_rng(seed)
    pulses = pulse_current(rng, 600, 1.0)
    current = np.concatenate([pulses, np.full(3000, pulses[-1] - 10.0)])
    return simulate(rng, current, 1.0, noise_v=1e-3, noise_a=0.1)


def test_flat_current_freezes_the_update() -> None:
    """After the window the update freezes; P stays bounded and parameters stay put.

    Measured largest drift (R0, Rp, Cp) from the estimate at the end of the pulses: 0.018 %,
    0.067 %, 0.24 %; with the gate disabled the same data drives them 6 %, 8 % and 29 % away
    (the wind-up the gate prevents).
    """
    data = flat_after_pulses(20)
    ffrls = Ffrls(config(1.0))
    results = run(ffrls, data)
    last_good = np.array([results[599].r0_ohm, results[599].rp_ohm, results[599].cp_f])
    flat = results[600:]
    after_window = flat[int(ffrls.config.excitation_window_s) + 1:]
    assert all(r.status is FfrlsStatus.NO_EXCITATION for r in after_window)
    traces = np.array([r.covariance_trace for r in flat])
    assert np.all(traces <= ffrls.config.covariance_trace_bound)
    frozen = np.array([r.covariance_trace for r in after_window])
    assert np.all(frozen == frozen[0])  # no forgetting without information
    drift = np.array([[r.r0_ohm, r.rp_ohm, r.cp_f] for r in flat]) / last_good - 1.0
    assert np.abs(drift).max() < 0.01

    ungated = Ffrls(config(1.0, excitation_current_a=0.0))
    results = run(ungated, data)
    drift_ungated = np.array([[r.r0_ohm, r.rp_ohm, r.cp_f] for r in results[600:]]) / np.array(
        [results[599].r0_ohm, results[599].rp_ohm, results[599].cp_f]) - 1.0
    assert np.abs(drift_ungated).max() > 0.05


def test_trace_bound_caps_wind_up_and_identification_recovers() -> None:
    """Gate disabled, short memory (lambda = 0.98): trace(P) reaches its cap and stays there.

    When the pulses come back the estimate recovers: measured errors +0.19 %, -0.29 %, +0.03 %.
    """
    rng = np.random.default_rng(21)
    current = np.concatenate([pulse_current(rng, 400, 1.0), np.full(1500, 35.0),
                              pulse_current(rng, 1200, 1.0)])
    data = simulate(rng, current, 1.0, noise_v=1e-3)
    ffrls = Ffrls(config(1.0, forgetting=0.98, excitation_current_a=0.0))
    results = run(ffrls, data)
    traces = np.array([r.covariance_trace for r in results])
    bound = ffrls.config.covariance_trace_bound
    assert np.all(traces <= bound * (1.0 + 1e-12))
    assert traces[400:1900].max() >= 0.999 * bound
    assert not any(r.covariance_reset for r in results)
    assert np.all(np.abs(relative_error(ffrls)) < 0.01)


# --- (3) rejection of non-physical estimates -------------------------------------------------

def assert_physical(results: list[FfrlsResult], cfg: FfrlsConfig) -> None:
    for r in results:
        assert r.r0_ohm > 0.0 and r.rp_ohm > 0.0 and r.cp_f > 0.0
        assert cfg.min_tau_s <= r.tau_s <= cfg.max_tau_s
        assert r.tau_s == pytest.approx(r.rp_ohm * r.cp_f)


def test_negative_resistance_circuit_is_rejected() -> None:
    rng = np.random.default_rng(30)
    data = simulate(rng, pulse_current(rng, 1000, 1.0), 1.0, noise_v=1e-3, impedance_sign=-1.0)
    ffrls = Ffrls(config(1.0))
    results = run(ffrls, data)
    assert_physical(results, ffrls.config)
    updated = [r for r in results if r.status in (FfrlsStatus.ACCEPTED, FfrlsStatus.REJECTED)]
    assert all(r.status is FfrlsStatus.REJECTED for r in updated[100:])
    assert 'not positive' in results[-1].detail
    raw = rc_parameters(ffrls.coefficients, 1.0)
    # The RLS itself converged to the mirrored circuit: the rejection is for physics, not noise.
    assert raw.r0_ohm == pytest.approx(-R0_OHM, rel=0.01)
    assert raw.rp_ohm == pytest.approx(-RP_OHM, rel=0.01)


def test_pure_noise_is_rejected() -> None:
    rng = np.random.default_rng(31)
    n = 3000
    current = pulse_current(rng, n, 0.1)
    t = 0.1 * np.arange(1, n + 1)
    ocv = np.full(n, 24.0)
    voltage = ocv - rng.normal(0.0, 5e-3, n)
    ffrls = Ffrls(config(0.1))
    results = run(ffrls, (t, current, voltage, ocv))
    assert_physical(results, ffrls.config)
    updated = [r for r in results if r.status in (FfrlsStatus.ACCEPTED, FfrlsStatus.REJECTED)]
    assert len(updated) > 2000
    assert not any(r.accepted for r in updated[50:])
    assert results[-1].status is FfrlsStatus.REJECTED


def test_time_constant_out_of_range_is_rejected() -> None:
    rng = np.random.default_rng(32)
    data = simulate(rng, pulse_current(rng, 1000, 1.0), 1.0, noise_v=1e-3)
    cfg = config(1.0, max_tau_s=12.0)
    ffrls = Ffrls(cfg)
    results = run(ffrls, data)
    assert_physical(results, cfg)
    assert results[-1].status is FfrlsStatus.REJECTED
    assert 'tau_s' in results[-1].detail
    assert rc_parameters(ffrls.coefficients, 1.0).tau_s == pytest.approx(TAU_S, rel=0.01)


# --- (4) bad input ---------------------------------------------------------------------------

def primed(seed: int) -> tuple[Ffrls, Ffrls, tuple[FloatArray, ...]]:
    rng = np.random.default_rng(seed)
    data = simulate(rng, pulse_current(rng, 300, 1.0), 1.0, noise_v=1e-3)
    a, b = Ffrls(config(1.0)), Ffrls(config(1.0))
    head = tuple(column[:200] for column in data)
    run(a, head)
    run(b, head)
    return a, b, tuple(column[200:] for column in data)


@pytest.mark.parametrize('position', range(4))
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_skipped_and_changes_nothing(position: int, bad: float) -> None:
    ffrls, twin, rest = primed(40)
    sample = [float(column[0]) for column in rest]
    sample[position] = bad
    before = (ffrls.coefficients, ffrls.covariance, ffrls.parameters)
    result = ffrls.update(*sample)
    assert result.status is FfrlsStatus.INVALID_INPUT and not result.accepted
    assert 'non-finite' in result.detail
    assert math.isnan(result.prediction_error_v)
    assert ffrls.coefficients == before[0] and ffrls.parameters == before[2]
    np.testing.assert_array_equal(ffrls.covariance, before[1])
    # The stream goes on as if the bad sample had never come.
    assert run(ffrls, rest) == run(twin, rest)


@pytest.mark.parametrize('offset_s', [0.0, -0.5, -50.0])
def test_non_increasing_time_is_skipped(offset_s: float) -> None:
    ffrls, twin, rest = primed(41)
    last_t = float(rest[0][0]) - 1.0
    result = ffrls.update(last_t + offset_s, 40.0, 23.0, 24.0)
    assert result.status is FfrlsStatus.INVALID_INPUT
    assert 'time must increase' in result.detail and repr(last_t) in result.detail
    assert run(ffrls, rest) == run(twin, rest)


def test_interval_off_nominal_restarts_history_without_updating() -> None:
    ffrls, _, rest = primed(42)
    t, i, v, ocv = (column for column in rest)
    before = (ffrls.coefficients, ffrls.covariance)
    result = ffrls.update(t[0] + 0.5, i[0], v[0], ocv[0])  # 1.5 s after the last sample
    assert result.status is FfrlsStatus.RESTARTED and '1.5' in result.detail
    assert ffrls.coefficients == before[0]
    np.testing.assert_array_equal(ffrls.covariance, before[1])
    nxt = ffrls.update(t[1] + 0.5, i[1], v[1], ocv[1])
    assert nxt.status in (FfrlsStatus.ACCEPTED, FfrlsStatus.NO_EXCITATION)


def test_first_sample_and_reset() -> None:
    ffrls, _, rest = primed(43)
    assert ffrls.identified
    ffrls.reset()
    assert not ffrls.identified
    cfg = ffrls.config
    assert ffrls.parameters == (cfg.initial_r0_ohm, cfg.initial_rp_ohm, cfg.initial_cp_f,
                                cfg.initial_rp_ohm * cfg.initial_cp_f)
    np.testing.assert_array_equal(ffrls.covariance, cfg.initial_covariance * np.eye(3))
    first = ffrls.update(*(float(column[0]) for column in rest))
    assert first.status is FfrlsStatus.RESTARTED
    assert math.isnan(first.prediction_error_v)


def test_constant_current_from_the_start_never_updates() -> None:
    ffrls = Ffrls(config(1.0))
    results = [ffrls.update(float(k), 30.0, 23.0, 24.0) for k in range(100)]
    assert all(r.status is FfrlsStatus.NO_EXCITATION for r in results[1:])
    assert ffrls.coefficients == arx_coefficients(0.01, 0.01, 1000.0, 1.0)
    assert ffrls.covariance.trace() == ffrls.config.covariance_trace_bound


def test_infinite_window_still_needs_a_current_change() -> None:
    ffrls = Ffrls(config(1.0, excitation_window_s=math.inf))
    flat = [ffrls.update(float(k), 30.0, 23.0, 24.0) for k in range(1, 50)]
    assert all(r.status is FfrlsStatus.NO_EXCITATION for r in flat[1:])
    assert ffrls.update(50.0, 50.0, 22.0, 24.0).status is not FfrlsStatus.NO_EXCITATION
    stays = [ffrls.update(float(k), 50.0, 22.0, 24.0) for k in range(51, 500)]
    assert all(r.status is not FfrlsStatus.NO_EXCITATION for r in stays)


# --- (5) configuration -----------------------------------------------------------------------

@pytest.mark.parametrize(('field', 'value', 'message'), [
    ('sample_time_s', 0.0, r'sample_time_s must be a positive finite number, got 0\.0'),
    ('sample_time_s', math.nan, r'sample_time_s .* got nan'),
    ('initial_r0_ohm', -0.01, r'initial_r0_ohm .* got -0\.01'),
    ('initial_rp_ohm', 0.0, r'initial_rp_ohm .* got 0\.0'),
    ('initial_cp_f', math.inf, r'initial_cp_f .* got inf'),
    ('forgetting', 0.85, r'forgetting must be in \[0\.9, 1\], got 0\.85'),
    ('forgetting', 1.01, r'forgetting must be in \[0\.9, 1\], got 1\.01'),
    ('initial_covariance', -1.0, r'initial_covariance .* got -1\.0'),
    ('max_covariance_trace', 10.0, r'>= trace\(P0\) = 3000\.0, got 10\.0'),
    ('excitation_current_a', -1.0, r'excitation_current_a must be finite and >= 0, got -1\.0'),
    ('excitation_window_s', 0.0, r'excitation_window_s must be > 0, got 0\.0'),
    ('sample_time_tolerance', 0.6, r'sample_time_tolerance must be in \(0, 0\.5\], got 0\.6'),
    ('sample_time_tolerance', 0.0, r'got 0\.0'),
    ('min_tau_s', 20.0, r'initial tau .* must be in \[20\.0, 1000\.0\] s, got 10\.0'),
    ('max_tau_s', 0.5, r'min_tau_s must be < max_tau_s, got min_tau_s=1\.0, max_tau_s=0\.5'),
    ('discretization', 'euler', r"one of \('zoh', 'bilinear'\), got 'euler'"),
])
def test_config_validation_names_expected_and_actual(field: str, value: object,
                                                     message: str) -> None:
    with pytest.raises(ValueError, match=message):
        config(1.0, **{field: value})


def test_config_defaults_are_valid_and_bound_defaults_to_trace_p0() -> None:
    cfg = config(0.1, initial_covariance=50.0)
    assert cfg.covariance_trace_bound == 150.0
    assert config(0.1, max_covariance_trace=1e6).covariance_trace_bound == 1e6


def test_unknown_discretization_in_the_formulas_raises() -> None:
    with pytest.raises(ValueError, match="got 'euler'"):
        arx_coefficients(R0_OHM, RP_OHM, CP_F, 1.0, discretization='euler')  # type: ignore
    with pytest.raises(ValueError, match="got 'euler'"):
        rc_parameters((0.9, 0.02, -0.018), 1.0, discretization='euler')  # type: ignore
