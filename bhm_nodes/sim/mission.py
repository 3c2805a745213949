"""A flight plan flown by a simulated truth, sampled by a simulated sensor.

The truth flies the plan's legs in order (power legs solved for the current at every step,
current legs as they are) from t = 0; after the last leg it keeps the last leg's load until the
loaded voltage reaches the cut-off (`after_last_leg: repeat`) or stops at the end of the plan
(`rest`). Two truths produce a `TruthFlight` on the sensor's time grid:

- `fly_battery`: a battery file's own model (`bhm_nodes.models.eod`), a model-matched
  truth; its SOC is the model's.
- `bhm_nodes.sim.pybamm_cell.fly_pybamm`: a PyBaMM cell scaled to a pack.

Time grid: samples every `1/rate_hz` from t = 0. A sample's current is the mean current over
the interval that ends at it (the charge drawn over the interval / its length: a sensor's
anti-alias filter, and what the product assumes when it holds `i[k]` over `(t[k-1], t[k]]`);
its voltage is the terminal voltage at that instant. Leg changes between two samples are
simulated where they happen. `measure` adds the sensor's Gaussian noise and current bias.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan
from bhm_nodes.models import BatteryModel, current_for_power, simulate
from bhm_nodes.sim.output import SimulatedRecording

FloatArray = NDArray[np.float64]

REPEAT_CHUNK_S = 600.0      # the repeated last leg is flown in chunks until the cut-off
BATTERY_TEMPERATURE_C = 25.0  # the equivalent-circuit models have no thermal state


class SimulationError(ValueError):
    """The plan cannot be flown: an impossible load, or no sample at all."""


@dataclass(frozen=True)
class TruthFlight:
    """The truth at the sensor's samples; pack level, currents discharge positive.

    `current_a[k]` is the mean current over `(t[k-1], t[k]]` (the first: the current at t = 0);
    `eod_s` is when the flight ended at the battery's end of discharge (NaN: it did not),
    `end_reason` why it ended ('cut-off': the loaded voltage reached `v_eod_v`; 'empty',
    'collapse' for a battery model; 'plan end', 'max duration'); `capacity_ah` is the capacity
    the SOC is counted against.
    """

    time_s: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    soc: FloatArray
    temperature_c: FloatArray
    eod_s: float
    v_eod_v: float
    capacity_ah: float
    plan_end_s: float
    end_reason: str = ''

    @property
    def delivered_ah(self) -> float:
        """Charge drawn over the flight, Ah."""
        dt = np.diff(self.time_s)
        return float(np.sum(dt * self.current_a[1:]) / 3600.0)

    @property
    def delivered_wh(self) -> float:
        """Energy drawn over the flight (trapezoid of the sampled power), Wh."""
        power = self.voltage_v * self.current_a
        dt = np.diff(self.time_s)
        return float(np.sum(dt * 0.5 * (power[1:] + power[:-1])) / 3600.0)


def flown_legs(plan: FlightPlan, *, max_duration_s: float) -> list[FlightLeg]:
    """The legs the truth flies: the plan's, then the last one again in chunks (`repeat`) up
    to `max_duration_s`, or nothing more (`rest`); cut at `max_duration_s`."""
    legs: list[FlightLeg] = []
    t = 0.0
    for leg in plan.legs:
        if t >= max_duration_s:
            return legs
        legs.append(FlightLeg(min(leg.duration_s, max_duration_s - t), leg.kind, leg.value,
                              name=leg.name))
        t += legs[-1].duration_s
    if plan.after_last_leg == 'repeat':
        last = plan.legs[-1]
        while t < max_duration_s - 1e-9:
            chunk = min(REPEAT_CHUNK_S, max_duration_s - t)
            legs.append(FlightLeg(chunk, last.kind, last.value, name=f'{last.name} (repeated)'))
            t += chunk
    return legs


def substep_ends(start_s: float, end_s: float,
                 dt_s: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Grid times `k dt` inside `(start, end)` and `end` itself, and which of them are grid
    times (samples): the steps a leg is simulated in."""
    k0 = math.floor(start_s / dt_s + 1e-9) + 1
    k1 = math.ceil(end_s / dt_s - 1e-9) - 1
    inner = np.arange(k0, k1 + 1, dtype=float) * dt_s
    end_on_grid = abs(end_s / dt_s - round(end_s / dt_s)) < 1e-9
    times = np.append(inner, end_s)
    on_grid = np.append(np.ones(len(inner), dtype=bool), end_on_grid)
    return times, on_grid


