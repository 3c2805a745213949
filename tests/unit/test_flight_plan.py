"""Flight plans (docs/formats.md), the drone energy model and the mission library."""
from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.flight_plan import (
    climb_power_w, cruise_power_w, descent_power_w, energy_cost_per_km_usd, eq1_power_w,
    flight_plan_from_dict, FlightLeg, FlightPlan, FlightPlanError, G_MPS2, hover_power_w,
    load_flight_plan, Vehicle, worst_case_energy_kwh)
from bhm_nodes.models import simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'
MISSIONS = CONFIG / 'missions'

SPEC9 = {
    'legs': [
        {'name': 'takeoff', 'duration_s': 60.0, 'power_w': 1500.0},
        {'name': 'cruise', 'duration_s': 300.0, 'power_w': 900.0},
    ],
    'uncertainty': 0.3,
    'after_last_leg': 'repeat',
}
PAPER000 = {'mass_kg': 4.0, 'lift_to_drag': 3.0, 'efficiency': 0.5, 'electronics_w': 100.0}
HEXA = {'mass_kg': 10.0, 'rotor_count': 6, 'rotor_diameter_m': 0.5334, 'efficiency': 0.5,
        'electronics_w': 100.0}


def write(tmp_path: Path, data: Any, name: str = 'plan.yaml') -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def test_spec9_example_loads_and_gives_the_load_at_any_time(tmp_path: Path) -> None:
    plan = load_flight_plan(write(tmp_path, SPEC9))
    assert plan.uncertainty == 0.3 and plan.after_last_leg == 'repeat'
    assert plan.duration_s == 360.0
    t = np.array([-5.0, 0.0, 59.999, 60.0, 359.9, 360.0, 1e5])
    kinds, values = plan.load_at(t)
    assert list(kinds) == ['power'] * 7
    assert values.tolist() == [1500.0, 1500.0, 1500.0, 900.0, 900.0, 900.0, 900.0]
    kinds2, values2 = plan.load_at(t.reshape(7, 1))
    assert kinds2.shape == values2.shape == (7, 1)


def test_rest_after_the_last_leg_is_no_load() -> None:
    plan = flight_plan_from_dict({**SPEC9, 'after_last_leg': 'rest'})
    kinds, values = plan.load_at([359.0, 360.0, 4000.0])
    assert list(kinds) == ['power', 'current', 'current']
    assert values.tolist() == [900.0, 0.0, 0.0]
    assert plan.leg_index_at([359.0, 360.0]).tolist() == [1, 2]


def test_defaults_are_papers_002_uncertainty_and_repeat() -> None:
    plan = flight_plan_from_dict({'legs': SPEC9['legs']})
    assert plan.uncertainty == 0.3 and plan.after_last_leg == 'repeat'


def test_mixed_power_and_current_legs_keep_their_kind() -> None:
    plan = flight_plan_from_dict({'legs': [
        {'duration_s': 10.0, 'power_w': 500.0},
        {'duration_s': 30.0, 'current_a': 20.0},
        {'duration_s': 10.0, 'power_w': 300.0}]})
    kinds, values = plan.load_at([5.0, 10.0, 39.0, 45.0, 99.0])
    assert list(kinds) == ['power', 'current', 'current', 'power', 'power']
    assert values.tolist() == [500.0, 20.0, 20.0, 300.0, 300.0]
    assert plan.is_power.tolist() == [True, False, True]
    assert plan.mean_load('power') == pytest.approx(400.0)
    assert plan.mean_load('current') == pytest.approx(20.0)


@pytest.mark.parametrize('after', ['repeat', 'rest'])
def test_remaining_plan_is_the_plan_shifted_to_now(after: str) -> None:
    plan = FlightPlan(legs=(FlightLeg(60.0, 'power', 800.0), FlightLeg(40.5, 'current', 12.0),
                            FlightLeg(100.0, 'power', 400.0)), after_last_leg=after)
    tau = np.linspace(0.0, 400.0, 4001)
    for t_now in (0.0, 30.0, 60.0, 100.5, 150.25, 200.5, 250.0, 1000.0):
        rest = plan.remaining(t_now)
        kinds, values = rest.load_at(tau)
        kinds0, values0 = plan.load_at(t_now + tau)
        assert np.array_equal(kinds, kinds0), t_now
        assert np.array_equal(values, values0), t_now
    assert [leg.duration_s for leg in plan.remaining(70.0).legs] == [30.5, 100.0]
    assert plan.remaining(0.0) is plan


