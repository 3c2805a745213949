"""PyBaMM cells as simulated truths: a DFN with a lumped thermal model, IDAKLU.

`pybamm_cell(set_name)` builds the cell (PyBaMM is imported only then: it is an optional,
heavy dependency); `run_experiment` runs an experiment from a given SOC and returns it as a
`Recording`; `hppc_steps`, `drone_steps`, `slow_steps` are the test protocols of
bench/validate_identify.py; `fly_pybamm` flies a flight plan on a pack of identical cells.

Choices:
- Every discharge step is "for N s or until the cut-off", and the data are cut at the first
  crossing: a voltage limit only ends the step it is on.
- The heat transfer coefficient of the lumped thermal model is set on purpose
  (`DEFAULT_HEAT_TRANSFER_W_M2K`, forced air on a flying drone's pack), never the set's own.
- Pack scaling: `series` x `parallel` identical cells, pack voltage = series x cell voltage,
  pack current = parallel x cell current; a power leg gives each cell pack power /
  (series x parallel), a current leg pack current / parallel.
- True SOC: `soc = soc0 - Q_discharged / Q_max`, with `Q_max` the cell's equilibrium capacity,
  the charge between the stoichiometries at which the open-circuit voltage is at the set's upper
  and lower voltage limits (`(x_100 - x_0) Q_n`, PyBaMM's electrode state of health). It is the
  capacity at a vanishing rate, independent of the load, and the one PyBaMM's own `initial_soc`
  is defined on, so the truth at t = 0 is `soc0` exactly. At drone rates the cell reaches the
  cut-off with a SOC above 0: the charge it cannot deliver at that rate. (Ecker2015 with h = 25
  W/m2K: Q_max 0.1710 Ah; delivered from full to 2.5 V at C/25 0.1710 Ah, 1C 0.1701, 3C
  0.1679.)
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan
from bhm_nodes.recordings.recording import Recording
from bhm_nodes.sim.mission import (
    SimulationError, TruthFlight, check_after_eod, check_flight_inputs, flown_legs)

FloatArray = NDArray[np.float64]

DEFAULT_SET = 'Ecker2015'
DEFAULT_HEAT_TRANSFER_W_M2K = 25.0   # forced air on a flying drone's pack
MAX_C_RATE = 20.0                    # a leg asking more of a cell is refused, not simulated
_TEMPERATURE = 'X-averaged cell temperature [K]'
_KELVIN = 273.15


@dataclass(frozen=True)
class PybammCell:
    """A PyBaMM DFN cell with a lumped thermal model, ready to simulate.

    `capacity_ah` is the equilibrium capacity `Q_max` (see the module docstring),
    `nominal_capacity_ah` the set's nominal one (what C-rates are relative to).
    """

    set_name: str
    heat_transfer_w_m2k: float
    nominal_capacity_ah: float
    capacity_ah: float
    v_min_v: float
    v_max_v: float
    pybamm: Any = field(repr=False)
    model: Any = field(repr=False)
    params: Any = field(repr=False)


def _import_pybamm() -> Any:
    os.environ.setdefault('PYBAMM_DISABLE_TELEMETRY', 'true')
    try:
        import pybamm
    except ImportError as err:
        msg = f'PyBaMM is not installed ({err}); it is needed for a PyBaMM truth'
        raise SimulationError(msg) from err
    pybamm.set_logging_level('ERROR')   # skipped steps after the cut-off are expected
    return pybamm


def available_sets() -> list[str]:
    """Names of PyBaMM's parameter sets."""
    return sorted(_import_pybamm().parameter_sets.keys())


def pybamm_cell(set_name: str = DEFAULT_SET, *,
                heat_transfer_w_m2k: float = DEFAULT_HEAT_TRANSFER_W_M2K) -> PybammCell:
    """Build a DFN + lumped thermal cell from a PyBaMM parameter set."""
    pybamm = _import_pybamm()
    if set_name not in pybamm.parameter_sets.keys():
        msg = (f'unknown PyBaMM parameter set {set_name!r}; available: '
               f'{", ".join(available_sets())}')
        raise SimulationError(msg)
    if not (math.isfinite(heat_transfer_w_m2k) and heat_transfer_w_m2k > 0):
        msg = f'the heat transfer coefficient must be > 0 W/m2K, got {heat_transfer_w_m2k!r}'
        raise SimulationError(msg)
    params = pybamm.ParameterValues(set_name)
    params.update({'Total heat transfer coefficient [W.m-2.K-1]': heat_transfer_w_m2k})
    model = pybamm.lithium_ion.DFN(options={'thermal': 'lumped'})
    try:
        x0, x100, _, _ = pybamm.lithium_ion.get_min_max_stoichiometries(params,
                                                                          param=model.param)
        q_n = float(params.evaluate(model.param.n.Q_init))
    except Exception as err:  # PyBaMM raises many types for a set it cannot use
        msg = f'PyBaMM set {set_name!r}: no electrode state of health ({err})'
        raise SimulationError(msg) from err
    return PybammCell(set_name=set_name, heat_transfer_w_m2k=heat_transfer_w_m2k,
                      nominal_capacity_ah=float(params['Nominal cell capacity [A.h]']),
                      capacity_ah=float((x100 - x0) * q_n),
                      v_min_v=float(params['Lower voltage cut-off [V]']),
                      v_max_v=float(params['Upper voltage cut-off [V]']),
                      pybamm=pybamm, model=model, params=params)


