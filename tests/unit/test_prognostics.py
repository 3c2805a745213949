"""EOD simulation and the prognoser's methods (docs/equations.md, EOD prediction)."""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.models import current_for_power
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan
from bhm_nodes.prognosis import (METHOD_NAMES, CutOff, EodDistribution, Prognoser, PrognoserConfig,
                                 SocTrendPredictor, constant_load, simulate_to_eod)
from bhm_nodes.core.tracker import SocEstimate
from bhm_nodes.config.share import packaged_battery_file


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


def _run(model, x0, kind: str, value: float, **cut_off) -> tuple[np.ndarray, list[str]]:
    sim = simulate_to_eod(model, x0, constant_load(value, kind), CutOff(**cut_off))
    return sim.time_to_eod_s, list(sim.criteria)


def test_soc_floor_reached_at_the_coulomb_counting_time(battery: Battery) -> None:
    x0 = battery.model.initial_state(np.array([0.9, 0.6]))
    times, crit = _run(battery.model, x0, 'current', 6.0, horizon_s=1e5, v_eod_v=0.1,
                       soc_floor=0.2)
    expected = (np.array([0.9, 0.6]) - 0.2) * 6.0 * 3600.0 / 6.0
    assert times == pytest.approx(expected, abs=1e-6)
    assert crit == ['soc', 'soc']


def test_voltage_cut_off_matches_a_fine_step_search(battery: Battery) -> None:
    model = battery.model
    x0 = model.initial_state(0.7)
    times, crit = _run(model, x0[None], 'power', 450.0, horizon_s=1e4, v_eod_v=battery.v_eod_v)
    x, t, dt = x0.copy(), 0.0, 0.05
    while True:
        i = float(current_for_power(model, x, 450.0))
        if float(model.voltage(x, i)) <= battery.v_eod_v:
            break
        x = model.step(x, i, dt)
        t += dt
    assert crit == ['voltage']
    assert times[0] == pytest.approx(t, abs=1.0)


def test_no_eod_within_the_horizon_is_inf(battery: Battery) -> None:
    x0 = battery.model.initial_state(np.array([0.9]))
    times, crit = _run(battery.model, x0, 'current', 1.0, horizon_s=60.0,
                       v_eod_v=battery.v_eod_v, soc_floor=0.2)
    assert times[0] == math.inf and crit == ['none']


def test_power_that_cannot_be_delivered_is_an_immediate_eod(battery: Battery) -> None:
    x0 = battery.model.initial_state(np.array([0.5]))
    times, crit = _run(battery.model, x0, 'power', 1e6, horizon_s=60.0,
                       v_eod_v=battery.v_eod_v)
    assert times[0] == 0.0 and crit == ['voltage']


def test_cut_off_is_validated() -> None:
    for change, match in (({'dt_s': 0.0}, 'dt_s must be a positive'),
                          ({'max_dt_s': 0.5}, 'max_dt_s must be None or a number >= dt_s'),
                          ({'soc_floor': 1.0}, 'soc_floor must be in'),
                          ({'v_eod_v': math.nan}, 'v_eod_v must be a finite')):
        with pytest.raises(ValueError, match=match):
            CutOff(**{'v_eod_v': 18.0, **change})


class _Estimate(NamedTuple):
    t_s: float
    state: np.ndarray
    covariance: np.ndarray


def test_soc_trend_counts_the_soc_down_through_the_legs(battery: Battery) -> None:
    # 6 Ah: 0.5 of SOC is 3 Ah; 100 s at 36 A (1 Ah), then 18 A holds (2 Ah in 400 s).
    model = battery.model
    x = model.initial_state(0.7)
    predictor = SocTrendPredictor(model, CutOff(v_eod_v=0.0, soc_floor=0.2, horizon_s=1e4))
    plan = FlightPlan(legs=(FlightLeg(100.0, 'current', 36.0), FlightLeg(50.0, 'current', 18.0)))
    res = predictor.predict(_Estimate(5.0, x, np.zeros((2, 2))), plan)
    assert res.eod_mean_s == pytest.approx(5.0 + 500.0)
    assert res.eod_lower_s == res.eod_upper_s == res.eod_mean_s and res.criterion == 'soc'
    rest = dataclasses.replace(plan, after_last_leg='rest')
    assert predictor.predict(_Estimate(5.0, x, np.zeros((2, 2))), rest).eod_mean_s == math.inf
    with pytest.raises(ValueError, match='current legs only'):
        predictor.predict(_Estimate(5.0, x, np.zeros((2, 2))), constant_load(100.0, 'power'))


def _estimates(battery: Battery, n: int, dt: float, current: float) -> list[SocEstimate]:
    model = battery.model
    x = model.initial_state(0.9)
    out = []
    for k in range(n):
        x = model.step(x, current, dt)
        out.append(SocEstimate(
            t_s=1000.0 + k * dt, soc=float(x[0]), soc_std=0.01, state=x.copy(),
            covariance=np.diag([1e-4, 1e-4]), voltage_v=float(model.voltage(x, current)),
            current_a=current, voltage_pred_v=math.nan, innovation_v=0.0,
            innovation_std_v=0.0))
    return out