def check_flight_inputs(rate_hz: float, initial_soc: float, max_duration_s: float) -> None:
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1000):
        msg = f'the sample rate must be in (0, 1000] Hz, got {rate_hz!r}'
        raise SimulationError(msg)
    if not (math.isfinite(initial_soc) and 0 < initial_soc <= 1):
        msg = f'the initial SOC must be in (0, 1], got {initial_soc!r}'
        raise SimulationError(msg)
    if not (math.isfinite(max_duration_s) and max_duration_s > 0):
        msg = f'the longest flight must be a positive number of seconds, got {max_duration_s!r}'
        raise SimulationError(msg)


def fly_battery(battery: Battery, plan: FlightPlan, *, initial_soc: float = 1.0,
                v_eod_v: float | None = None, rate_hz: float = 10.0,
                max_duration_s: float = 14400.0, after_eod_s: float = 0.0) -> TruthFlight:
    """Fly `plan` on the battery file's own model from a rested `initial_soc`.

    The end of discharge (`eod_s`, `end_reason`) is the first instant the loaded voltage is at
    or below the cut-off (`v_eod_v`, default the battery's: 'cut-off'), or, before that, the
    model's SOC reaching 0 ('empty': its OCV is clamped there, so its voltage means nothing
    below) or the model no longer delivering a power leg ('collapse'). A crossing of the
    cut-off is flown on for `after_eod_s` (stopping earlier if the model empties or collapses),
    so that a noisy measured voltage crosses it too; the crossing instant is a sample. Without
    an EOD the flight ends at the end of a `rest` plan ('plan end') or at `max_duration_s`.
    """
    check_flight_inputs(rate_hz, initial_soc, max_duration_s)
    check_after_eod(after_eod_s)
    v_eod = battery.v_eod_v if v_eod_v is None else float(v_eod_v)
    model = battery.model
    x = model.initial_state(initial_soc)
    i0 = _first_current(battery, x, plan.legs[0], initial_soc, v_eod)
    samples = [np.array([0.0]), np.array([float(model.voltage(x, i0))]),
               np.array([initial_soc]), np.array([0.0])]
    state = _LegState(x=x, start_s=0.0, charge_ah=0.0)
    for leg in flown_legs(plan, max_duration_s=max_duration_s):
        leg_samples, state = _fly_leg(model, state, leg, 1.0 / rate_hz, v_eod, after_eod_s)
        samples = [np.concatenate([a, b]) for a, b in zip(samples, leg_samples)]
        if state.stopped:
            break
    reason = state.reason or ('plan end' if state.start_s < max_duration_s - 1e-9
                              else 'max duration')
    t, v, soc, q_ah = samples
    current = np.concatenate([[i0], np.diff(q_ah) * 3600.0 / np.diff(t)])
    return TruthFlight(time_s=t, voltage_v=v, current_a=current, soc=soc,
                       temperature_c=np.full(len(t), BATTERY_TEMPERATURE_C), eod_s=state.eod_s,
                       v_eod_v=v_eod, capacity_ah=battery.capacity_ah,
                       plan_end_s=plan.duration_s, end_reason=reason)


def check_after_eod(after_eod_s: float) -> None:
    """Refuse a negative or infinite time to fly on after the cut-off."""
    if not (math.isfinite(after_eod_s) and after_eod_s >= 0):
        msg = f'the time flown after the cut-off must be a number >= 0 s, got {after_eod_s!r}'
        raise SimulationError(msg)


@dataclass(frozen=True)
class _LegState:
    """Where a flight is between legs: state, time, charge drawn, EOD and why it stopped."""

    x: FloatArray
    start_s: float
    charge_ah: float
    eod_s: float = math.nan
    reason: str = ''
    stopped: bool = False


def _first_current(battery: Battery, x: FloatArray, leg: FlightLeg, soc: float,
                   v_eod: float) -> float:
    """The current at t = 0; refuses a load the battery cannot start with."""
    i0 = _leg_current(battery, x, leg)
    if not math.isfinite(i0):
        msg = (f'leg {leg.name!r}: the battery cannot deliver {leg.value:g} W at SOC {soc:g} '
               '(the voltage collapses)')
        raise SimulationError(msg)
    v0 = float(battery.model.voltage(x, i0))
    if v0 <= v_eod:
        msg = (f'leg {leg.name!r}: the loaded voltage {v0:.3f} V is at the cut-off {v_eod:g} V '
               'at t = 0 (too heavy a load or too low an initial SOC)')
        raise SimulationError(msg)
    return i0