def _solve(cell: PybammCell, experiment: Any, initial_soc: float,
           progress: Callable[[int, int], None] | None = None) -> Any:
    """Solve `experiment`; `progress(done, total)` after each of its steps."""
    sim = cell.pybamm.Simulation(cell.model, parameter_values=cell.params,
                                 experiment=experiment)
    callbacks = []
    if progress is not None:
        total, report = len(experiment.steps), progress

        class StepDone(cell.pybamm.callbacks.Callback):   # type: ignore[misc, name-defined]
            def __init__(self) -> None:
                super().__init__()
                self.done = 0

            def on_step_end(self, logs: Any) -> None:
                self.done += 1
                report(self.done, total)

        callbacks.append(StepDone())
    try:
        solution = sim.solve(initial_soc=initial_soc, callbacks=callbacks or None)
    except cell.pybamm.SolverError as err:
        msg = f'PyBaMM could not simulate the experiment: {" ".join(str(err).split())}'
        raise SimulationError(msg) from err
    if progress is not None:   # done: the last leg may have ended at the cut-off, unreported
        progress(total, total)
    return solution


def run_experiment(cell: PybammCell, steps: list[Any], *, initial_soc: float = 1.0) -> Recording:
    """Run an experiment (PyBaMM step strings or steps) from `initial_soc`; one cell."""
    sol = _solve(cell, cell.pybamm.Experiment(steps), initial_soc)
    t = np.asarray(sol['Time [s]'].entries, dtype=float)
    v = np.asarray(sol['Voltage [V]'].entries, dtype=float)
    i = np.asarray(sol['Current [A]'].entries, dtype=float)
    temp = np.asarray(sol[_TEMPERATURE].entries, dtype=float) - _KELVIN
    # Step boundaries repeat a time stamp: keep the first of each pair (the end of the step
    # that just ran). The product holds `i[k]` over (t[k-1], t[k]], so the current of a step
    # must sit on the samples after its start, not on the last sample of the step before.
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    return Recording(time_s=t[keep], voltage_v=v[keep], current_a=i[keep],
                     temperature_c=temp[keep], source=f'PyBaMM {cell.set_name}')


def hppc_steps(v_min: float, v_max: float) -> list[str]:
    """An HPPC test at 8 % steps down to the cut-off (as the LG HG2 tests run): at each level a
    10 s 3C discharge pulse and a 10 s 1C charge pulse with 40 s rests, then a 1C step and a
    1 h rest. Steps that are infeasible at the cut-off are skipped by PyBaMM."""
    cut = f'or until {v_min} V'
    steps = ['Rest for 1 hour (10 second period)']
    for _ in range(14):
        steps += [f'Discharge at 3C for 10 seconds {cut} (0.1 second period)',
                  'Rest for 40 seconds (0.5 second period)',
                  f'Charge at 1C for 10 seconds or until {v_max} V (0.1 second period)',
                  'Rest for 40 seconds (0.5 second period)',
                  f'Discharge at 1C for 278 seconds {cut} (2 second period)',
                  'Rest for 1 hour (10 second period)']
    return steps


def drone_steps(capacity_ah: float, v_min: float) -> list[str]:
    """A multirotor-like constant-power profile in C-rate-equivalent watts, to the cut-off."""
    p1c = 3.7 * capacity_ah  # W at about 1C
    cut = f'or until {v_min} V'
    legs = [(3.0, 30), (2.2, 120), (2.6, 60), (1.8, 120), (3.2, 20), (2.0, 90)]
    steps = []
    for _ in range(12):
        steps += [f'Discharge at {rate * p1c:.4f} W for {duration} seconds {cut} '
                  '(1 second period)' for rate, duration in legs]
    return steps


def slow_steps(v_min: float) -> list[str]:
    """A C/25 discharge to the cut-off between two rests (a pseudo-OCV test)."""
    return ['Rest for 10 minutes (60 second period)',
            f'Discharge at C/25 for 40 hours or until {v_min} V (120 second period)',
            'Rest for 10 minutes (60 second period)']