def test_flight_plan_validation() -> None:
    leg = FlightLeg(10.0, 'power', 100.0)
    with pytest.raises(ValueError, match='at least one leg'):
        FlightPlan(legs=())
    with pytest.raises(ValueError, match=r'uncertainty must be in \[0, 1\)'):
        FlightPlan(legs=(leg,), uncertainty=1.0)
    with pytest.raises(ValueError, match='after_last_leg must be one of'):
        FlightPlan(legs=(leg,), after_last_leg='loop')
    with pytest.raises(ValueError, match='duration_s must be a positive number'):
        FlightLeg(0.0, 'power', 100.0)
    with pytest.raises(ValueError, match='kind must be one of'):
        FlightLeg(1.0, 'torque', 100.0)
    with pytest.raises(ValueError, match='needs a number >= 0'):
        FlightLeg(1.0, 'current', -3.0)
    plan = FlightPlan(legs=[leg])           # a list is frozen into a tuple
    assert isinstance(plan.legs, tuple)
    with pytest.raises(ValueError):
        plan.values[0] = 5.0                # read-only


# --- Energy model ---------------------------------------------------------------------------

def test_eq1_reproduces_papers_000_example() -> None:
    # (2 + 4) 45 / (370 0.5 3) + 0.1 = 0.58649 kW, the paper's "0.59 kW".
    v = Vehicle(**PAPER000)
    assert eq1_power_w(v, speed_kmh=45.0, payload_kg=2.0) == pytest.approx(
        1000.0 * (6.0 * 45.0 / 555.0 + 0.1), rel=1e-12)
    assert eq1_power_w(v, speed_kmh=45.0, payload_kg=2.0) == pytest.approx(590.0, abs=5.0)
    plan = flight_plan_from_dict({'vehicle': PAPER000, 'legs': [
        {'duration_s': 300.0, 'energy_model': {'speed_kmh': 45.0, 'payload_kg': 2.0}},
        {'duration_s': 300.0, 'energy_model': {'mode': 'cruise', 'speed_mps': 12.5,
                                               'payload_kg': 2.0}}]})
    assert plan.values == pytest.approx([586.486486, 586.486486], rel=1e-6)
    assert plan.is_power.all()
    assert 'eq 1' in plan.legs[0].note and '45 km/h' in plan.legs[0].note


def test_momentum_theory_by_hand() -> None:
    v = Vehicle(**HEXA)
    area = 6 * math.pi * 0.5334 ** 2 / 4.0
    thrust = 12.0 * G_MPS2
    hover = thrust ** 1.5 / math.sqrt(2.0 * 1.225 * area) / 0.5 + 100.0
    assert hover_power_w(v, payload_kg=2.0) == pytest.approx(hover, rel=1e-12)
    assert hover == pytest.approx(1508.7, abs=0.1)
    v_h = math.sqrt(thrust / (2.0 * 1.225 * area))
    climb = thrust * (1.5 + math.sqrt(1.5 ** 2 + v_h ** 2)) / 0.5 + 100.0
    assert climb_power_w(v, climb_rate_mps=3.0, payload_kg=2.0) == pytest.approx(climb, rel=1e-12)
    assert climb_power_w(v, climb_rate_mps=0.0, payload_kg=2.0) == pytest.approx(hover)
    assert descent_power_w(v, payload_kg=2.0) == hover
    # Cruise floored at the hover power only when asked.
    floored = Vehicle(**HEXA, cruise_min_hover_fraction=1.0)
    assert cruise_power_w(v, speed_kmh=43.2, payload_kg=2.0) == pytest.approx(1034.054, abs=1e-3)
    assert cruise_power_w(floored, speed_kmh=43.2, payload_kg=2.0) == pytest.approx(hover)


def test_distance_and_height_legs_take_their_duration_from_the_speed() -> None:
    plan = flight_plan_from_dict({'vehicle': HEXA, 'legs': [
        {'distance_km': 5.0, 'energy_model': {'speed_mps': 12.0}},
        {'distance_km': 5.0, 'energy_model': {'speed_kmh': 43.2, 'headwind_factor': 0.2}},
        {'height_m': 120.0, 'energy_model': {'mode': 'climb', 'climb_rate_mps': 4.0}},
        {'height_m': 60.0, 'energy_model': {'mode': 'descend', 'descent_rate_mps': 2.0}},
        {'duration_s': 10.0, 'energy_model': {'mode': 'hover', 'payload_kg': 1.0,
                                              'power_share': 0.5}}]})
    durations = [leg.duration_s for leg in plan.legs]
    assert durations == pytest.approx([5000.0 / 12.0, 5000.0 / 12.0 / 0.8, 30.0, 30.0, 10.0])
    # The headwind changes the ground speed, not the power at airspeed (eq 2's d/(1 - HWF)).
    assert plan.values[0] == plan.values[1]
    v = Vehicle(**HEXA)
    assert plan.values[4] == pytest.approx(0.5 * hover_power_w(v, payload_kg=1.0))