def test_prognoser_predicts_every_period_of_stamp_time(battery: Battery) -> None:
    prog = Prognoser(battery, PrognoserConfig(period_s=30.0))
    stamps = []
    for est in _estimates(battery, 600, 0.5, 12.0):   # 300 s
        for pred in prog.update(est):
            stamps.append((pred.t_s, pred.method))
    times = sorted({t for t, _ in stamps})
    assert np.diff(times) == pytest.approx(np.full(len(times) - 1, 30.0))
    assert len(times) == 9
    assert {m for _, m in stamps} == {'unscented', 'voltage_sim_mean_power', 'soc_slope_ema'}


def test_a_gap_in_the_estimates_is_one_prediction_and_counted_as_skipped_periods(
        battery: Battery) -> None:
    prog = Prognoser(battery, PrognoserConfig(period_s=10.0, methods=('soc_slope_ema',)))
    estimates = _estimates(battery, 120, 1.0, 12.0)   # stamps 1000..1119 s
    times = [p.t_s for e in estimates[:16] for p in prog.update(e)]
    assert times == [1010.0] and prog.periods_skipped == 0
    # Nothing from 1015 s to 1052 s: the periods due at 1020, 1030 and 1040 s have no estimate.
    times += [p.t_s for e in estimates[52:] for p in prog.update(e)]
    assert times == [1010.0, 1052.0, 1060.0, 1070.0, 1080.0, 1090.0, 1100.0, 1110.0]
    assert prog.periods_skipped == 3


def test_slope_method_is_exact_for_a_linear_discharge(battery: Battery) -> None:
    prog = Prognoser(battery, PrognoserConfig(methods=('soc_slope_ema',), period_s=60.0))
    preds = [p for est in _estimates(battery, 1200, 0.5, 12.0) for p in prog.update(est)]
    last = preds[-1]
    soc_now = 0.9 - 12.0 * (last.t_s - 1000.0 + 0.5) / (6.0 * 3600.0)
    expected = last.t_s + (soc_now - battery.soc_floor) * 6.0 * 3600.0 / 12.0
    assert last.eod_mean_s == pytest.approx(expected, rel=1e-6)
    assert last.eod_lower_s < last.eod_mean_s < last.eod_upper_s


def test_voltage_method_bounds_follow_the_soc_uncertainty(battery: Battery) -> None:
    prog = Prognoser(battery, PrognoserConfig(methods=('voltage_sim_mean_power',), period_s=30.0))
    preds = [p for est in _estimates(battery, 240, 0.5, 20.0) for p in prog.update(est)]
    p = preds[-1]
    ests = _estimates(battery, 240, 0.5, 20.0)
    window = [e.voltage_v * e.current_a for e in ests if e.t_s > p.t_s - 100.0 and e.t_s <= p.t_s]
    assert p.future_power_w == pytest.approx(np.mean(window), rel=2e-3)
    assert p.criterion in ('voltage', 'soc')
    n = 2 * battery.model.n_states + 1     # the state's sigma points, no load points
    assert p.n_simulations == n and p.n_reached == n
    assert p.eod_lower_s < p.eod_mean_s < p.eod_upper_s
    assert p.rul_mean_s > 0


def test_every_method_gives_one_result_type(battery: Battery) -> None:
    prog = Prognoser(battery, PrognoserConfig(methods=tuple(METHOD_NAMES), period_s=30.0,
                                              mc_samples=20))
    preds = [p for est in _estimates(battery, 240, 0.5, 20.0) for p in prog.update(est)]
    assert {p.method for p in preds} == set(METHOD_NAMES)
    assert all(type(p) is EodDistribution for p in preds)
    assert all(p.t_s <= p.eod_lower_s <= p.eod_median_s <= p.eod_upper_s for p in preds)


@pytest.mark.parametrize('kwargs, match', [
    ({'methods': ('magic',)}, 'unknown prognostic methods'),
    ({'period_s': 0.0}, 'period_s must be a positive number'),
    ({'sim_dt_s': 10.0, 'horizon_s': 5.0}, 'must not exceed horizon_s'),
])
def test_config_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PrognoserConfig(**kwargs)


def test_joint_estimates_are_predicted_with_their_resistance() -> None:
    """An ekf_joint/ukf_joint estimate carries r0_scale: the prediction flies that resistance."""
    battery = load_battery(packaged_battery_file())
    prognoser = Prognoser(battery, PrognoserConfig(methods=('unscented', 'voltage_sim_mean_power'),
                                                    period_s=1.0))
    results = {}
    for scale in (1.0, 1.5):
        x = np.array([0.5, 0.0, scale])
        est = SocEstimate(t_s=0.0, soc=0.5, soc_std=0.01, state=x,
                          covariance=np.diag([1e-4, 1e-4, 1e-4]), voltage_v=21.5, current_a=20.0,
                          voltage_pred_v=21.5, innovation_v=0.0, innovation_std_v=0.01)
        results[scale] = [prognoser.predict(est, m) for m in prognoser.config.methods]
    for base, high in zip(results[1.0], results[1.5]):
        assert high.eod_mean_s < base.eod_mean_s      # more resistance: the cut-off comes earlier
    bad = SocEstimate(t_s=0.0, soc=0.5, soc_std=0.01, state=np.zeros(5), covariance=np.eye(5),
                      voltage_v=21.5, current_a=20.0, voltage_pred_v=21.5, innovation_v=0.0,
                      innovation_std_v=0.01)
    with pytest.raises(ValueError, match='5 states does not fit'):
        prognoser.predict(bad, 'unscented')