def delivered_ah(cell: PybammCell, c_rate: float) -> float:
    """Charge delivered from full to the cut-off at a constant `c_rate` (of the nominal), Ah."""
    rec = run_experiment(cell, [f'Discharge at {c_rate}C for {1.2 / c_rate:.4f} hours or until '
                                f'{cell.v_min_v} V (10 second period)'])
    return float(np.sum(np.diff(rec.time_s) * rec.current_a[1:]) / 3600.0)


# --- Flying a plan -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Pack:
    """`series` x `parallel` identical cells and the pack's cut-off voltage."""

    series: int
    parallel: int
    v_eod_v: float

    def __post_init__(self) -> None:
        if not (self.series >= 1 and self.parallel >= 1):
            msg = f'a pack needs series and parallel >= 1, got {self.series} x {self.parallel}'
            raise SimulationError(msg)

    @property
    def cells(self) -> int:
        """Number of cells."""
        return self.series * self.parallel


def _cell_step(cell: PybammCell, leg: FlightLeg, pack: Pack, period_s: float,
               v_cut_v: float) -> Any:
    """One experiment step: the leg's load on one cell, for its duration or until the cut-off."""
    step = cell.pybamm.step
    value = leg.value / pack.cells if leg.is_power else leg.value / pack.parallel
    if value <= 0.0:
        return step.rest(duration=leg.duration_s, period=period_s)
    c_rate = (value / cell.v_min_v if leg.is_power else value) / cell.nominal_capacity_ah
    if c_rate > MAX_C_RATE:
        unit = 'W' if leg.is_power else 'A'
        msg = (f'leg {leg.name!r} asks {value:.4g} {unit} of each cell, up to {c_rate:.0f}C of '
               f'its {cell.nominal_capacity_ah:.4g} Ah (more than {MAX_C_RATE:g}C): put more '
               f'cells in parallel (--parallel, now {pack.parallel})')
        raise SimulationError(msg)
    make = step.power if leg.is_power else step.current
    return make(value, duration=leg.duration_s, termination=f'{v_cut_v:.6g} V',
                period=period_s)


def cell_cut_off(cell: PybammCell, pack: Pack) -> float:
    """The cut-off per cell; refused below the set's own lower limit (outside its data)."""
    v_cut = pack.v_eod_v / pack.series
    if v_cut < cell.v_min_v - 0.005:
        msg = (f'the cut-off {pack.v_eod_v:g} V is {v_cut:.4g} V per cell, below the lower '
               f'voltage limit of PyBaMM set {cell.set_name!r} ({cell.v_min_v:g} V)')
        raise SimulationError(msg)
    if v_cut >= cell.v_max_v:
        msg = (f'the cut-off {pack.v_eod_v:g} V is {v_cut:.4g} V per cell, at or above the '
               f'upper voltage limit of PyBaMM set {cell.set_name!r} ({cell.v_max_v:g} V)')
        raise SimulationError(msg)
    return max(v_cut, cell.v_min_v)


@dataclass
class _Dense:
    """One step of the solution: its times, voltage, current, discharged charge, temperature."""

    t: FloatArray
    v: FloatArray
    i_a: FloatArray
    q_ah: FloatArray
    temp_c: FloatArray


def _dense_step(step: Any) -> _Dense:
    return _Dense(t=np.asarray(step['Time [s]'].entries, dtype=float),
                  v=np.asarray(step['Voltage [V]'].entries, dtype=float),
                  i_a=np.asarray(step['Current [A]'].entries, dtype=float),
                  q_ah=np.asarray(step['Discharge capacity [A.h]'].entries, dtype=float),
                  temp_c=np.asarray(step[_TEMPERATURE].entries, dtype=float) - _KELVIN)


def _until(d: _Dense, t_end_s: float) -> _Dense:
    """`d` up to `t_end_s`, with an interpolated last point there."""
    k = int(np.searchsorted(d.t, t_end_s, side='right'))
    cut = [arr[:k] for arr in (d.t, d.v, d.i_a, d.q_ah, d.temp_c)]
    if t_end_s - d.t[k - 1] > 1e-9:
        cut = [np.append(c, np.interp(t_end_s, d.t, arr))
               for c, arr in zip(cut, (d.t, d.v, d.i_a, d.q_ah, d.temp_c))]
    return _Dense(*cut)


def _crossing(d: _Dense, v_cut_v: float) -> float:
    """First time the voltage of a step is at the cut-off, interpolated between the output
    points around it (NaN if it stays above)."""
    below = np.flatnonzero(d.v <= v_cut_v * (1.0 + 1e-7))
    if not below.size:
        return math.nan
    k = int(below[0])
    if k == 0 or d.v[k - 1] == d.v[k]:
        return float(d.t[k])
    frac = (d.v[k - 1] - v_cut_v) / (d.v[k - 1] - d.v[k])
    return float(d.t[k - 1] + frac * (d.t[k] - d.t[k - 1]))