def _fly_leg(model: BatteryModel, state: _LegState, leg: FlightLeg, dt_s: float,
             v_eod_v: float, after_eod_s: float) -> tuple[list[FloatArray], _LegState]:
    """One leg in steps that end on the sample grid and at the leg's end.

    Returns the samples `[t, v, soc, cumulative charge]` and the flight's state after it.
    """
    start_s = state.start_s
    ends, on_grid = substep_ends(start_s, start_s + leg.duration_s, dt_s)
    on_grid = on_grid.copy()
    steps = np.diff(np.concatenate([[start_s], ends]))
    load = np.full(len(steps), leg.value)
    result = (simulate(model, state.x, steps, power_w=load) if leg.is_power
              else simulate(model, state.x, steps, current_a=load))
    current = result.current_a
    collapse = ~np.isfinite(current)
    with np.errstate(invalid='ignore'):
        v_end = model.voltage(result.states[1:], current)
        soc_end = model.soc(result.states[1:])
        crossed = v_end <= v_eod_v
    eod, reason = state.eod_s, state.reason
    hard = collapse | (soc_end <= 0.0)
    if math.isnan(eod) and (crossed | hard).any():
        k = int(np.argmax(crossed | hard))
        reason = 'cut-off' if crossed[k] else 'collapse' if collapse[k] else 'empty'
        eod = float(ends[k] - steps[k]) if collapse[k] else float(ends[k])
        on_grid[k] = True                   # the EOD instant is a sample
    deadline = eod + after_eod_s if reason == 'cut-off' else eod
    stops = hard | (ends >= deadline - 1e-9)
    n, stopped = len(steps), bool(stops.any())
    if stopped:
        k = int(np.argmax(stops))
        n = k if collapse[k] else k + 1
        if n:
            on_grid[n - 1] = True           # the end of the flight is the last sample
    q_ah = state.charge_ah + np.cumsum(current[:n] * steps[:n]) / 3600.0
    keep = np.flatnonzero(on_grid[:n])
    samples = [ends[keep], v_end[keep], soc_end[keep], q_ah[keep]]
    return samples, _LegState(x=result.states[n], start_s=start_s + leg.duration_s,
                              charge_ah=float(q_ah[-1]) if n else state.charge_ah,
                              eod_s=eod, reason=reason, stopped=stopped)


def _leg_current(battery: Battery, x: FloatArray, leg: FlightLeg) -> float:
    if not leg.is_power:
        return float(leg.value)
    return float(current_for_power(battery.model, x, leg.value))


def measure(truth: TruthFlight, *, voltage_noise_std_v: float = 0.0,
            current_noise_std_a: float = 0.0, current_bias_a: float = 0.0,
            seed: int = 0) -> SimulatedRecording:
    """The sensor's view of `truth`: Gaussian voltage and current noise (seeded) and a constant
    current bias (discharge positive: a positive bias reads more discharge than flows)."""
    for label, value in (('voltage noise std', voltage_noise_std_v),
                         ('current noise std', current_noise_std_a)):
        if not (math.isfinite(value) and value >= 0):
            msg = f'the {label} must be a number >= 0, got {value!r}'
            raise SimulationError(msg)
    if not math.isfinite(current_bias_a):
        msg = f'the current bias must be a finite number, got {current_bias_a!r}'
        raise SimulationError(msg)
    rng = np.random.default_rng(seed)
    n = len(truth.time_s)
    voltage = truth.voltage_v + rng.normal(0.0, 1.0, n) * voltage_noise_std_v
    current = truth.current_a + current_bias_a + rng.normal(0.0, 1.0, n) * current_noise_std_a
    return SimulatedRecording(time_s=truth.time_s, voltage_v=voltage, current_a=current,
                              voltage_true_v=truth.voltage_v, current_true_a=truth.current_a,
                              soc_true=truth.soc, temperature_c=truth.temperature_c,
                              capacity_ah=truth.capacity_ah)
