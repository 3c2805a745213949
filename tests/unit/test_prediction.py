"""EOD/RUL predictors: unscented transform, Monte Carlo, the recent-mean baseline."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike
import pytest

from bhm_nodes.core.battery import Battery
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan, load_flight_plan
from bhm_nodes.models import BatteryModel, current_for_power, kernels, simulate
from bhm_nodes.prognosis import (
    CutOff, EodDistribution, MonteCarloPredictor, RecentLoad, UnscentedPredictor,
    simulate_to_eod)
from bhm_nodes.prognosis.distribution import summarize_eod, weighted_quantile
from bhm_nodes.prognosis.sigma_points import (state_sigma_points, uniform_multiplier_points,
                                              uniform_sigma_points)
from bhm_nodes.sim.flight import power_profile

CONFIG = Path(__file__).resolve().parents[2] / 'config'
MISSIONS = CONFIG / 'missions'


def constant(kind: str, value: float, uncertainty: float = 0.3) -> FlightPlan:
    return FlightPlan(legs=(FlightLeg(60.0, kind, value),), uncertainty=uncertainty)


class Estimate(NamedTuple):
    t_s: float
    state: np.ndarray
    covariance: np.ndarray


def _ask(predictor_class: type, model: BatteryModel, x: ArrayLike, p: ArrayLike,
         plan: FlightPlan, *, t_s: float, v_eod_v: float, soc_floor: float = 0.0,
         plan_time_s: float | None = None, uncertainty: float | None = None, dt_s: float = 1.0,
         horizon_s: float = 3600.0, max_dt_s: float | None = None,
         **options: Any) -> EodDistribution:
    """One prediction at `t_s` under `plan` read from `plan_time_s` (default `t_s`) on."""
    load = plan.remaining(t_s if plan_time_s is None else plan_time_s)
    if uncertainty is not None:
        load = dataclasses.replace(load, uncertainty=uncertainty)
    cut_off = CutOff(v_eod_v=v_eod_v, soc_floor=soc_floor, dt_s=dt_s, horizon_s=horizon_s,
                     max_dt_s=max_dt_s)
    estimate = Estimate(t_s, np.asarray(x, dtype=float), np.asarray(p, dtype=float))
    return predictor_class(model, cut_off, **options).predict(estimate, load)


def predict_unscented(*args: Any, **kwargs: Any) -> EodDistribution:
    return _ask(UnscentedPredictor, *args, **kwargs)


def predict_monte_carlo(*args: Any, n_samples: int = 1000, rng: Any = 0,
                        **kwargs: Any) -> EodDistribution:
    return _ask(MonteCarloPredictor, *args, n_samples=n_samples, rng=rng, **kwargs)


def simulate_plan_to_eod(model: BatteryModel, x0: ArrayLike, plan: FlightPlan, *,
                         multipliers: ArrayLike | None = None, **cut_off: Any) -> Any:
    return simulate_to_eod(model, x0, plan, CutOff(**cut_off), multipliers=multipliers)


# --- Sigma points ------------------------------------------------------------------------------

def test_unscented_transform_of_a_scalar_uniform() -> None:
    points, weights = uniform_sigma_points(0.7, 1.3)
    assert points == pytest.approx([1.0, 1.3, 0.7], abs=1e-12)      # mean and the endpoints
    assert weights == pytest.approx([2 / 3, 1 / 6, 1 / 6], abs=1e-12)
    for kappa in (0.5, 2.0, 4.0):        # any kappa matches the mean and the variance
        pts, w = uniform_sigma_points(2.0, 5.0, kappa=kappa)
        assert w.sum() == pytest.approx(1.0)
        assert w @ pts == pytest.approx(3.5)
        assert w @ (pts - 3.5) ** 2 == pytest.approx(3.0 ** 2 / 12.0)


@pytest.mark.parametrize('n_legs', [1, 2, 3, 5, 8])
def test_per_leg_multiplier_points_match_independent_uniforms(n_legs: int) -> None:
    u = 0.3
    points, weights = uniform_multiplier_points(u, n_legs)
    assert points.shape == (2 * n_legs + 1, n_legs)
    assert np.all(weights >= 0) and weights.sum() == pytest.approx(1.0)
    assert weights @ points == pytest.approx(np.ones(n_legs))
    dev = points - 1.0
    cov = (weights[:, None] * dev).T @ dev
    assert cov == pytest.approx(np.eye(n_legs) * u * u / 3.0, abs=1e-12)
    if n_legs <= 3:                      # the endpoints of the support, as in the scalar case
        assert set(np.round(points.ravel(), 12)) <= {0.7, 1.0, 1.3}
    if n_legs == 1:
        scalar, w1 = uniform_sigma_points(0.7, 1.3)
        assert points[:, 0] == pytest.approx(scalar) and weights == pytest.approx(w1)


def test_per_leg_points_refuse_non_positive_multipliers() -> None:
    with pytest.raises(ValueError, match='use the Monte Carlo predictor'):
        uniform_multiplier_points(0.9, 12)
    assert uniform_multiplier_points(0.0, 4)[0].tolist() == [[1.0] * 4]


def test_state_sigma_points_carry_the_mean_and_covariance(edge: Battery) -> None:
    model = edge.model
    x = model.initial_state(0.6) + np.array([0.0, 30.0, 2.0])
    p = np.array([[400.0 ** 2, 500.0, 0.0], [500.0, 25.0, 0.5], [0.0, 0.5, 1.0]])
    points, w = state_sigma_points(model, x, p)
    assert points.shape == (7, 3) and w[0] == 0.0 and np.all(w >= 0)
    assert w @ points == pytest.approx(x)
    dev = points - x
    assert (w[:, None] * dev).T @ dev == pytest.approx(p, rel=1e-9)
    with pytest.raises(ValueError, match='negative centre weight'):
        state_sigma_points(model, x, p, kappa=-2.0)
    with pytest.raises(ValueError, match=r'expected a covariance of shape \(3, 3\)'):
        state_sigma_points(model, x, np.eye(2))


def test_power_is_solved_for_current_as_models_does(thevenin: Battery) -> None:
    model = thevenin.model
    rng = np.random.default_rng(3)
    x = model.initial_state(rng.uniform(0.0, 1.0, 50))
    x[:, 1] = rng.uniform(0.0, 2.0, 50)
    power = rng.uniform(0.0, 3000.0, 50)         # the largest ones cannot be delivered
    e, r = model.source_and_resistance(x)
    expected = current_for_power(model, x, power)
    got = np.array([kernels.power_current(ek, rk, pk) for ek, rk, pk in zip(e, r, power)])
    assert np.isnan(expected).any() and not np.isnan(expected).all()
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    ok = ~np.isnan(expected)
    assert got[ok] == pytest.approx(expected[ok], rel=1e-12)


# --- Analytic cases: Thevenin under constant current to the SOC floor ---------------------------

def soc_floor_eod(battery: Battery, soc: ArrayLike, current_a: ArrayLike) -> np.ndarray:
    """Time to the SOC floor under a constant current: linear in SOC, 1/load."""
    model = battery.model
    q_c = model.capacity_ah * 3600.0 / model.coulombic_efficiency
    return (np.asarray(soc) - battery.soc_floor) * q_c / np.asarray(current_a)


def test_every_unscented_sample_reaches_the_floor_at_the_analytic_time(thevenin: Battery) -> None:
    x = thevenin.model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    res = predict_unscented(thevenin.model, x, p, constant('current', 12.0), t_s=100.0,
                            v_eod_v=1.0, soc_floor=thevenin.soc_floor)
    states, _ = state_sigma_points(thevenin.model, x, p)
    loads, _ = uniform_sigma_points(0.7, 1.3)
    soc = np.repeat(states[:, 0], 3)
    mult = np.tile(loads, len(states))
    expected = 100.0 + soc_floor_eod(thevenin, soc, 12.0 * mult)
    assert res.eod_samples_s == pytest.approx(expected, abs=1e-6)
    assert set(res.sample_criteria) == {'soc'} and res.criterion == 'soc'
    assert res.n_simulations == res.n_reached == 15 and res.reached_probability == 1.0


def test_unscented_mean_is_exact_when_eod_is_linear_in_the_state(thevenin: Battery) -> None:
    sigma = 0.02
    x = thevenin.model.initial_state(0.8)
    p = np.diag([sigma ** 2, 0.01 ** 2])
    res = predict_unscented(thevenin.model, x, p, constant('current', 12.0, uncertainty=0.0),
                            t_s=0.0, v_eod_v=1.0, soc_floor=thevenin.soc_floor)
    slope = float(soc_floor_eod(thevenin, 1.0, 12.0) - soc_floor_eod(thevenin, 0.0, 12.0))
    assert res.n_simulations == 5           # u = 0: one load point
    assert res.eod_mean_s == pytest.approx(float(soc_floor_eod(thevenin, 0.8, 12.0)), abs=1e-6)
    assert res.eod_median_s == pytest.approx(res.eod_mean_s, abs=1e-6)
    assert res.eod_std_s == pytest.approx(slope * sigma, rel=1e-9)
    assert res.eod_upper_s - res.eod_mean_s == pytest.approx(1.959964 * slope * sigma, rel=1e-6)


def test_unscented_mean_over_the_load_is_close_to_the_exact_expectation(
        thevenin: Battery) -> None:
    u = 0.3
    x = thevenin.model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    res = predict_unscented(thevenin.model, x, p, constant('current', 12.0, uncertainty=u),
                            t_s=0.0, v_eod_v=1.0, soc_floor=thevenin.soc_floor)
    nominal = float(soc_floor_eod(thevenin, 0.8, 12.0))
    exact = nominal * math.log((1 + u) / (1 - u)) / (2 * u)     # E[1/m], m ~ U(1 - u, 1 + u)
    ut = nominal * (2 / 3 + (1 / (1 - u) + 1 / (1 + u)) / 6)    # the 3-point rule's E[1/m]
    assert res.eod_mean_s == pytest.approx(ut, rel=1e-9)
    assert res.eod_mean_s == pytest.approx(exact, rel=2e-3)
    assert res.eod_mean_s > 1.025 * nominal        # the load uncertainty moves the mean


def _reference_eods(battery: Battery, n: int, seed: int) -> np.ndarray:
    """Exact EODs of the Thevenin case for an independent sample of SOC and load."""
    rng = np.random.default_rng(seed)
    soc = 0.8 + 0.02 * rng.standard_normal(n)
    mult = rng.uniform(0.7, 1.3, n)
    return soc_floor_eod(battery, soc, 12.0 * mult)


def test_monte_carlo_converges_to_the_unscented_result(thevenin: Battery) -> None:
    x = thevenin.model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    plan = constant('current', 12.0)
    ut = predict_unscented(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                           soc_floor=thevenin.soc_floor)
    mc = predict_monte_carlo(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                             soc_floor=thevenin.soc_floor, n_samples=4000, rng=11)
    ref = _reference_eods(thevenin, 400_000, seed=5)
    assert mc.n_simulations == 4001 and mc.n_reached == 4000 and mc.criterion == 'soc'
    assert mc.eod_mean_s == pytest.approx(float(ref.mean()), rel=4e-3)
    assert mc.eod_std_s == pytest.approx(float(ref.std()), rel=0.03)
    assert mc.eod_mean_s == pytest.approx(ut.eod_mean_s, rel=5e-3)
    # The 3-point rule puts the load at the endpoints: it overstates the spread of 1/m by ~6 %.
    assert mc.eod_std_s == pytest.approx(ut.eod_std_s, rel=0.1)
    assert ut.eod_std_s > mc.eod_std_s


def test_bounds_are_calibrated(thevenin: Battery) -> None:
    x = thevenin.model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    plan = constant('current', 12.0)
    ref = _reference_eods(thevenin, 400_000, seed=6)

    def coverage(res: EodDistribution) -> float:
        return float(np.mean((ref >= res.eod_lower_s) & (ref <= res.eod_upper_s)))

    ut = predict_unscented(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                           soc_floor=thevenin.soc_floor)
    mc = predict_monte_carlo(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                             soc_floor=thevenin.soc_floor, n_samples=4000, rng=12)
    ut_q = predict_unscented(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                             soc_floor=thevenin.soc_floor, bounds='quantile')
    ut_std = predict_unscented(thevenin.model, x, p, plan, t_s=0.0, v_eod_v=1.0,
                               soc_floor=thevenin.soc_floor, bounds='std')
    # UT, sigma-point bounds (the default): each input's points scaled to its 95 % interval.
    assert coverage(ut) == pytest.approx(0.95, abs=0.015)
    # ... and they follow the skew of EOD ~ 1/load, which mean +/- 1.96 std cannot.
    assert ut.eod_upper_s - ut.eod_mean_s > ut.eod_mean_s - ut.eod_lower_s
    # UT: mean +/- 1.96 std of a skewed (1/uniform) distribution: a little conservative.
    assert 0.95 <= coverage(ut_std) <= 0.985
    # Monte Carlo: the weighted 2.5 % and 97.5 % quantiles hold 95 % of the truth.
    assert coverage(mc) == pytest.approx(0.95, abs=0.012)
    # UT quantiles of 15 samples are the sample range (the load's support): nearly everything.
    assert coverage(ut_q) >= 0.99
    assert ut_q.eod_lower_s == pytest.approx(float(ut_q.eod_samples_s.min()))


# --- Horizon, legs, kinds ----------------------------------------------------------------------

def test_no_eod_within_the_horizon_is_reported_as_such(thevenin: Battery) -> None:
    x = thevenin.model.initial_state(0.9)
    p = np.diag([0.01 ** 2, 0.01 ** 2])
    res = predict_unscented(thevenin.model, x, p, constant('current', 1.0), t_s=10.0,
                            v_eod_v=thevenin.v_eod_v, soc_floor=0.2, horizon_s=120.0)
    assert res.n_reached == 0 and not res.horizon_reached and res.criterion == 'none'
    assert res.reached_probability == 0.0
    for value in (res.eod_mean_s, res.eod_median_s, res.eod_lower_s, res.eod_upper_s,
                  res.rul_mean_s, res.eod_std_s):
        assert value == math.inf
    assert np.all(np.isinf(res.eod_samples_s)) and set(res.sample_criteria) == {'none'}


def test_samples_partly_beyond_the_horizon(thevenin: Battery) -> None:
    x = thevenin.model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    nominal = float(soc_floor_eod(thevenin, 0.8, 12.0))
    res = predict_unscented(thevenin.model, x, p, constant('current', 12.0), t_s=0.0,
                            v_eod_v=1.0, soc_floor=0.2, horizon_s=nominal * 1.1)
    reached = np.isfinite(res.eod_samples_s)
    assert 0 < res.n_reached < res.n_simulations
    assert res.n_reached == int(reached.sum())
    assert res.reached_probability == pytest.approx(float(res.weights[reached].sum()))
    assert res.eod_mean_s == math.inf and res.eod_upper_s == math.inf
    assert math.isfinite(res.eod_lower_s) and res.eod_median_s == pytest.approx(nominal)
    assert set(np.array(res.sample_criteria)[~reached]) == {'none'}


def test_rest_after_the_plan_reaches_no_eod(thevenin: Battery) -> None:
    plan = FlightPlan(legs=(FlightLeg(100.0, 'current', 12.0),), after_last_leg='rest')
    sim = simulate_plan_to_eod(thevenin.model, thevenin.model.initial_state([0.8, 0.205]), plan,
                               v_eod_v=1.0, soc_floor=0.2, horizon_s=2000.0)
    assert sim.time_to_eod_s[0] == math.inf and sim.criteria[0] == 'none'
    assert sim.time_to_eod_s[1] == pytest.approx(0.005 * 6 * 3600 / 12.0)


def test_voltage_crossing_matches_a_fine_step_reference(edge: Battery) -> None:
    model = edge.model
    plan = load_flight_plan(MISSIONS / 'paper002_edge540t_flight_plan.yaml')
    full = simulate_plan_to_eod(model, model.initial_state(1.0)[None], plan, v_eod_v=17.0,
                                horizon_s=3000.0)
    assert full.criteria == ('voltage',)
    # The plan was fitted to paper 002's ground truth, EOD 1217 s had the aircraft kept flying.
    assert full.time_to_eod_s[0] == pytest.approx(1217.0, abs=1.0)
    # The last part of the flight (the knee) at 1 s and at 0.1 s steps.
    x0 = model.initial_state(0.3)[None]
    rest = plan.remaining(700.0)
    coarse = simulate_plan_to_eod(model, x0, rest, v_eod_v=17.0, horizon_s=3000.0)
    fine = simulate_plan_to_eod(model, x0, rest, v_eod_v=17.0, horizon_s=3000.0, dt_s=0.1)
    assert coarse.time_to_eod_s[0] > 200.0
    assert coarse.time_to_eod_s[0] == pytest.approx(fine.time_to_eod_s[0], abs=0.5)


def test_mixed_power_then_current_legs(thevenin: Battery) -> None:
    model = thevenin.model
    x0 = model.initial_state(0.9)
    plan = FlightPlan(legs=(FlightLeg(600.0, 'power', 300.0), FlightLeg(10.0, 'current', 20.0)))
    sim = simulate_plan_to_eod(model, x0[None], plan, v_eod_v=1.0, soc_floor=0.2,
                               horizon_s=1e4)
    first = simulate(model, x0, 1.0, power_w=np.full(600, 300.0))
    soc_600 = float(model.soc(first.states[-1]))
    expected = 600.0 + float(soc_floor_eod(thevenin, soc_600, 20.0))
    assert sim.time_to_eod_s[0] == pytest.approx(expected, abs=1e-6)
    assert sim.criteria == ('soc',)


def test_leg_boundaries_off_the_step_grid(thevenin: Battery) -> None:
    # Legs of 10.3 s and 0.4 s: steps end on the boundaries, so charge is counted exactly.
    plan = FlightPlan(legs=(FlightLeg(10.3, 'current', 30.0), FlightLeg(0.4, 'current', 0.0),
                            FlightLeg(5.0, 'current', 15.0)))
    sim = simulate_plan_to_eod(thevenin.model, thevenin.model.initial_state(0.22)[None], plan,
                               v_eod_v=1.0, soc_floor=0.2, horizon_s=1e4)
    charge = 0.02 * 6 * 3600.0 - 30.0 * 10.3
    assert sim.time_to_eod_s[0] == pytest.approx(10.7 + charge / 15.0, abs=1e-6)


def test_per_leg_multipliers(thevenin: Battery) -> None:
    model = thevenin.model
    x = model.initial_state(0.8)
    p = np.diag([0.02 ** 2, 0.01 ** 2])
    one_leg = predict_unscented(model, x, p, constant('current', 12.0), t_s=0.0, v_eod_v=1.0,
                                soc_floor=0.2)
    one_leg_per = predict_unscented(model, x, p, constant('current', 12.0), t_s=0.0,
                                    v_eod_v=1.0, soc_floor=0.2, load_sigma='per_leg')
    assert one_leg_per.eod_samples_s == pytest.approx(one_leg.eod_samples_s)

    i1, t1, i2 = 12.0, 600.0, 24.0      # the floor is reached in the second leg
    plan = FlightPlan(legs=(FlightLeg(t1, 'current', i1), FlightLeg(60.0, 'current', i2)))
    shared = predict_unscented(model, x, p, plan, t_s=0.0, v_eod_v=1.0, soc_floor=0.2)
    per_leg = predict_unscented(model, x, p, plan, t_s=0.0, v_eod_v=1.0, soc_floor=0.2,
                                load_sigma='per_leg')
    states, _ = state_sigma_points(model, x, p)
    points, _ = uniform_multiplier_points(0.3, 2)
    soc = np.repeat(states[:, 0], len(points))
    m1, m2 = np.tile(points[:, 0], len(states)), np.tile(points[:, 1], len(states))
    q_c = 6.0 * 3600.0
    expected = t1 + ((soc - 0.2) * q_c - m1 * i1 * t1) / (m2 * i2)
    assert per_leg.n_simulations == 5 * 5
    assert per_leg.eod_samples_s == pytest.approx(expected, abs=1e-6)
    # Independent legs partly cancel: less spread than one multiplier for the whole flight.
    assert per_leg.eod_std_s < 0.9 * shared.eod_std_s
    mc = predict_monte_carlo(model, x, p, plan, t_s=0.0, v_eod_v=1.0, soc_floor=0.2,
                             load_sigma='per_leg', n_samples=3000, rng=4)
    assert mc.eod_mean_s == pytest.approx(per_leg.eod_mean_s, rel=0.01)
    assert mc.eod_std_s == pytest.approx(per_leg.eod_std_s, rel=0.12)


def test_prediction_reads_the_plan_from_now(thevenin: Battery) -> None:
    model = thevenin.model
    x = model.initial_state(0.5)
    p = np.zeros((2, 2))
    plan = FlightPlan(legs=(FlightLeg(100.0, 'current', 60.0), FlightLeg(50.0, 'current', 12.0)),
                      uncertainty=0.0)
    at_120 = predict_unscented(model, x, p, plan, t_s=1120.0, plan_time_s=120.0, v_eod_v=1.0,
                               soc_floor=0.2)
    assert at_120.t_s == 1120.0 and at_120.future_current_a == 12.0
    assert at_120.rul_mean_s == pytest.approx(float(soc_floor_eod(thevenin, 0.5, 12.0)))
    at_0 = predict_unscented(model, x, p, plan, t_s=0.0, v_eod_v=1.0, soc_floor=0.2)
    assert at_0.eod_mean_s == pytest.approx(
        100.0 + float(soc_floor_eod(thevenin, 0.5 - 60.0 * 100.0 / 21600.0, 12.0)))


def test_already_at_eod(thevenin: Battery) -> None:
    res = predict_unscented(thevenin.model, thevenin.model.initial_state(0.15), np.zeros((2, 2)),
                            constant('current', 12.0), t_s=50.0, v_eod_v=1.0, soc_floor=0.2)
    assert res.eod_mean_s == pytest.approx(50.0) and res.criterion == 'soc'
    assert res.eod_lower_s == res.eod_median_s == res.t_s == 50.0
    collapse = predict_unscented(thevenin.model, thevenin.model.initial_state(0.5),
                                 np.zeros((2, 2)), constant('power', 1e6), t_s=0.0,
                                 v_eod_v=1.0, soc_floor=0.0)
    assert collapse.eod_mean_s == pytest.approx(0.0) and collapse.criterion == 'voltage'


def test_adaptive_steps_stay_close_to_one_second_steps(edge: Battery) -> None:
    plan = load_flight_plan(MISSIONS / 'paper002_edge540t_flight_plan.yaml')
    x = edge.model.initial_state(1.0)
    p = np.diag([140.0 ** 2, 5.0 ** 2, 0.5 ** 2])
    fixed = predict_unscented(edge.model, x, p, plan, t_s=0.0, v_eod_v=17.0)
    fast = predict_unscented(edge.model, x, p, plan, t_s=0.0, v_eod_v=17.0, max_dt_s=10.0)
    assert fast.eod_samples_s == pytest.approx(fixed.eod_samples_s, abs=1.0)
    assert fast.n_steps < fixed.n_steps / 5


# --- Results and baseline ------------------------------------------------------------------

def test_weighted_quantile_by_hand() -> None:
    values = [3.0, 1.0, 2.0, math.inf]
    weights = [0.25, 0.25, 0.25, 0.25]
    assert weighted_quantile(values, weights, 0.25) == 1.0
    assert weighted_quantile(values, weights, 0.26) == 2.0
    assert weighted_quantile(values, weights, 0.5) == 2.0
    assert weighted_quantile(values, weights, 0.9) == math.inf
    assert weighted_quantile([5.0, 7.0, 9.0], [1.0, 4.0, 1.0], 0.5) == 7.0
    with pytest.raises(ValueError, match='must not be NaN'):
        weighted_quantile([1.0, math.nan], [0.5, 0.5], 0.5)


def test_results_are_validated() -> None:
    good = summarize_eod(0.0, [10.0, 20.0], [0.5, 0.5], ('soc', 'soc'), method='m',
                         criterion='soc', horizon_s=100.0)
    assert good.eod_mean_s == 15.0 and good.eod_std_s == 5.0
    assert good.eod_lower_s == pytest.approx(15.0 - 1.959964 * 5.0)
    fields = {k: getattr(good, k) for k in (
        't_s', 'method', 'criterion', 'eod_mean_s', 'eod_median_s', 'eod_lower_s',
        'eod_upper_s', 'eod_std_s', 'n_simulations', 'n_reached', 'reached_probability',
        'horizon_s', 'bounds', 'bounds_probability')}
    for change, match in (({'eod_mean_s': math.nan}, 'must not be NaN'),
                          ({'eod_lower_s': 30.0}, 'eod_lower_s <= eod_upper_s'),
                          ({'criterion': 'magic'}, 'criterion must be one of'),
                          ({'n_reached': 5}, 'n_reached <= n_simulations')):
        with pytest.raises(ValueError, match=match):
            EodDistribution(**{**fields, **change})


def test_recent_load_is_the_time_weighted_window_mean() -> None:
    window = RecentLoad(100.0)
    with pytest.raises(ValueError, match='no load in the window yet'):
        window.plan()
    for k in range(1, 201):     # steps (k - 1, k]: 10 A up to 150 s, then 20 A
        window.add(float(k), 1.0, 10.0 if k <= 150 else 20.0)
    plan = window.plan(kind='current')
    # Steps ending in (100, 200]: 50 s at 10 A, 50 s at 20 A.
    assert window.mean == pytest.approx(15.0)
    assert plan.values.tolist() == [pytest.approx(15.0)]
    assert plan.is_power.tolist() == [False] and plan.uncertainty == 0.0
    assert plan.after_last_leg == 'repeat'
    empty = RecentLoad(10.0)
    assert empty.plan(fallback=-3.0).values.tolist() == [0.0]   # a charge holds no load


# --- Paper 002's experiment ----------------------------------------------------------------

def _truth_run(edge: Battery, plan: FlightPlan, bias: float) -> dict[str, np.ndarray]:
    """The Table 1 model flown to the cut-off under the plan's powers with turbulence."""
    legs = [(leg.duration_s, bias * leg.value) for leg in plan.legs]
    power = power_profile(legs, 1.0, total_s=2000.0, turbulence=0.05,
                          rng=np.random.default_rng(2024))
    run = simulate(edge.model, edge.model.initial_state(1.0), 1.0, power_w=power)
    below = np.flatnonzero(run.voltage_v <= edge.v_eod_v)
    k = int(below[0])
    v0, v1 = run.voltage_v[k - 1], run.voltage_v[k]
    eod = (k - 1) + (v0 - edge.v_eod_v) / (v0 - v1)
    return {'states': run.states, 'current': run.current_a, 'eod': np.array(eod)}