def test_eq2_is_eq1_power_times_the_flight_time_and_eq3_prices_it() -> None:
    v = Vehicle(**PAPER000)
    by_hand = 10.0 / 0.8 * (6.0 / 555.0 + 0.1 / 45.0)
    energy = worst_case_energy_kwh(v, distance_km=10.0, speed_kmh=45.0, payload_kg=2.0,
                                   headwind_factor=0.2)
    assert energy == pytest.approx(by_hand, rel=1e-12)
    hours = 10.0 / (45.0 * 0.8)
    assert energy == pytest.approx(eq1_power_w(v, speed_kmh=45.0, payload_kg=2.0) / 1000 * hours)
    cost = energy_cost_per_km_usd(v, speed_kmh=45.0, payload_kg=2.0)
    assert cost == pytest.approx(0.12 / 0.8 * (6.0 / 555.0 + 0.1 / 45.0), rel=1e-12)


def test_vehicle_validation() -> None:
    with pytest.raises(ValueError, match='mass_kg must be a positive number'):
        Vehicle(mass_kg=0.0)
    with pytest.raises(ValueError, match=r'efficiency must be in \(0, 1\]'):
        Vehicle(mass_kg=1.0, efficiency=1.5)
    with pytest.raises(ValueError, match='rotor_count must be a whole number'):
        Vehicle(mass_kg=1.0, rotor_count=0)
    with pytest.raises(ValueError, match='needs the rotor geometry'):
        hover_power_w(Vehicle(mass_kg=1.0))
    with pytest.raises(ValueError, match=r'headwind_factor must be in \[0, 1\)'):
        worst_case_energy_kwh(Vehicle(mass_kg=1.0), distance_km=1.0, speed_kmh=10.0,
                              headwind_factor=1.0)


# --- File errors ----------------------------------------------------------------------------

