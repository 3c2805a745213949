"""The simulators' runs of fixed steps inside a current leg agree with stepping one at a time.

`simulate_plan_to_eod` has three ways through a current leg with fixed steps: row by row through
the model's float kernel (`run_to_bound`, few rows), runs of array steps (`simulate_steps`, or
`step_and_observe` in a loop; many rows), and single steps (leg boundaries, power legs, adaptive
steps; the reference here, with the runs switched off). They must give the same EODs, criteria
and step counts: the float kernels to rounding (math.exp against numpy's exp), the array runs to
the rounding of their time bookkeeping (`t + k dt` against `t` summed step by step).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from bhm_nodes.core import prediction
from bhm_nodes.core.battery import Battery
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan, KIND_CURRENT, KIND_POWER
from bhm_nodes.core.models import BatteryModel, NasaCircuitModel
from bhm_nodes.core.prediction import predict_unscented, simulate_plan_to_eod

class PlainModel:
    """A model without the run kernels: the simulator steps it one step at a time."""

    def __init__(self, model: BatteryModel, *, keep: tuple[str, ...] = ()) -> None:
        self.model = model
        self.keep = keep

    def __getattr__(self, name: str) -> Any:
        if name in ('simulate_steps', 'run_to_bound') and name not in self.keep:
            raise AttributeError(name)
        return getattr(self.model, name)


def current_plan(*legs: tuple[float, float], after: str = 'repeat') -> FlightPlan:
    return FlightPlan(legs=tuple(FlightLeg(d, KIND_CURRENT, i) for d, i in legs),
                      uncertainty=0.0, after_last_leg=after)


def spread_states(battery: Battery, socs: np.ndarray) -> np.ndarray:
    x = battery.model.initial_state(socs)
    rng = np.random.default_rng(7)
    return x + rng.normal(0.0, 1e-3, x.shape) * np.abs(x).max(axis=0)


CUT_OFFS = {'edge': (17.0, 17.7), 'thevenin': (20.0, 20.4)}   # mostly SOC floor, mostly voltage


@pytest.mark.parametrize('n_rows', [1, 7, 21, 40])
@pytest.mark.parametrize('which', ['edge', 'thevenin'])
def test_runs_agree_with_single_steps(request: pytest.FixtureRequest,
                                      monkeypatch: pytest.MonkeyPatch, which: str,
                                      n_rows: int) -> None:
    battery = request.getfixturevalue(which)
    # Rows from nearly empty to full: some end in the first run, by voltage or by the floor,
    # some in later legs, some not within the horizon.
    x0 = battery.model.clamp(spread_states(battery, np.linspace(0.22, 1.0, n_rows)))
    scale = battery.capacity_ah
    plan = current_plan((300.5, 2.0 * scale), (101.0, 0.5 * scale), (1.0, 1.5 * scale))
    mult = np.linspace(0.7, 1.3, n_rows)
    seen: set[str] = set()
    for v_eod in CUT_OFFS[which]:
        kwargs = dict(multipliers=mult, v_eod_v=v_eod, soc_floor=0.2, dt_s=1.0,
                      horizon_s=1300.0)
        fast = simulate_plan_to_eod(battery.model, x0, plan, **kwargs)
        arrays = simulate_plan_to_eod(PlainModel(battery.model, keep=('simulate_steps',)), x0,
                                      plan, **kwargs)
        loop = simulate_plan_to_eod(PlainModel(battery.model), x0, plan, **kwargs)
        with monkeypatch.context() as m:
            m.setattr(prediction, '_MIN_RUN', 10 ** 9)   # no runs: single steps throughout
            ref = simulate_plan_to_eod(battery.model, x0, plan, **kwargs)
        seen |= set(ref.criteria)
        assert fast.criteria == ref.criteria == arrays.criteria == loop.criteria
        assert fast.n_steps == ref.n_steps == arrays.n_steps == loop.n_steps
        np.testing.assert_array_equal(loop.time_to_eod_s, arrays.time_to_eod_s)
        assert np.array_equal(np.isinf(fast.time_to_eod_s), np.isinf(ref.time_to_eod_s))
        finite = np.isfinite(ref.time_to_eod_s)
        np.testing.assert_allclose(fast.time_to_eod_s[finite], ref.time_to_eod_s[finite],
                                   rtol=0, atol=1e-6)
        np.testing.assert_allclose(arrays.time_to_eod_s[finite], ref.time_to_eod_s[finite],
                                   rtol=0, atol=1e-9)
    assert seen == {'voltage', 'soc', 'none'} or n_rows == 1


def test_nasa_array_run_is_step_and_observe_repeated(edge: Battery) -> None:
    model = edge.model
    assert isinstance(model, NasaCircuitModel)
    for n_rows in (5, 30):   # the float and the array forms of step_and_observe
        x = spread_states(edge, np.linspace(0.3, 0.95, n_rows))
        i = np.linspace(5.0, 60.0, n_rows)
        e, s = model.source_and_resistance(x)[0], model.soc(x)
        x_run, e_run, r_run, soc_run = model.simulate_steps(x, i, 1.0, 25, source_v=e, soc=s)
        assert r_run == 0.0
        for k in range(25):
            x, e, _, s = model.step_and_observe(x, i, 1.0, source_v=e, soc=s)
            np.testing.assert_array_equal(e_run[k], e)
            np.testing.assert_array_equal(soc_run[k], s)
        np.testing.assert_array_equal(x_run, x)


@pytest.mark.parametrize('which', ['edge', 'thevenin'])
def test_run_to_bound_stops_at_the_first_crossing(request: pytest.FixtureRequest,
                                                  which: str) -> None:
    battery = request.getfixturevalue(which)
    model = battery.model
    x = model.initial_state(0.5)
    i = 3.0 * battery.capacity_ah
    e, r = (float(np.asarray(v).ravel()[0]) for v in model.source_and_resistance(x[None]))
    v_now = e - r * i
    s = float(model.soc(x))
    v_eod = v_now - 0.3
    res = model.run_to_bound(x.tolist(), i, 1.0, 10_000, v_eod_v=v_eod, soc_floor=0.0,
                             source_v=e, soc=s, dv=v_now - v_eod, ds=s)
    assert 1 < res.n_steps < 10_000
    assert res.dv_prev > 0.0 >= res.dv_last
    # The same steps through the array methods.
    xa = x[None].copy()
    for _ in range(res.n_steps):
        xa = model.step(xa, i, 1.0)
    np.testing.assert_allclose(np.array(res.x), xa[0], rtol=1e-11)
    assert float(model.voltage(xa, i)[0]) - v_eod == pytest.approx(res.dv_last, abs=1e-9)
    # A run that reaches no bound takes all its steps and says so.
    low = v_now - 5.0
    short = model.run_to_bound(x.tolist(), i, 1.0, 3, v_eod_v=low, soc_floor=0.0,
                               source_v=e, soc=s, dv=v_now - low, ds=s)
    assert short.n_steps == 3 and short.dv_last > 0.0 and short.ds_last > 0.0


def test_row_kernel_without_math_exp_for_huge_exponents(edge: Battery) -> None:
    # math.exp raises OverflowError where numpy returns inf: such a model uses numpy's.
    model = edge.model
    assert isinstance(model, NasaCircuitModel)
    with np.errstate(over='ignore'):   # Rcp = inf at high SOC: a broken model, but no crash
        wild = dataclasses.replace(model, rcp2=800.0)
        assert not wild._math_exp_safe and model._math_exp_safe
        with pytest.raises(OverflowError):
            math.exp(wild.rcp2 * 0.95)
        x0 = np.stack([wild.initial_state(0.95), wild.initial_state(0.5)])
        plan = current_plan((1000.0, 20.0))
        fast = simulate_plan_to_eod(wild, x0, plan, v_eod_v=17.0, horizon_s=3000.0)
        ref = simulate_plan_to_eod(PlainModel(wild), x0, plan, v_eod_v=17.0, horizon_s=3000.0)
    assert fast.criteria == ref.criteria
    np.testing.assert_allclose(fast.time_to_eod_s, ref.time_to_eod_s, atol=1e-6)


def test_power_legs_and_adaptive_steps_take_single_steps(edge: Battery) -> None:
    # Only fixed steps inside current legs run: a power leg re-solves the current every step.
    calls = {'simulate_steps': 0, 'run_to_bound': 0}

    class Counting(PlainModel):
        def __getattr__(self, name: str) -> Any:
            attr = getattr(self.model, name)
            if name in calls:
                def counted(*args: Any, **kwargs: Any) -> Any:
                    calls[name] += 1
                    return attr(*args, **kwargs)
                return counted
            return attr

    model = Counting(edge.model)
    x = edge.model.initial_state(1.0)
    p = np.diag([140.0 ** 2, 5.0 ** 2, 0.5 ** 2])
    power = FlightPlan(legs=(FlightLeg(100.0, KIND_POWER, 400.0),), uncertainty=0.3)
    predict_unscented(model, x, p, power, t_s=0.0, v_eod_v=17.0)
    predict_unscented(model, x, p, current_plan((100.0, 20.0)), t_s=0.0, v_eod_v=17.0,
                      max_dt_s=10.0)
    assert calls == {'simulate_steps': 0, 'run_to_bound': 0}
    predict_unscented(model, x, p, current_plan((100.0, 20.0)), t_s=0.0, v_eod_v=17.0)
    assert calls['run_to_bound'] > 0
    assert prediction._ROW_RUN_LIMIT >= 7
    assert math.isfinite(prediction._MAX_RUN)