@pytest.mark.parametrize('bias', [1.0, 1.1])
def test_edge540t_predictions_lie_in_the_alpha_cone(edge: Battery, bias: float) -> None:
    # Paper 002 section 5: the model of Table 1 as the truth, flown under the sample flight's
    # plan (x bias) with 5 % turbulence; UT predictions every 60 s from the true state with a
    # small covariance and the plan (+/-30 %); all of them within the alpha = 0.3 cone.
    plan = load_flight_plan(MISSIONS / 'paper002_edge540t_flight_plan.yaml')
    truth = _truth_run(edge, plan, bias)
    eod_true = float(truth['eod'])
    p = np.diag([140.0 ** 2, 5.0 ** 2, 0.5 ** 2])       # SOC std 0.005
    median_err, mean_err, inside = [], [], []
    for t in np.arange(0.0, eod_true, 60.0):
        res = predict_unscented(edge.model, truth['states'][int(t)], p, plan, t_s=float(t),
                                v_eod_v=edge.v_eod_v, max_dt_s=None if bias == 1.0 else 10.0)
        rul_true = eod_true - t
        median_err.append((res.rul_median_s - rul_true) / rul_true)
        mean_err.append((res.rul_mean_s - rul_true) / rul_true)
        inside.append(res.eod_lower_s <= eod_true <= res.eod_upper_s)
    median, mean = np.array(median_err), np.array(mean_err)
    assert len(median) == int(eod_true // 60) + 1
    assert np.all(np.abs(median) <= 0.3) and np.all(np.abs(mean) <= 0.3), (median, mean)
    assert all(inside)
    if bias == 1.0:
        assert eod_true == pytest.approx(1217.0, abs=15.0)
        assert np.max(np.abs(median)) < 0.03
        # The mean sits ~3.5 % late: E[1/m] > 1 for a uniform load multiplier (Jensen).
        assert np.all((mean[:-1] > 0.02) & (mean[:-1] < 0.06))
    else:       # a plan 10 % light: RUL over-predicted by 12-13 %, more near the knee
        assert np.all((median > 0.1) & (median < 0.21))


def test_recent_mean_baseline_lags_the_takeoff(edge: Battery) -> None:
    # At 60 s the last 100 s are all take-off: the baseline holds the take-off current and
    # under-predicts badly, while the plan knows the 75 % throttle follows (paper 002, Fig. 14).
    plan = load_flight_plan(MISSIONS / 'paper002_edge540t_flight_plan.yaml')
    truth = _truth_run(edge, plan, 1.0)
    eod_true = float(truth['eod'])
    p = np.diag([140.0 ** 2, 5.0 ** 2, 0.5 ** 2])
    t = 60
    x = truth['states'][t]
    recent = RecentLoad(100.0)
    for k in range(t):
        recent.add(k + 1.0, 1.0, float(truth['current'][k]))
    baseline = predict_unscented(edge.model, x, p, recent.plan(kind='current'), t_s=float(t),
                                 plan_time_s=0.0, v_eod_v=17.0, max_dt_s=10.0, bounds='std',
                                 method='recent_mean_load')
    planned = predict_unscented(edge.model, x, p, plan, t_s=float(t), v_eod_v=17.0,
                                max_dt_s=10.0)
    assert baseline.method == 'recent_mean_load' and baseline.n_simulations == 7
    rul_true = eod_true - t
    assert (baseline.rul_mean_s - rul_true) / rul_true < -0.4
    assert abs(planned.rul_mean_s - rul_true) / rul_true < 0.05