def _mutate(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    data = copy.deepcopy({'vehicle': HEXA, 'legs': [
        {'name': 'up', 'height_m': 30.0, 'energy_model': {'mode': 'climb',
                                                          'climb_rate_mps': 3.0}},
        {'name': 'go', 'duration_s': 60.0, 'energy_model': {'speed_kmh': 40.0,
                                                            'payload_kg': 2.0}},
        {'name': 'loiter', 'duration_s': 60.0, 'power_w': 900.0}]})
    target: Any = data
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


_DELETE = object()


@pytest.mark.parametrize('path, value, match', [
    (('legs', 2, 'duration_s'), _DELETE, r'legs\[2\]\.duration_s is missing'),
    (('legs', 2, 'current_a'), 10.0, r"legs\[2\] needs exactly one of \['power_w', 'current_a'"),
    (('legs', 2, 'power_w'), -5.0, r'legs\[2\]\.power_w must be a number >= 0'),
    (('legs', 2, 'duration_s'), 'long', r'legs\[2\]\.duration_s must be a finite number'),
    (('legs', 2, 'power_W'), 3.0, r"unknown key 'legs\[2\]\.power_W' \(did you mean 'legs\[2\]\.power_w'\?\)"),
    (('legs', 2, 'distance_km'), 1.0, r'legs\[2\]\.distance_km applies to energy_model legs'),
    (('legs', 1, 'energy_model', 'speed_kmh'), 0.0,
     r'legs\[1\]\.energy_model\.speed_kmh must be a positive number'),
    (('legs', 1, 'energy_model', 'speed_mps'), 10.0,
     r"legs\[1\]\.energy_model needs exactly one of \['speed_kmh', 'speed_mps'\]"),
    (('legs', 1, 'energy_model', 'mode'), 'warp', r'legs\[1\]\.energy_model\.mode must be one of'),
    (('legs', 1, 'energy_model', 'climb_rate_mps'), 2.0,
     r"legs\[1\]\.energy_model\.climb_rate_mps does not apply to mode 'cruise'"),
    (('legs', 1, 'energy_model', 'headwind_factor'), 1.2,
     r'legs\[1\]\.energy_model\.headwind_factor must be in \[0, 1\)'),
    (('legs', 1, 'energy_model', 'payload_kg'), -1.0,
     r'legs\[1\]\.energy_model\.payload_kg must be a number >= 0'),
    (('legs', 1, 'height_m'), 5.0, r'legs\[1\]\.height_m does not apply to energy_model mode'),
    (('legs', 0, 'energy_model', 'climb_rate_mps'), _DELETE,
     r'legs\[0\]\.energy_model\.climb_rate_mps is needed'),
    (('legs', 0, 'duration_s'), 10.0,
     r"legs\[0\] needs exactly one of \['duration_s', 'height_m'"),
    (('vehicle', 'rotor_count'), _DELETE, r'legs\[0\]\.energy_model: mode .climb. needs momentum'),
    (('vehicle', 'mass_kg'), _DELETE, r'legs\[0\]\.energy_model: mass_kg is needed'),
    (('vehicle', 'efficiency'), 2.0, r'vehicle: efficiency must be in \(0, 1\]'),
    (('legs', 1, 'energy_model', 'efficiency'), 0.0,
     r'legs\[1\]\.energy_model \(vehicle\): efficiency must be'),
    (('vehicle', 'wings'), 2, r"unknown key 'vehicle\.wings' \(allowed: mass_kg, lift_to_drag"),
    (('uncertainty',), 1.5, r'uncertainty must be in \[0, 1\)'),
    (('after_last_leg',), 'hover', 'after_last_leg must be one of'),
    (('legs',), [], 'legs must be a non-empty list'),
    (('plan_b',), 1, r"unknown key 'plan_b' \(allowed: name, source"),
])
def test_plan_errors_name_the_file_the_leg_and_the_key(tmp_path: Path, path: tuple[Any, ...],
                                                       value: Any, match: str) -> None:
    file = write(tmp_path, _mutate(path, value), 'bad_plan.yaml')
    with pytest.raises(FlightPlanError, match=match) as info:
        load_flight_plan(file)
    assert str(file) in str(info.value)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(FlightPlanError, match='cannot read flight plan'):
        load_flight_plan(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('legs: [\n', encoding='utf-8')
    with pytest.raises(FlightPlanError, match='is not valid YAML'):
        load_flight_plan(bad)
    with pytest.raises(FlightPlanError, match='must be a YAML mapping'):
        flight_plan_from_dict([1, 2])
    with pytest.raises(FlightPlanError, match=r'legs\[0\] must be a mapping'):
        flight_plan_from_dict({'legs': [5]})


# --- Mission library ------------------------------------------------------------------------

def test_every_mission_file_loads() -> None:
    files = sorted(MISSIONS.glob('*.yaml'))
    assert len(files) >= 4
    for file in files:
        plan = load_flight_plan(file)
        assert plan.name == file.stem
        assert plan.source


def test_edge540t_plans_follow_paper002_phases() -> None:
    plan = load_flight_plan(MISSIONS / 'paper002_edge540t_flight_plan.yaml')
    assert [leg.duration_s for leg in plan.legs] == [60.0, 275.0, 228.0, 142.0]
    assert plan.after_last_leg == 'repeat' and plan.uncertainty == 0.3
    p75 = plan.values[1]
    # P proportional to throttle^3: 85 % is (0.85/0.75)^3 P75, take-off at full throttle.
    assert plan.values == pytest.approx([p75 / 0.75 ** 3, p75, p75 * (0.85 / 0.75) ** 3, p75],
                                        abs=0.1)
    experiment = load_flight_plan(MISSIONS / 'paper002_edge540t_experiment.yaml')
    assert [leg.duration_s for leg in experiment.legs[:5]] == [60.0, 275.0, 228.0, 142.0, 193.0]
    assert experiment.values[5] == p75


@pytest.mark.parametrize('file, duration_s, mean_current_a, end_soc, paper_current_a', [
    ('paper001_delivery.yaml', 1006.3, 69.7, 0.367, 86.61),
    ('paper001_facade_inspection.yaml', 619.0, 69.4, 0.593, 79.24),
])
def test_paper001_missions_match_what_their_files_state(file: str, duration_s: float,
                                                        mean_current_a: float, end_soc: float,
                                                        paper_current_a: float) -> None:
    # The comparison with paper 001 stated in each file's assumptions, recomputed.
    plan = load_flight_plan(MISSIONS / file)
    assert plan.duration_s == pytest.approx(duration_s, abs=0.05)
    model = load_battery(CONFIG / 'battery_paper001_uav.yaml').model
    dt = 0.1
    t = (np.arange(int(round(plan.duration_s / dt))) + 0.5) * dt
    kinds, power = plan.load_at(t)
    assert set(kinds) == {'power'}
    res = simulate(model, model.initial_state(0.95), dt, power_w=power)
    assert np.all(np.isfinite(res.current_a))
    assert float(np.mean(res.current_a)) == pytest.approx(mean_current_a, abs=0.1)
    assert float(model.soc(res.states[-1])) == pytest.approx(end_soc, abs=0.002)
    # Derived from the energy model, these plans are lighter than the paper's profiles.
    assert 0.75 * paper_current_a < float(np.mean(res.current_a)) < paper_current_a