def _dense_steps(sol: Any, v_cut_v: float, after_eod_s: float) -> tuple[list[_Dense], float]:
    """The solution's steps, cut `after_eod_s` after the first voltage at or below the cut-off
    (whose time is returned, NaN if none reaches it)."""
    out: list[_Dense] = []
    eod = math.nan
    for step in (st for cycle in sol.cycles for st in cycle.steps):
        d = _dense_step(step)
        if math.isnan(eod):
            eod = _crossing(d, v_cut_v)
        if d.t[-1] >= eod + after_eod_s:
            out.append(_until(d, eod + after_eod_s))
            break
        out.append(d)
    return out, eod


def _sample(steps: list[_Dense], grid: FloatArray) -> tuple[FloatArray, ...]:
    """Voltage, discharged charge and temperature at `grid`, each time from the step that
    ends at or after it (a sample on a boundary belongs to the step that just ran)."""
    ends = np.array([d.t[-1] for d in steps])
    which = np.minimum(np.searchsorted(ends, grid - 1e-9, side='left'), len(steps) - 1)
    v, q, temp = (np.empty(len(grid)) for _ in range(3))
    for j in np.unique(which):
        mask = which == j
        d = steps[j]
        v[mask] = np.interp(grid[mask], d.t, d.v)
        q[mask] = np.interp(grid[mask], d.t, d.q_ah)
        temp[mask] = np.interp(grid[mask], d.t, d.temp_c)
    return v, q, temp


def fly_pybamm(cell: PybammCell, plan: FlightPlan, pack: Pack, *, initial_soc: float = 1.0,
               rate_hz: float = 10.0, max_duration_s: float = 14400.0,
               after_eod_s: float = 0.0,
               progress: Callable[[int, int], None] | None = None) -> TruthFlight:
    """Fly `plan` on a pack of PyBaMM cells from a rested `initial_soc` (see the module
    docstring); pack-level results on the sensor grid plus the EOD instant and the last one.
    `progress(legs flown, legs)` is called as PyBaMM ends each leg (the solve takes minutes).

    A crossing of the cut-off is flown on for `after_eod_s`, down to the set's own lower voltage
    limit at most (nothing is simulated below it).
    """
    check_flight_inputs(rate_hz, initial_soc, max_duration_s)
    check_after_eod(after_eod_s)
    v_cut = cell_cut_off(cell, pack)
    dt = 1.0 / rate_hz
    legs = flown_legs(plan, max_duration_s=max_duration_s)
    v_stop = v_cut if after_eod_s == 0.0 else cell.v_min_v
    steps = [(_cell_step(cell, leg, pack, dt, v_stop),) for leg in legs]
    experiment = cell.pybamm.Experiment(steps, termination=f'{v_stop:.6g} V')
    sol = _solve(cell, experiment, initial_soc, progress)
    dense, eod = _dense_steps(sol, v_cut, after_eod_s)
    end = dense[-1].t[-1]
    if not end > 0.0 or dense[0].v[0] <= v_cut:
        msg = (f'leg {plan.legs[0].name!r}: the cell is at the cut-off {v_cut:.4g} V at t = 0 '
               '(too heavy a load for the pack, or too low an initial SOC)')
        raise SimulationError(msg)
    grid = np.arange(0, int(math.floor(end / dt + 1e-9)) + 1) * dt
    extra = [x for x in (eod, end) if math.isfinite(x)]
    grid = np.unique(np.round(np.concatenate([grid, extra]), 9))
    v, q_ah, temp = _sample(dense, grid)
    q_ah = q_ah - q_ah[0]
    current = np.empty(len(grid))
    current[0] = dense[0].i_a[0]
    current[1:] = np.diff(q_ah) * 3600.0 / np.diff(grid)
    flown = sum(leg.duration_s for leg in legs)
    return TruthFlight(time_s=grid, voltage_v=pack.series * v,
                       current_a=pack.parallel * current,
                       soc=initial_soc - q_ah / cell.capacity_ah, temperature_c=temp,
                       eod_s=eod, v_eod_v=pack.series * v_cut,
                       capacity_ah=pack.parallel * cell.capacity_ah,
                       plan_end_s=plan.duration_s,
                       end_reason=_end_reason(eod, end, flown, plan, max_duration_s, sol))


def _end_reason(eod: float, end_s: float, flown_s: float, plan: FlightPlan,
                max_duration_s: float, sol: Any) -> str:
    if math.isfinite(eod):
        return 'cut-off'
    if end_s < flown_s - 1e-6:
        return f'PyBaMM stopped early ({sol.termination})'
    rested = plan.after_last_leg == 'rest' and plan.duration_s <= max_duration_s
    return 'plan end' if rested else 'max duration'
