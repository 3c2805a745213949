"""Equivalent-circuit battery models on one vectorized interface (SPEC section 2).

Three models share the `BatteryModel` interface:

- `TheveninModel`: 1RC (paper 000 eq 4, SPEC 2.1), constant or SOC-tabulated parameters.
- `Rc2Model`: dual polarization 2RC (paper 001 eq 2.1, SPEC 2.2), SOC-tabulated parameters.
- `NasaCircuitModel`: the Edge-540T 3-capacitor circuit (paper 002 Table 1, SPEC 2.3, with the
  corrected dynamics of SPEC 2.3, not the garbled eq 6 of the paper).

Shapes: a state is an array `x` of shape `(..., n_states)`; rows are samples (sigma points,
Monte-Carlo samples, load scenarios), so one call advances all of them. Currents, powers and time
steps are arrays broadcastable to `x.shape[:-1]`. Jacobians have shape `(..., n, n)` (state) and
`(..., n)` (output). Current is positive when discharging (SPEC section 1).

Every RC branch is advanced by its exact zero-order-hold solution with the branch coefficients
frozen over the step, so the step stays accurate at the 1 s sample times of a drone log even when
a time constant is only a few seconds (Edge-540T: `Rs*Cs` and `Rcp*Ccp` about 2.5 s).
`simulate` runs a current or power profile through any of the models.

The filters advance one state per step, where numpy's cost per call (microseconds) dwarfs the
arithmetic on two or three numbers. So each model also offers the `SingleStateModel` methods,
which evaluate one state on plain floats and compute what a step and its Jacobian (or the
voltage and its Jacobian) share once, with the same operations as the array methods, hence the
same values. The `FloatStateModel` methods go one step further for the EKF: the state, the
Jacobians and the SOC clamp as tuples of floats, with no array at all (the `SingleStateModel`
methods wrap them in arrays). The array methods skip work that does not change their results:
derivatives the caller does not need, the decay `exp(-dt/tau)` of a constant time constant over
a repeated time step, and numpy's wrappers around its element-wise functions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
import math
from typing import Any, Callable, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.core.ocv import OcvCurve, PolynomialOcv, TableOcv, interp_at, segment_slope_at

FloatArray = NDArray[np.float64]

SECONDS_PER_HOUR = 3600.0


class BatteryModel(Protocol):
    """What every battery model offers the estimators and the prognoser."""

    @property
    def name(self) -> str:
        """Short name of the model (as in the battery file's `model.type`)."""

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the state components, with units."""

    @property
    def capacity_ah(self) -> float:
        """Charge drawn from SOC 1 to SOC 0, Ah."""

    @property
    def n_states(self) -> int:
        """Length of the state vector."""

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state (no polarization) at `soc`, shape `soc.shape + (n,)`."""

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance the states by `dt_s` under a current held constant over the step."""

    def voltage(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return the terminal voltage at state `x` and current `current_a`."""

    def source_and_resistance(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return `(e, r)` such that the terminal voltage is `e - r * i` at state `x`."""

    def soc(self, x: FloatArray) -> FloatArray:
        """Return the SOC of each state."""

    def soc_gradient(self, x: FloatArray) -> FloatArray:
        """Return d soc / d x, shape `(..., n)` (SOC need not be a state of its own)."""

    def clamp(self, x: FloatArray) -> FloatArray:
        """Return `x` with its SOC clamped to [0, 1] (the other states unchanged)."""

    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Return d step / d x, shape `(..., n, n)`."""

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return d voltage / d x, shape `(..., n)`."""


class SteppingModel(BatteryModel, Protocol):
    """A `BatteryModel` that also advances many states and observes the result in one call.

    The simulators' hot path (`bhm_nodes.core.prediction`): one step of all rows followed by
    `source_and_resistance` and `soc` of the new states, with the same values, computing what
    they share once. Optional: the simulators fall back to the three calls without it.
    """

    def step_and_observe(self, x: FloatArray, current_a: FloatArray, dt_s: float, *,
                         source_v: FloatArray | None = None, soc: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray | float, FloatArray]:
        """Return `(x', e', r', soc')`: `step(x, i, dt)`, `source_and_resistance(x')`, `soc(x')`.

        `x` is a validated float array `(m, n)`, `current_a` `(m,)`, `dt_s` a float. `source_v`
        and `soc`, when given, must be `source_and_resistance(x)[0]` and `soc(x)` (the last
        call's `e'` and `soc'`): a model whose step needs them reuses them. `r'` may be a
        float where it is the same for every row.
        """


class RunningModel(BatteryModel, Protocol):
    """A `BatteryModel` that runs many steps of all rows in one call (optional, like the next).

    For the simulators' runs of fixed steps inside a current leg (`bhm_nodes.core.prediction`);
    without it they call `step_and_observe` in a loop.
    """

    def simulate_steps(self, x: FloatArray, current_a: FloatArray, dt_s: float, n_steps: int,
                       *, source_v: FloatArray | None = None, soc: FloatArray | None = None
                       ) -> tuple[FloatArray, FloatArray, FloatArray | float, FloatArray]:
        """`step_and_observe` `n_steps` times under the same current: `(x_n, e, r, soc)`.

        `x_n` is the last state; `e`, `soc` (and `r`, unless it is one float for all) have
        shape `(n_steps, m)`: row `k` observes the state after step `k + 1`.
        """


class RowRunningModel(BatteryModel, Protocol):
    """A `BatteryModel` that runs one state on floats until a bound (optional).

    For the simulators' runs of few rows inside a current leg; without it they use the array
    runs (`RunningModel`, or `step_and_observe` in a loop).
    """

    def run_to_bound(self, x: list[float], current_a: float, dt_s: float, n_max: int, *,
                     v_eod_v: float, soc_floor: float, source_v: float, soc: float,
                     dv: float, ds: float) -> BoundRun:
        """Step one state (floats) under a constant current until a bound, at most `n_max` steps.

        The run stops after the first step whose terminal voltage at `current_a` is
        `<= v_eod_v` or whose SOC is `<= soc_floor`. `source_v`, `soc` are those of `x`, and
        `dv`, `ds` its margins (as `BoundRun`).
        """


class BoundRun(NamedTuple):
    """What `run_to_bound` returns: the steps taken and the margins of the last two states.

    `dv_*` are `voltage - v_eod_v` at the run's current and `ds_*` are `soc - soc_floor`, of
    the state before the last step (`*_prev`; the given margins for a run of one step) and after
    it (`*_last`). `source_v` and `soc` are those of the last state.
    """

    n_steps: int
    x: tuple[float, ...]
    source_v: float
    soc: float
    dv_prev: float
    dv_last: float
    ds_prev: float
    ds_last: float


class SingleStateModel(BatteryModel, Protocol):
    """A `BatteryModel` that also evaluates one state on plain floats, for the filters.

    Each method returns what the `BatteryModel` methods named in its docstring return for a
    state of shape `(n,)` with a scalar current and time step, with the same values; the fused
    pairs compute what they share once. `x` must be a float array of shape `(n,)` and the
    current and step Python floats: this is the filters' hot path, and it validates nothing.
    """

    def predict_one(self, x: FloatArray, current_a: float,
                    dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Return `(step(x, i, dt), state_jacobian(x, i, dt))`."""

    def measure_one(self, x: FloatArray, current_a: float) -> tuple[float, FloatArray]:
        """Return `(float(voltage(x, i)), output_jacobian(x, i))`."""

    def voltage_one(self, x: FloatArray, current_a: float) -> float:
        """Return `float(voltage(x, i))`."""


class FloatStateModel(BatteryModel, Protocol):
    """A `BatteryModel` that evaluates one state held as a tuple of floats, for the float EKF.

    The same quantities as the `BatteryModel` methods named in each docstring for a state of
    shape `(n,)` with a scalar current and time step, with the same values, as floats: a state
    or a Jacobian row is a tuple of `n` floats, a state Jacobian a tuple of `n` rows. The
    arguments are not validated (the filter's hot path): `state` is a tuple (or list) of `n`
    floats, the current and time step Python floats.
    """

    def predict_floats(self, state: tuple[float, ...], current_a: float, dt_s: float
                       ) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
        """Return `(step(x, i, dt), state_jacobian(x, i, dt))`, the Jacobian by rows."""

    def measure_floats(self, state: tuple[float, ...],
                       current_a: float) -> tuple[float, tuple[float, ...]]:
        """Return `(voltage(x, i), output_jacobian(x, i))`."""

    def voltage_floats(self, state: tuple[float, ...], current_a: float) -> float:
        """Return `voltage(x, i)`."""

    def soc_floats(self, state: tuple[float, ...]) -> float:
        """Return `soc(x)`."""

    def soc_gradient_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """Return `soc_gradient(x)`."""

    def clamp_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """Return `clamp(x)` (the state itself when nothing is clamped)."""


FLOAT_STATE_METHODS = ('predict_floats', 'measure_floats', 'voltage_floats', 'soc_floats',
                       'soc_gradient_floats', 'clamp_floats')


def has_methods(obj: object, names: tuple[str, ...]) -> bool:
    """Whether `obj` has a callable attribute of each of `names` (a protocol's methods)."""
    return all(callable(getattr(obj, name, None)) for name in names)


def has_float_state(model: object) -> bool:
    """Whether `model` offers the `FloatStateModel` methods."""
    return has_methods(model, FLOAT_STATE_METHODS)


class _OneFromFloats:
    """`SingleStateModel` from the `FloatStateModel` methods: the same values, in arrays."""

    def predict_one(self, x: FloatArray, current_a: float,
                    dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Return `(step(x, i, dt), state_jacobian(x, i, dt))` for one state (on floats)."""
        state, jac = self.predict_floats(x.tolist(), current_a, dt_s)  # type: ignore[attr-defined]
        return np.array(state), np.array(jac)

    def measure_one(self, x: FloatArray, current_a: float) -> tuple[float, FloatArray]:
        """Return `(float(voltage(x, i)), output_jacobian(x, i))` for one state (on floats)."""
        v, h = self.measure_floats(x.tolist(), current_a)  # type: ignore[attr-defined]
        return v, np.array(h)

    def voltage_one(self, x: FloatArray, current_a: float) -> float:
        """Return `float(voltage(x, i))` for one state (on floats)."""
        return self.voltage_floats(x.tolist(), current_a)  # type: ignore[attr-defined,no-any-return]


# --- SOC lookup tables ---------------------------------------------------------------------------

def _as_tuple(value: float | tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """Return a parameter given as a number or a sequence of numbers as a tuple of floats."""
    if isinstance(value, (tuple, list)):
        return tuple(float(v) for v in value)
    return (float(value),)


def _check_breakpoints(label: str, breakpoints: tuple[float, ...]) -> FloatArray:
    bp = np.asarray(breakpoints, dtype=float)
    if bp.ndim != 1:
        msg = f'{label} must be a flat sequence of SOC values, got shape {bp.shape}'
        raise ValueError(msg)
    if not np.all(np.isfinite(bp)) or np.any(bp < 0.0) or np.any(bp > 1.0):
        msg = f'{label} must be SOC fractions in [0, 1], got {breakpoints}'
        raise ValueError(msg)
    if np.any(np.diff(bp) <= 0):
        msg = f'{label} must increase strictly, got {breakpoints}'
        raise ValueError(msg)
    return bp


def _check_table(label: str, values: tuple[float, ...], n_breakpoints: int) -> FloatArray:
    """Validate one parameter table: one value (a constant) or one per breakpoint, all > 0."""
    arr = np.asarray(values, dtype=float)
    expected = ('1 value (a constant: fewer than 2 SOC breakpoints)' if n_breakpoints <= 1 else
                f'1 value or {n_breakpoints} (one per SOC breakpoint)')
    if arr.ndim != 1 or arr.size not in (1, max(n_breakpoints, 1)):
        msg = f'{label} needs {expected}, got {arr.size}: {values}'
        raise ValueError(msg)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        msg = f'{label} must be positive finite numbers, got {values}'
        raise ValueError(msg)
    return arr


@dataclass(frozen=True, eq=False)
class _SocTable:
    """A parameter as a function of SOC: linear interpolation, clamped at the ends.

    `value` and `slope` return arrays shaped as the SOC; `value_b` and `slope_b` return a
    float for a constant (which broadcasts as the array would, without building it), and
    `value_at` and `slope_at` evaluate one SOC on floats.
    """

    breakpoints: FloatArray
    values: FloatArray
    is_constant: bool = field(init=False)
    _slopes: FloatArray = field(init=False, repr=False)
    _const: float = field(init=False, repr=False)
    _knots: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] = field(
        init=False, repr=False)

    def __post_init__(self) -> None:
        constant = self.values.size == 1
        slopes = np.zeros(0) if constant else np.diff(self.values) / np.diff(self.breakpoints)
        object.__setattr__(self, 'is_constant', constant)
        object.__setattr__(self, '_slopes', slopes)
        object.__setattr__(self, '_const', float(self.values[0]))
        object.__setattr__(self, '_knots', (tuple(self.breakpoints.tolist()),
                                            tuple(self.values.tolist()), tuple(slopes.tolist())))

    def value(self, soc: FloatArray) -> FloatArray:
        if self.is_constant:
            return np.full(np.shape(soc), self._const)
        return np.asarray(np.interp(soc, self.breakpoints, self.values), dtype=float)

    def slope(self, soc: FloatArray) -> FloatArray:
        """d value / d soc: the slope of the segment holding each SOC, zero where clamped."""
        if self.is_constant:
            return np.zeros(np.shape(soc))
        knots = self.breakpoints
        slopes = self._slopes
        idx = np.clip(np.searchsorted(knots, soc, side='right') - 1, 0, slopes.size - 1)
        inside = (soc >= knots[0]) & (soc <= knots[-1])
        return np.where(inside, slopes[idx], 0.0)

    def value_b(self, soc: FloatArray) -> FloatArray | float:
        """`value(soc)`, as a float for a constant."""
        return self._const if self.is_constant else self.value(soc)

    def slope_b(self, soc: FloatArray) -> FloatArray | float:
        """`slope(soc)`, as 0.0 for a constant."""
        return 0.0 if self.is_constant else self.slope(soc)

    def value_at(self, soc: float) -> float:
        """`float(value(soc))` for one SOC."""
        if self.is_constant:
            return self._const
        return interp_at(soc, *self._knots)

    def slope_at(self, soc: float) -> float:
        """`float(slope(soc))` for one SOC."""
        if self.is_constant:
            return 0.0
        knots, _, slopes = self._knots
        return segment_slope_at(soc, knots, slopes)

    def fast_spec(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The table for `bhm_nodes.core._fast_tracker`: `(breakpoints, values, slopes)`,
        `((), (value,), ())` for a constant."""
        return ((), (self._const,), ()) if self.is_constant else self._knots


def _tables(breakpoints: tuple[float, ...] | None,
            **params: tuple[float, ...]) -> dict[str, _SocTable]:
    """Validate the breakpoints and every parameter table against them."""
    bp = (np.zeros(0) if breakpoints is None or len(breakpoints) == 0
          else _check_breakpoints('soc_breakpoints', breakpoints))
    return {label: _SocTable(bp, _check_table(label, values, bp.size))
            for label, values in params.items()}


def _check_efficiency(value: float) -> None:
    if not 0.5 <= value <= 1.0:
        msg = f'coulombic_efficiency must be in [0.5, 1], got {value!r}'
        raise ValueError(msg)


def _check_positive(**values: float) -> None:
    for label, value in values.items():
        if not (math.isfinite(value) and value > 0):
            msg = f'{label} must be a positive finite number, got {value!r}'
            raise ValueError(msg)


def _np_exp(v: float) -> float:
    """numpy's `exp` of a number, as a float (inf, not an error, on overflow)."""
    with np.errstate(over='ignore'):
        return float(np.exp(v))


@lru_cache(maxsize=64)
def _exp_decay(dt_s: float, tau_s: float) -> float:
    """`exp(-dt/tau)` of numbers, kept for the next step: time steps and constants repeat."""
    return float(np.exp(-dt_s / tau_s))   # numpy's exp, so the arrays' values


def _decay(dt: FloatArray, tau: FloatArray | float) -> FloatArray | float:
    """`exp(-dt/tau)`, from the cache when both are single numbers (a constant time constant)."""
    if type(tau) is float and dt.ndim == 0:
        return _exp_decay(float(dt), tau)
    return np.exp(-dt / tau)


def _clip01(s: FloatArray) -> FloatArray:
    """`np.clip(s, 0, 1)` (NaN stays NaN) without its Python-level wrapper."""
    return np.minimum(np.maximum(s, 0.0), 1.0)


def _rc_step(v: FloatArray, i: FloatArray, dt: FloatArray, r: FloatArray | float,
             c: FloatArray | float, dr: FloatArray | float,
             dc: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact zero-order-hold step of one RC branch, `dv/dt = -v/(r c) + i/c`.

    Returns `(v', a, dv'/ds)` with `a = exp(-dt/(r c)) = dv'/dv` and the derivative of `v'` with
    respect to the SOC at which `r` and `c` were evaluated (`dr`, `dc` are their SOC slopes).
    """
    tau = r * c
    a = _decay(dt, tau)
    v_next = a * v + r * (1.0 - a) * i
    da = a * dt / (tau * tau) * (dr * c + r * dc)
    dv_next = da * (v - r * i) + dr * (1.0 - a) * i
    return v_next, a, dv_next


def _rc_value(v: FloatArray, i: FloatArray, dt: FloatArray, r: FloatArray | float,
              c: FloatArray | float) -> FloatArray:
    """The `v'` of `_rc_step` alone."""
    a = _decay(dt, r * c)
    return a * v + r * (1.0 - a) * i


def _rc_step_one(v: float, i: float, dt: float, table_r: _SocTable, table_c: _SocTable,
                 s: float) -> tuple[float, float, float]:
    """`_rc_step` on floats, with `r` and `c` (and their slopes) from their tables at `s`."""
    r = table_r.value_at(s)
    c = table_c.value_at(s)
    dr = table_r.slope_at(s)
    dc = table_c.slope_at(s)
    tau = r * c
    a = (_exp_decay(dt, tau) if table_r.is_constant and table_c.is_constant
         else float(np.exp(-dt / tau)))
    v_next = a * v + r * (1.0 - a) * i
    da = a * dt / (tau * tau) * (dr * c + r * dc)
    dv_next = da * (v - r * i) + dr * (1.0 - a) * i
    return v_next, a, dv_next


def _rc_value_one(v: float, i: float, dt: float, table_r: _SocTable, table_c: _SocTable,
                  s: float) -> float:
    """`_rc_value` on floats, with `r` and `c` from their tables at `s`."""
    r = table_r.value_at(s)
    tau = r * table_c.value_at(s)
    a = (_exp_decay(dt, tau) if table_r.is_constant and table_c.is_constant
         else float(np.exp(-dt / tau)))
    return a * v + r * (1.0 - a) * i


# A step or voltage of up to this many states under one current and time step (a UKF's sigma
# points up to 4 states, a single state) is evaluated state by state on floats: a few
# microseconds per state against about a microsecond per numpy call of the array version.
_FEW_ROWS = 9


# `step_and_observe` of up to this many rows (each with its own current) runs row by row on
# floats: about 2-3 microseconds per row against 40 numpy calls for any number of rows.
_FEW_SIM_ROWS = 16


def _number(v: ArrayLike) -> bool:
    """Whether `v` is a single number: a Python or numpy scalar, or a 0-d array."""
    return isinstance(v, (float, int, np.number)) or (isinstance(v, np.ndarray) and v.ndim == 0)


def _few_rows(x: FloatArray) -> bool:
    """Whether `x` is one state or a few (see `_FEW_ROWS`)."""
    return x.ndim == 1 or (x.ndim == 2 and 0 < x.shape[0] <= _FEW_ROWS)


def _rows_step(f: Callable[..., tuple[float, ...]], x: FloatArray, i: ArrayLike,
               dt: ArrayLike) -> FloatArray:
    """`f(*state, i, dt)` for each state of `x` (shape `(n,)` or `(k, n)`), as an array."""
    ii, dd = float(i), float(dt)  # type: ignore[arg-type]
    if x.ndim == 1:
        return np.array(f(*x.tolist(), ii, dd))
    # One flat list: numpy converts it in half the time of a list of tuples.
    values: list[float] = []
    for row in x.tolist():
        values.extend(f(*row, ii, dd))
    return np.array(values).reshape(x.shape)


def _rows_voltage(f: Callable[..., float], x: FloatArray, i: ArrayLike) -> FloatArray:
    """`f(*state, i)` for each state of `x`; a numpy scalar for one state, as numpy gives."""
    ii = float(i)  # type: ignore[arg-type]
    if x.ndim == 1:
        return np.float64(f(*x.tolist(), ii))
    return np.array([f(*row, ii) for row in x.tolist()])


def _stack(*components: ArrayLike) -> FloatArray:
    """Stack components along a new last axis, broadcasting them (filled, not `np.stack`ed)."""
    shapes = [np.shape(c) for c in components]
    shape = max(shapes, key=len)
    if any(s != shape and s != () for s in shapes):
        shape = np.broadcast_shapes(*shapes)
    out = np.empty(shape + (len(components),))
    for k, c in enumerate(components):
        out[..., k] = c
    return out


def _scalar_ocv(ocv: OcvCurve) -> tuple[Callable[[float], float], Callable[[float], float]]:
    """`voltage_at`, `slope_at` of a `ScalarOcvCurve`; of another curve, through its arrays."""
    voltage_at = getattr(ocv, 'voltage_at', None)
    slope_at = getattr(ocv, 'slope_at', None)
    if voltage_at is None or slope_at is None:
        return (lambda s: float(ocv.voltage(s))), (lambda s: float(ocv.slope(s)))
    return voltage_at, slope_at


# The curves `_fast_tracker` evaluates as their `voltage_at` and `slope_at` do.
_FAST_OCVS = (PolynomialOcv, TableOcv)


def _check_state(x: ArrayLike, n: int) -> FloatArray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != n:
        msg = f'expected a state of shape (..., {n}), got shape {arr.shape}'
        raise ValueError(msg)
    return arr


class _SocFirstState(_OneFromFloats):
    """Shared by the models whose first state is the SOC and whose voltage is `e - r0(soc) * i`.

    A model supplies `n_states`, the table `_r0`, `_source` (`e` of a validated state array),
    `_voltage_floats` (the voltage of one state on floats) and `_SOC_GRADIENT` (`[1, 0, ...]` as
    a tuple of `n_states` floats).
    """

    _r0: _SocTable
    _SOC_GRADIENT: tuple[float, ...] = ()

    @property
    def n_states(self) -> int:
        raise NotImplementedError

    def _source(self, x: FloatArray) -> FloatArray:
        raise NotImplementedError

    def _voltage_floats(self, *state_and_current: float) -> float:
        raise NotImplementedError

    def source_and_resistance(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return `(e, r0(soc))`: the terminal voltage is `e - r0 * i`."""
        x = _check_state(x, self.n_states)
        return self._source(x), self._r0.value(x[..., 0])

    def voltage(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return the terminal voltage `e(x) - r0(soc) * i`."""
        x = _check_state(x, self.n_states)
        if _few_rows(x) and _number(current_a):
            return _rows_voltage(self._voltage_floats, x, current_a)
        return self._source(x) - self._r0.value_b(x[..., 0]) * np.asarray(current_a, dtype=float)

    def soc(self, x: FloatArray) -> FloatArray:
        """Return the SOC of each state (the first state)."""
        return np.asarray(x, dtype=float)[..., 0]

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        raise NotImplementedError

    def step_and_observe(self, x: FloatArray, current_a: FloatArray, dt_s: float, *,
                         source_v: FloatArray | None = None, soc: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray | float, FloatArray]:
        """`SteppingModel.step_and_observe`: the step does not need `source_v` or `soc`.

        A few rows go through the float kernels (`_step_floats`, and `_voltage_floats` at zero
        current for the source), which give the array methods' values.
        """
        if x.ndim == 2 and x.shape[0] <= _FEW_SIM_ROWS:
            step, volt, r0_at = self._step_floats, self._voltage_floats, self._r0.value_at
            states: list[float] = []
            sources, resistances = [], []
            dt = float(dt_s)
            for row, i in zip(x.tolist(), current_a.tolist()):
                nxt = step(*row, i, dt)
                states.extend(nxt)
                sources.append(volt(*nxt, 0.0))
                resistances.append(r0_at(nxt[0]))
            x_next = np.array(states).reshape(x.shape)
            return x_next, np.array(sources), np.array(resistances), x_next[:, 0]
        x_next = self.step(x, current_a, dt_s)
        s = x_next[..., 0]
        return x_next, self._source(x_next), self._r0.value_b(s), s

    def run_to_bound(self, x: list[float], current_a: float, dt_s: float, n_max: int, *,
                     v_eod_v: float, soc_floor: float, source_v: float, soc: float,
                     dv: float, ds: float) -> BoundRun:
        """`RowRunningModel.run_to_bound` with the float kernels (the array methods' values)."""
        step, volt = self._step_floats, self._voltage_floats
        state = tuple(x)
        dv_prev, ds_prev = dv, ds
        n = 0
        while n < n_max:
            dv_prev, ds_prev = dv, ds
            state = step(*state, current_a, dt_s)
            n += 1
            dv = volt(*state, current_a) - v_eod_v
            ds = state[0] - soc_floor
            if dv <= 0.0 or ds <= 0.0:
                break
        source = volt(*state, 0.0) if n else source_v
        return BoundRun(n, state, source, state[0] if n else soc, dv_prev, dv, ds_prev, ds)

    def soc_gradient(self, x: FloatArray) -> FloatArray:
        """Return d soc / d x = [1, 0, ...]."""
        grad = np.zeros(np.shape(x))
        grad[..., 0] = 1.0
        return grad

    def clamp(self, x: FloatArray) -> FloatArray:
        """Return `x` with the SOC clipped to [0, 1]."""
        out = np.array(x, dtype=float, copy=True)
        if out.ndim == 1:   # one state (the filters): `clamp_floats`, NaN left as np.clip does
            return np.array(self.clamp_floats(out.tolist()))
        out[..., 0] = _clip01(out[..., 0])
        return out

    # `FloatStateModel`: what does not depend on the model's circuit (the subclasses add
    # `predict_floats` and `measure_floats`).

    def voltage_floats(self, state: tuple[float, ...], current_a: float) -> float:
        """`FloatStateModel.voltage_floats`: `_voltage_floats` of the unpacked state."""
        return self._voltage_floats(*state, current_a)

    def soc_floats(self, state: tuple[float, ...]) -> float:
        """`FloatStateModel.soc_floats`: the first state."""
        return state[0]

    def soc_gradient_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """`FloatStateModel.soc_gradient_floats`: `(1, 0, ...)` whatever the state."""
        return self._SOC_GRADIENT

    def clamp_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """`FloatStateModel.clamp_floats`: the SOC clipped to [0, 1] as `clamp` does."""
        s = state[0]
        if s < 0.0:
            return (0.0, *state[1:])
        if s > 1.0:
            return (1.0, *state[1:])
        return state

    def _branch_tables(self) -> tuple[tuple[_SocTable, _SocTable], ...]:
        """The (r, c) tables of the RC branches, in the order of their states."""
        raise NotImplementedError

    def fast_spec(self) -> tuple[object, object, tuple[object, ...]] | None:
        """`(ocv, r0, branches)` for `bhm_nodes.core._fast_tracker`, or None when the model or
        its curve is not exactly one it computes (a subclass may change the arithmetic)."""
        if type(self) not in (TheveninModel, Rc2Model) or type(self.ocv) not in _FAST_OCVS:
            return None
        return (self.ocv.fast_spec(), self._r0.fast_spec(),   # type: ignore[attr-defined]
                tuple((r.fast_spec(), c.fast_spec()) for r, c in self._branch_tables()))


# --- Thevenin 1RC --------------------------------------------------------------------------------

@dataclass(frozen=True)
class TheveninModel(_SocFirstState):
    """Thevenin 1RC model (paper 000 eq 4) with exact zero-order-hold discretization.

    State `[soc, up_v]`: `v = OCV(soc) - r0*i - up`, `dup/dt = -up/(rp*cp) + i/cp`,
    `dsoc/dt = -eta*i/Q`. All parameters are at the level of the battery the model describes
    (pack values for a pack; see `bhm_nodes.core.battery` for the cell-to-pack scaling).

    `r0_ohm`, `rp_ohm` and `cp_f` are numbers, or tuples of values at the SOCs `soc_breakpoints`
    (linear interpolation, clamped at the ends; a 1-tuple is a constant). In a step the RC branch
    uses the parameters at the step's starting SOC.
    """

    ocv: OcvCurve
    r0_ohm: float | tuple[float, ...]
    rp_ohm: float | tuple[float, ...]
    cp_f: float | tuple[float, ...]
    capacity_ah: float
    coulombic_efficiency: float = 1.0
    name: str = 'thevenin'
    state_names: tuple[str, ...] = ('soc', 'up_v')
    soc_breakpoints: tuple[float, ...] | None = None
    _SOC_GRADIENT = (1.0, 0.0)   # no annotation: a class constant, not a dataclass field
    _r0: _SocTable = field(init=False, repr=False, compare=False)
    _rp: _SocTable = field(init=False, repr=False, compare=False)
    _cp: _SocTable = field(init=False, repr=False, compare=False)
    _ocv_at: Callable[[float], float] = field(init=False, repr=False, compare=False)
    _ocv_slope_at: Callable[[float], float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('r0_ohm', 'rp_ohm', 'cp_f'):
            value = getattr(self, label)
            if isinstance(value, list):  # keep the dataclass hashable
                object.__setattr__(self, label, tuple(value))
        if isinstance(self.soc_breakpoints, list):
            object.__setattr__(self, 'soc_breakpoints', tuple(self.soc_breakpoints))
        _check_positive(capacity_ah=self.capacity_ah)
        _check_efficiency(self.coulombic_efficiency)
        tables = _tables(self.soc_breakpoints, r0_ohm=_as_tuple(self.r0_ohm),
                         rp_ohm=_as_tuple(self.rp_ohm), cp_f=_as_tuple(self.cp_f))
        object.__setattr__(self, '_r0', tables['r0_ohm'])
        object.__setattr__(self, '_rp', tables['rp_ohm'])
        object.__setattr__(self, '_cp', tables['cp_f'])
        ocv_at, ocv_slope_at = _scalar_ocv(self.ocv)
        object.__setattr__(self, '_ocv_at', ocv_at)
        object.__setattr__(self, '_ocv_slope_at', ocv_slope_at)

    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return 2

    @property
    def tau_s(self) -> float:
        """Time constant of the RC branch, s (constant parameters only)."""
        if not (self._rp.is_constant and self._cp.is_constant):
            msg = 'tau_s depends on SOC for tabulated rp_ohm/cp_f; use time_constant_s(soc)'
            raise ValueError(msg)
        return float(self._rp.values[0] * self._cp.values[0])

    def time_constant_s(self, soc: ArrayLike) -> FloatArray:
        """Time constant `rp*cp` of the RC branch at `soc`, s."""
        s = np.asarray(soc, dtype=float)
        return self._rp.value(s) * self._cp.value(s)

    def resistance_ohm(self, soc: ArrayLike) -> FloatArray:
        """Ohmic resistance `r0` at `soc`."""
        return self._r0.value(np.asarray(soc, dtype=float))

    @property
    def capacity_c(self) -> float:
        """Capacity in coulombs."""
        return self.capacity_ah * SECONDS_PER_HOUR

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state at `soc`: `[soc, 0]`."""
        s = np.asarray(soc, dtype=float)
        return np.stack([s, np.zeros_like(s)], axis=-1)

    def _branch(self, x: FloatArray, current_a: ArrayLike,
                dt_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        x = _check_state(x, 2)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        s = x[..., 0]
        rp, cp = self._rp, self._cp
        up, a, dup = _rc_step(x[..., 1], i, dt, rp.value_b(s), cp.value_b(s), rp.slope_b(s),
                              cp.slope_b(s))
        soc = s - self.coulombic_efficiency * i * dt / self.capacity_c
        return soc, up, a, dup

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance by `dt_s` with the current held constant (exact for constant parameters)."""
        x = _check_state(x, 2)
        if _few_rows(x) and _number(current_a) and _number(dt_s):
            return _rows_step(self._step_floats, x, current_a, dt_s)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        s = x[..., 0]
        up = _rc_value(x[..., 1], i, dt, self._rp.value_b(s), self._cp.value_b(s))
        return _stack(s - self.coulombic_efficiency * i * dt / self.capacity_c, up)

    def _step_floats(self, s: float, up: float, i: float, dt: float) -> tuple[float, float]:
        """`step` of one state on floats (the same operations)."""
        return (s - self.coulombic_efficiency * i * dt / self.capacity_c,
                _rc_value_one(up, i, dt, self._rp, self._cp, s))

    def _voltage_floats(self, s: float, up: float, i: float) -> float:
        """`voltage` of one state on floats (the same operations)."""
        return self._ocv_at(s) - up - self._r0.value_at(s) * i

    def _branch_tables(self) -> tuple[tuple[_SocTable, _SocTable], ...]:
        return ((self._rp, self._cp),)

    def _source(self, x: FloatArray) -> FloatArray:
        """`e = OCV(soc) - up` of a validated state (the voltage is `e - r0 * i`)."""
        return self.ocv.voltage(x[..., 0]) - x[..., 1]

    def predict_floats(self, state: tuple[float, ...], current_a: float, dt_s: float
                       ) -> tuple[tuple[float, float], tuple[tuple[float, float], ...]]:
        """`FloatStateModel.predict_floats`: the step and `[[1, 0], [dup'/dsoc, a]]`."""
        s, up = state
        up_next, a, dup = _rc_step_one(up, current_a, dt_s, self._rp, self._cp, s)
        soc = s - self.coulombic_efficiency * current_a * dt_s / self.capacity_c
        return (soc, up_next), ((1.0, 0.0), (dup, a))

    def measure_floats(self, state: tuple[float, ...],
                       current_a: float) -> tuple[float, tuple[float, float]]:
        """`FloatStateModel.measure_floats`: the voltage and `[dOCV/dsoc - i dr0/dsoc, -1]`."""
        s, up = state
        return (self._voltage_floats(s, up, current_a),
                (self._ocv_slope_at(s) - current_a * self._r0.slope_at(s), -1.0))


    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Return d step / d x = [[1, 0], [dup'/dsoc, exp(-dt/tau)]]."""
        soc, _, a, dup = self._branch(x, current_a, dt_s)
        a, dup = np.broadcast_arrays(a, dup, soc)[:2]
        jac = np.zeros(a.shape + (2, 2))
        jac[..., 0, 0] = 1.0
        jac[..., 1, 0] = dup
        jac[..., 1, 1] = a
        return jac

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return d voltage / d x = [dOCV/dsoc - i*dr0/dsoc, -1]."""
        x = _check_state(x, 2)
        s = x[..., 0]
        i = np.asarray(current_a, dtype=float)
        return _stack(self.ocv.slope(s) - i * self._r0.slope(s), -1.0)


# --- Dual polarization 2RC -----------------------------------------------------------------------

@dataclass(frozen=True)
class Rc2Model(_SocFirstState):
    """Dual polarization 2RC model (paper 001 eq 2.1, SPEC 2.2).

    State `[soc, v1_v, v2_v]`: `v = OCV(soc) - r0(soc)*i - v1 - v2`,
    `dvj/dt = -vj/(rj*cj) + i/cj` for j = 1, 2, `dsoc/dt = -eta*i/Q`.

    The parameters are tables over `soc_breakpoints` (linear interpolation, clamped at the ends),
    each of the same length as the breakpoints or of length 1 for a constant (`soc_breakpoints`
    may then be empty). Each branch is advanced exactly over a step with its parameters at the
    step's starting SOC. Values are at the level of the battery the model describes.
    """

    ocv: OcvCurve
    capacity_ah: float
    soc_breakpoints: tuple[float, ...]
    r0_ohm: tuple[float, ...]
    r1_ohm: tuple[float, ...]
    c1_f: tuple[float, ...]
    r2_ohm: tuple[float, ...]
    c2_f: tuple[float, ...]
    coulombic_efficiency: float = 1.0
    name: str = field(default='rc2', init=False)
    state_names: tuple[str, ...] = field(default=('soc', 'v1_v', 'v2_v'), init=False)
    _SOC_GRADIENT = (1.0, 0.0, 0.0)   # no annotation: a class constant, not a dataclass field
    _r0: _SocTable = field(init=False, repr=False, compare=False)
    _r1: _SocTable = field(init=False, repr=False, compare=False)
    _c1: _SocTable = field(init=False, repr=False, compare=False)
    _r2: _SocTable = field(init=False, repr=False, compare=False)
    _c2: _SocTable = field(init=False, repr=False, compare=False)
    _ocv_at: Callable[[float], float] = field(init=False, repr=False, compare=False)
    _ocv_slope_at: Callable[[float], float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('soc_breakpoints', 'r0_ohm', 'r1_ohm', 'c1_f', 'r2_ohm', 'c2_f'):
            object.__setattr__(self, label, _as_tuple(getattr(self, label)))
        _check_positive(capacity_ah=self.capacity_ah)
        _check_efficiency(self.coulombic_efficiency)
        tables = _tables(self.soc_breakpoints, r0_ohm=self.r0_ohm, r1_ohm=self.r1_ohm,
                         c1_f=self.c1_f, r2_ohm=self.r2_ohm, c2_f=self.c2_f)
        for label, attr in (('r0_ohm', '_r0'), ('r1_ohm', '_r1'), ('c1_f', '_c1'),
                            ('r2_ohm', '_r2'), ('c2_f', '_c2')):
            object.__setattr__(self, attr, tables[label])
        ocv_at, ocv_slope_at = _scalar_ocv(self.ocv)
        object.__setattr__(self, '_ocv_at', ocv_at)
        object.__setattr__(self, '_ocv_slope_at', ocv_slope_at)

    @classmethod
    def from_time_constants(cls, ocv: OcvCurve, capacity_ah: float, *,
                            soc_breakpoints: tuple[float, ...] = (),
                            r0_ohm: float | tuple[float, ...],
                            r1_ohm: float | tuple[float, ...],
                            tau1_s: float | tuple[float, ...],
                            r2_ohm: float | tuple[float, ...],
                            tau2_s: float | tuple[float, ...],
                            coulombic_efficiency: float = 1.0) -> Rc2Model:
        """Build the model from time constants `tau_j = r_j * c_j` (as paper 001 Table 2)."""
        capacitances = []
        for r_label, r, t_label, t in (('r1_ohm', r1_ohm, 'tau1_s', tau1_s),
                                       ('r2_ohm', r2_ohm, 'tau2_s', tau2_s)):
            r_arr = np.asarray(_as_tuple(r), dtype=float)
            t_arr = np.asarray(_as_tuple(t), dtype=float)
            if r_arr.size != t_arr.size and 1 not in (r_arr.size, t_arr.size):
                msg = (f'{r_label} has {r_arr.size} values but {t_label} has {t_arr.size}: give '
                       'one value or one per SOC breakpoint')
                raise ValueError(msg)
            capacitances.append(tuple(np.atleast_1d(t_arr / r_arr).tolist()))
        return cls(ocv=ocv, capacity_ah=capacity_ah, soc_breakpoints=soc_breakpoints,
                   r0_ohm=r0_ohm, r1_ohm=r1_ohm, c1_f=capacitances[0], r2_ohm=r2_ohm,
                   c2_f=capacitances[1], coulombic_efficiency=coulombic_efficiency)

    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return 3

    @property
    def capacity_c(self) -> float:
        """Capacity in coulombs."""
        return self.capacity_ah * SECONDS_PER_HOUR

    def time_constants_s(self, soc: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Return `(r1*c1, r2*c2)` at `soc`, s."""
        s = np.asarray(soc, dtype=float)
        return self._r1.value(s) * self._c1.value(s), self._r2.value(s) * self._c2.value(s)

    def resistance_ohm(self, soc: ArrayLike) -> FloatArray:
        """Ohmic resistance `r0` at `soc`."""
        return self._r0.value(np.asarray(soc, dtype=float))

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state at `soc`: `[soc, 0, 0]`."""
        s = np.asarray(soc, dtype=float)
        return np.stack([s, np.zeros_like(s), np.zeros_like(s)], axis=-1)

    def _branches(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike
                  ) -> tuple[FloatArray, tuple[FloatArray, FloatArray, FloatArray],
                             tuple[FloatArray, FloatArray, FloatArray]]:
        x = _check_state(x, 3)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        s = x[..., 0]
        r1, c1, r2, c2 = self._r1, self._c1, self._r2, self._c2
        b1 = _rc_step(x[..., 1], i, dt, r1.value_b(s), c1.value_b(s), r1.slope_b(s),
                      c1.slope_b(s))
        b2 = _rc_step(x[..., 2], i, dt, r2.value_b(s), c2.value_b(s), r2.slope_b(s),
                      c2.slope_b(s))
        soc = s - self.coulombic_efficiency * i * dt / self.capacity_c
        return soc, b1, b2

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance by `dt_s` with the current held constant."""
        x = _check_state(x, 3)
        if _few_rows(x) and _number(current_a) and _number(dt_s):
            return _rows_step(self._step_floats, x, current_a, dt_s)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        s = x[..., 0]
        v1 = _rc_value(x[..., 1], i, dt, self._r1.value_b(s), self._c1.value_b(s))
        v2 = _rc_value(x[..., 2], i, dt, self._r2.value_b(s), self._c2.value_b(s))
        return _stack(s - self.coulombic_efficiency * i * dt / self.capacity_c, v1, v2)

    def _step_floats(self, s: float, v1: float, v2: float, i: float,
                     dt: float) -> tuple[float, float, float]:
        """`step` of one state on floats (the same operations)."""
        return (s - self.coulombic_efficiency * i * dt / self.capacity_c,
                _rc_value_one(v1, i, dt, self._r1, self._c1, s),
                _rc_value_one(v2, i, dt, self._r2, self._c2, s))

    def _voltage_floats(self, s: float, v1: float, v2: float, i: float) -> float:
        """`voltage` of one state on floats (the same operations)."""
        return self._ocv_at(s) - v1 - v2 - self._r0.value_at(s) * i

    def _branch_tables(self) -> tuple[tuple[_SocTable, _SocTable], ...]:
        return ((self._r1, self._c1), (self._r2, self._c2))

    def _source(self, x: FloatArray) -> FloatArray:
        """`e = OCV(soc) - v1 - v2` of a validated state (the voltage is `e - r0 * i`)."""
        return self.ocv.voltage(x[..., 0]) - x[..., 1] - x[..., 2]

    def predict_floats(self, state: tuple[float, ...], current_a: float, dt_s: float
                       ) -> tuple[tuple[float, float, float], tuple[tuple[float, ...], ...]]:
        """`FloatStateModel.predict_floats`: the step and its Jacobian (see `state_jacobian`)."""
        s, v1, v2 = state
        v1_next, a1, dv1 = _rc_step_one(v1, current_a, dt_s, self._r1, self._c1, s)
        v2_next, a2, dv2 = _rc_step_one(v2, current_a, dt_s, self._r2, self._c2, s)
        soc = s - self.coulombic_efficiency * current_a * dt_s / self.capacity_c
        return (soc, v1_next, v2_next), ((1.0, 0.0, 0.0), (dv1, a1, 0.0), (dv2, 0.0, a2))

    def measure_floats(self, state: tuple[float, ...],
                       current_a: float) -> tuple[float, tuple[float, float, float]]:
        """`FloatStateModel.measure_floats`: the voltage and `[dOCV/dsoc - i dr0/dsoc, -1, -1]`."""
        s, v1, v2 = state
        return (self._voltage_floats(s, v1, v2, current_a),
                (self._ocv_slope_at(s) - current_a * self._r0.slope_at(s), -1.0, -1.0))


    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Return d step / d x: `[[1, 0, 0], [dv1'/dsoc, a1, 0], [dv2'/dsoc, 0, a2]]`."""
        soc, (_, a1, dv1), (_, a2, dv2) = self._branches(x, current_a, dt_s)
        a1, dv1, a2, dv2, _ = np.broadcast_arrays(a1, dv1, a2, dv2, soc)
        jac = np.zeros(a1.shape + (3, 3))
        jac[..., 0, 0] = 1.0
        jac[..., 1, 0] = dv1
        jac[..., 1, 1] = a1
        jac[..., 2, 0] = dv2
        jac[..., 2, 2] = a2
        return jac

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return d voltage / d x = [dOCV/dsoc - i*dr0/dsoc, -1, -1] (SPEC eq 2.4 reordered)."""
        x = _check_state(x, 3)
        s = x[..., 0]
        i = np.asarray(current_a, dtype=float)
        return _stack(self.ocv.slope(s) - i * self._r0.slope(s), -1.0, -1.0)


# --- NASA Edge-540T circuit ----------------------------------------------------------------------

@dataclass(frozen=True)
class NasaCircuitModel(_OneFromFloats):
    """Edge-540T 3-capacitor equivalent circuit (paper 002 Table 1, SPEC 2.3).

    State `[qb_c, qcp_c, qcs_c]`: the charges in `Cb`, `Ccp`, `Cs`. With
    `soc = 1 - (qmax - qb)/cmax` (eq 1), `Cb = ccb0 + ccb1 s + ccb2 s^2 + ccb3 s^3` (eq 2),
    `Ccp = ccp0 + ccp1 exp(ccp2 s)` (eq 3), `Rcp = rcp0 + rcp1 exp(rcp2 s)` (eq 4):

        v = qb/Cb - qcp/Ccp - qcs/Cs,   ib = i + v/Rp,
        dqb/dt = -ib,   dqcp/dt = ib - qcp/(Rcp Ccp),   dqcs/dt = ib - qcs/(Rs Cs).

    The terminal voltage has no instantaneous ohmic term (`source_and_resistance` returns
    `r = 0`): the `Rs, Cs` pair gives the fast drop. A step holds the parasitic current `v/Rp`
    at its start-of-step value (a few mA against amps of load) and advances each branch by its
    exact exponential solution with `Rcp`, `Ccp` evaluated at the step's mid-point SOC,
    `soc - i dt/(2 cmax)` (second order in the SOC drift, which matters at low SOC, where `Rcp`
    changes by several % per second of drone load). The SOC functions are evaluated at the SOC
    clipped to [0, 1]: the model is identified only there, and Table 1's `Cb` reaches zero at
    SOC -0.012. Values are at the level of the battery the model describes.
    """

    qmax_c: float
    cmax_c: float
    ccb0_f: float
    ccb1_f: float
    ccb2_f: float
    ccb3_f: float
    rs_ohm: float
    cs_f: float
    rcp0_ohm: float
    rcp1_ohm: float
    rcp2: float
    ccp0_f: float
    ccp1_f: float
    ccp2: float
    rp_ohm: float = 1.0e4
    name: str = field(default='nasa_circuit', init=False)
    state_names: tuple[str, ...] = field(default=('qb_c', 'qcp_c', 'qcs_c'), init=False)
    _ccp_constant: bool = field(init=False, repr=False, compare=False)
    _floats: tuple[Any, ...] = field(init=False, repr=False, compare=False)
    _math_exp_safe: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('qmax_c', 'cmax_c', 'ccb0_f', 'ccb1_f', 'ccb2_f', 'ccb3_f', 'rs_ohm',
                      'cs_f', 'rcp0_ohm', 'rcp1_ohm', 'rcp2', 'ccp0_f', 'ccp1_f', 'ccp2'):
            value = getattr(self, label)
            if isinstance(value, bool) or not math.isfinite(float(value)):
                msg = f'{label} must be a finite number, got {value!r}'
                raise ValueError(msg)
        _check_positive(qmax_c=self.qmax_c, cmax_c=self.cmax_c, rs_ohm=self.rs_ohm,
                        cs_f=self.cs_f)
        if not self.rp_ohm > 0:  # math.inf is allowed: no self-discharge
            msg = f'rp_ohm must be > 0 (inf for no self-discharge), got {self.rp_ohm!r}'
            raise ValueError(msg)
        if self.cmax_c > self.qmax_c:
            msg = (f'cmax_c must not exceed qmax_c (qb = qmax - cmax >= 0 at SOC 0), got '
                   f'cmax_c={self.cmax_c!r}, qmax_c={self.qmax_c!r}')
            raise ValueError(msg)
        # exp(ccp2 s) is finite on [0, 1] below this bound, so `ccp1_f * exp(...)` is then 0.
        object.__setattr__(self, '_ccp_constant', self.ccp1_f == 0.0 and self.ccp2 < 700.0)
        # math.exp raises where numpy's gives inf: the float run uses it only where the
        # exponents (of SOCs in [0, 1]) stay far from overflowing.
        object.__setattr__(self, '_math_exp_safe', abs(self.rcp2) < 700.0 and (
            self._ccp_constant or abs(self.ccp2) < 700.0))
        object.__setattr__(self, '_floats', (
            self.qmax_c, self.cmax_c, self.ccb0_f, self.ccb1_f, self.ccb2_f, self.ccb3_f,
            self._ccp_constant, self.ccp0_f, self.ccp1_f, self.ccp2, self.cs_f, self.rp_ohm,
            self.rcp0_ohm, self.rcp1_ohm, self.rcp2, self.rs_ohm * self.cs_f))
        grid = np.linspace(0.0, 1.0, 1001)
        cb, _, ccp, _, rcp, _ = self._coefficients(grid)
        for label, values, form in (
                ('Cb', cb, 'ccb0_f + ccb1_f s + ccb2_f s^2 + ccb3_f s^3'),
                ('Ccp', ccp, 'ccp0_f + ccp1_f exp(ccp2 s)'),
                ('Rcp', rcp, 'rcp0_ohm + rcp1_ohm exp(rcp2 s)')):
            if np.any(values <= 0):
                k = int(np.argmin(values))
                msg = (f'{label} = {form} must be > 0 for SOC in [0, 1], got {values[k]:.6g} '
                       f'at SOC {grid[k]:.3f}')
                raise ValueError(msg)
        if np.any(np.diff(self.open_circuit_voltage(grid)) <= 0):
            msg = 'the open-circuit voltage qb/Cb must increase strictly with SOC on [0, 1]'
            raise ValueError(msg)

    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return 3

    @property
    def capacity_ah(self) -> float:
        """Charge drawn from SOC 1 to SOC 0 (`cmax`), Ah."""
        return self.cmax_c / SECONDS_PER_HOUR

    def _coefficients(self, soc: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray,
                                                      FloatArray, FloatArray, FloatArray]:
        """Return `(Cb, dCb/ds, Ccp, dCcp/ds, Rcp, dRcp/ds)` at `soc` (clipped to [0, 1])."""
        s = np.asarray(soc, dtype=float)
        sc = _clip01(s)
        inside = (s >= 0.0) & (s <= 1.0)
        cb = self._cb(sc)
        dcb = self.ccb1_f + sc * (2.0 * self.ccb2_f + sc * 3.0 * self.ccb3_f)
        if self._ccp_constant:
            ccp, dccp = self._ccp(sc), 0.0
        else:
            ecp = np.exp(self.ccp2 * sc)
            ccp = self.ccp0_f + self.ccp1_f * ecp
            dccp = self.ccp1_f * self.ccp2 * ecp
        erp = np.exp(self.rcp2 * sc)
        rcp = self.rcp0_ohm + self.rcp1_ohm * erp
        drcp = self.rcp1_ohm * self.rcp2 * erp
        return (cb, np.where(inside, dcb, 0.0), ccp, np.where(inside, dccp, 0.0), rcp,
                np.where(inside, drcp, 0.0))

    # The SOC functions of the clipped SOC `sc`, on arrays or floats: `Cb` (eq 2), `Ccp` (eq 3),
    # `Rcp` (eq 4). A constant `Ccp` (`ccp1_f = 0`, as ProgPy's BatteryCircuit) is
    # `ccp0 + 0*sc`: the same values, NaN included, without the exponential.

    def _cb(self, sc: FloatArray | float) -> FloatArray | float:
        return self.ccb0_f + sc * (self.ccb1_f + sc * (self.ccb2_f + sc * self.ccb3_f))

    def _ccp(self, sc: FloatArray | float) -> FloatArray | float:
        if self._ccp_constant:
            return self.ccp0_f + 0.0 * sc
        return self.ccp0_f + self.ccp1_f * np.exp(self.ccp2 * sc)

    def _rcp(self, sc: FloatArray | float) -> FloatArray | float:
        return self.rcp0_ohm + self.rcp1_ohm * np.exp(self.rcp2 * sc)

    def _cb_ccp_at(self, s: float) -> tuple[float, float, float, float]:
        """`(Cb, dCb/ds, Ccp, dCcp/ds)` of `_coefficients` at one SOC, on floats."""
        inside = 0.0 <= s <= 1.0
        sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        cb = self.ccb0_f + sc * (self.ccb1_f + sc * (self.ccb2_f + sc * self.ccb3_f))
        dcb = self.ccb1_f + sc * (2.0 * self.ccb2_f + sc * 3.0 * self.ccb3_f)
        if self._ccp_constant:
            return cb, dcb if inside else 0.0, self.ccp0_f + 0.0 * sc, 0.0
        ecp = float(np.exp(self.ccp2 * sc))
        ccp = self.ccp0_f + self.ccp1_f * ecp
        return cb, dcb if inside else 0.0, ccp, self.ccp1_f * self.ccp2 * ecp if inside else 0.0

    def _ccp_rcp_at(self, s: float) -> tuple[float, float, float, float]:
        """`(Ccp, dCcp/ds, Rcp, dRcp/ds)` of `_coefficients` at one SOC, on floats."""
        inside = 0.0 <= s <= 1.0
        sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        if self._ccp_constant:
            ccp, dccp = self.ccp0_f + 0.0 * sc, 0.0
        else:
            ecp = float(np.exp(self.ccp2 * sc))
            ccp = self.ccp0_f + self.ccp1_f * ecp
            dccp = self.ccp1_f * self.ccp2 * ecp if inside else 0.0
        erp = float(np.exp(self.rcp2 * sc))
        rcp = self.rcp0_ohm + self.rcp1_ohm * erp
        return ccp, dccp, rcp, self.rcp1_ohm * self.rcp2 * erp if inside else 0.0

    def open_circuit_voltage(self, soc: ArrayLike) -> FloatArray:
        """Rested terminal voltage `qb/Cb` at `soc`, V."""
        s = np.asarray(soc, dtype=float)
        qb = self.qmax_c - self.cmax_c * (1.0 - s)
        cb = self._coefficients(s)[0]
        return qb / cb

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state at `soc`: `[qmax - cmax (1 - soc), 0, 0]`."""
        s = np.asarray(soc, dtype=float)
        return np.stack([self.qmax_c - self.cmax_c * (1.0 - s), np.zeros_like(s),
                         np.zeros_like(s)], axis=-1)

    def soc(self, x: FloatArray) -> FloatArray:
        """Return `1 - (qmax - qb)/cmax` (eq 1)."""
        x = _check_state(x, 3)
        return 1.0 - (self.qmax_c - x[..., 0]) / self.cmax_c

    def soc_gradient(self, x: FloatArray) -> FloatArray:
        """Return d soc / d x = [1/cmax, 0, 0]."""
        grad = np.zeros(np.shape(x))
        grad[..., 0] = 1.0 / self.cmax_c
        return grad

    def clamp(self, x: FloatArray) -> FloatArray:
        """Return `x` with `qb` clipped to `[qmax - cmax, qmax]` (SOC in [0, 1])."""
        out = np.array(x, dtype=float, copy=True)
        if out.ndim == 1:   # one state (the filters): `clamp_floats`, NaN left as np.clip does
            return np.array(self.clamp_floats(out.tolist()))
        low, high = self.qmax_c - self.cmax_c, self.qmax_c
        out[..., 0] = np.minimum(np.maximum(out[..., 0], low), high)
        return out

    def _source(self, x: FloatArray) -> FloatArray:
        """`qb/Cb - qcp/Ccp - qcs/Cs` of a validated state."""
        qb = x[..., 0]
        sc = _clip01(1.0 - (self.qmax_c - qb) / self.cmax_c)
        return qb / self._cb(sc) - x[..., 1] / self._ccp(sc) - x[..., 2] / self.cs_f

    def source_and_resistance(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return `(qb/Cb - qcp/Ccp - qcs/Cs, 0)`: no instantaneous ohmic drop."""
        e = self._source(_check_state(x, 3))
        return e, np.zeros_like(e)

    def voltage(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return the terminal voltage `Vb - Vcp - Vcs` (eq 7; independent of the current)."""
        x = _check_state(x, 3)
        if _few_rows(x) and _number(current_a):
            return _rows_voltage(self._voltage_floats, x, current_a)
        i = np.asarray(current_a, dtype=float)
        # `0 * i` as `r * i` with `r = 0`: the current's shape (and a NaN current) still count.
        return self._source(x) - 0.0 * i

    # The float kernels below spell out `_cb`, `_ccp` and `_rcp` on the parameters unpacked
    # from `_floats`: a Python call or attribute lookup per coefficient would cost more than
    # the arithmetic, seven sigma points at a time.

    def _voltage_floats(self, qb: float, qcp: float, qcs: float, i: float) -> float:
        """`voltage` of one state on floats (the same operations)."""
        qmax, cmax, cb0, cb1, cb2, cb3, const, ccp0, ccp1, ccp2 = self._floats[:10]
        s = 1.0 - (qmax - qb) / cmax
        sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
        ccp = ccp0 + 0.0 * sc if const else ccp0 + ccp1 * float(np.exp(ccp2 * sc))
        return qb / cb - qcp / ccp - qcs / self.cs_f - 0.0 * i

    def _step_floats(self, qb: float, qcp: float, qcs: float, i: float,
                     dt: float) -> tuple[float, float, float]:
        """`step` of one state on floats (the same operations)."""
        (qmax, cmax, cb0, cb1, cb2, cb3, const, ccp0, ccp1, ccp2, cs, rp, rcp0, rcp1, rcp2,
         tau_s) = self._floats
        s = 1.0 - (qmax - qb) / cmax
        sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
        ccp = ccp0 + 0.0 * sc if const else ccp0 + ccp1 * float(np.exp(ccp2 * sc))
        ib = i + (qb / cb - qcp / ccp - qcs / cs) / rp
        sm = s - i * dt / (2.0 * cmax)
        sm = 0.0 if sm < 0.0 else 1.0 if sm > 1.0 else sm
        ccp = ccp0 + 0.0 * sm if const else ccp0 + ccp1 * float(np.exp(ccp2 * sm))
        tau_cp = (rcp0 + rcp1 * float(np.exp(rcp2 * sm))) * ccp
        a_cp = float(np.exp(-dt / tau_cp))
        a_s = _exp_decay(dt, tau_s)
        return (qb - ib * dt, a_cp * qcp + tau_cp * (1.0 - a_cp) * ib,
                a_s * qcs + tau_s * (1.0 - a_s) * ib)

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return d voltage / d x (the SOC dependence of `Cb` and `Ccp` included)."""
        x = _check_state(x, 3)
        cb, dcb, ccp, dccp, _, _ = self._coefficients(self.soc(x))
        dv_dqb = 1.0 / cb + (-x[..., 0] * dcb / cb**2 + x[..., 1] * dccp / ccp**2) / self.cmax_c
        i = np.asarray(current_a, dtype=float)
        return _stack(dv_dqb + 0.0 * i, -1.0 / ccp, -1.0 / self.cs_f)

    def _advance(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> _NasaStep:
        x = _check_state(x, 3)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        ib = i + self._source(x) / self.rp_ohm
        s_mid = 1.0 - (self.qmax_c - x[..., 0]) / self.cmax_c - i * dt / (2.0 * self.cmax_c)
        _, _, ccp, dccp, rcp, drcp = self._coefficients(s_mid)
        tau_cp = rcp * ccp
        tau_s = self.rs_ohm * self.cs_f
        a_cp = np.exp(-dt / tau_cp)
        a_s = _decay(dt, tau_s)
        g_cp = tau_cp * (1.0 - a_cp)   # charge gained per ampere of ib over the step
        g_s = tau_s * (1.0 - a_s)
        x_next = _stack(x[..., 0] - ib * dt, a_cp * x[..., 1] + g_cp * ib,
                        a_s * x[..., 2] + g_s * ib)
        return _NasaStep(x, i, dt, x_next, ib, ccp, dccp, rcp, drcp, tau_cp, a_cp, g_cp,
                         a_s, g_s)

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance by `dt_s` with the current held constant."""
        x = _check_state(x, 3)
        if _few_rows(x) and _number(current_a) and _number(dt_s):
            return _rows_step(self._step_floats, x, current_a, dt_s)
        i = np.asarray(current_a, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        qb = x[..., 0]
        s = 1.0 - (self.qmax_c - qb) / self.cmax_c
        sc = _clip01(s)
        e = qb / self._cb(sc) - x[..., 1] / self._ccp(sc) - x[..., 2] / self.cs_f
        ib = i + e / self.rp_ohm
        # `Rcp`, `Ccp` at the step's mid-point SOC (see the class docstring).
        sm = _clip01(s - i * dt / (2.0 * self.cmax_c))
        tau_cp = self._rcp(sm) * self._ccp(sm)
        tau_s = self.rs_ohm * self.cs_f
        a_cp = np.exp(-dt / tau_cp)
        a_s = _decay(dt, tau_s)
        return _stack(qb - ib * dt, a_cp * x[..., 1] + tau_cp * (1.0 - a_cp) * ib,
                      a_s * x[..., 2] + tau_s * (1.0 - a_s) * ib)

    def step_and_observe(self, x: FloatArray, current_a: FloatArray, dt_s: float, *,
                         source_v: FloatArray | None = None, soc: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, float, FloatArray]:
        """`SteppingModel.step_and_observe`: `step`'s operations, then `_source` and `soc`.

        The step needs the source and the SOC of `x`, which the previous call returned for
        its `x'` (`source_v`, `soc`): passing them saves recomputing `Cb`, `Ccp` and the
        source. With `ccp1_f = 0` the constant `Ccp` is the float `ccp0_f`, which `_ccp`'s
        `ccp0 + 0 sc` equals for every finite (clipped) SOC, and a NaN SOC gives NaN either
        way. `r'` is 0.0 (no instantaneous ohmic drop).
        """
        if x.ndim == 2 and x.shape[0] <= _FEW_SIM_ROWS:
            return self._step_and_observe_rows(x, current_a, float(dt_s), source_v, soc)
        x_next, e, r, s = self.simulate_steps(x, current_a, float(dt_s), 1, source_v=source_v,
                                              soc=soc)
        return x_next, e[0], r, s[0]

    def simulate_steps(self, x: FloatArray, current_a: FloatArray, dt_s: float, n_steps: int,
                       *, source_v: FloatArray | None = None, soc: FloatArray | None = None
                       ) -> tuple[FloatArray, FloatArray, float, FloatArray]:
        """`RunningModel.simulate_steps`; one step of it is `step_and_observe` of many rows.

        What does not change over the run (the current's SOC drift, the `Cs` branch) is computed
        once. A few rows' `step_and_observe` (`_step_and_observe_rows`) does the same operations
        on floats, with the same values.
        """
        (qmax, cmax, cb0, cb1, cb2, cb3, const, ccp0, ccp1, ccp2, cs, rp, rcp0, rcp1, rcp2,
         tau_s) = self._floats
        dt = float(dt_s)
        m = x.shape[0]
        qb, qcp, qcs = x[:, 0], x[:, 1], x[:, 2]
        s = 1.0 - (qmax - qb) / cmax if soc is None else soc
        if source_v is None:
            sc = _clip01(s)
            source_v = qb / self._cb(sc) - qcp / (ccp0 if const else self._ccp(sc)) - qcs / cs
        e = source_v
        drift = current_a * dt / (2.0 * cmax)
        a_s = _exp_decay(dt, tau_s)
        g_s = tau_s * (1.0 - a_s)
        es, socs = np.empty((n_steps, m)), np.empty((n_steps, m))
        maximum, minimum, exp = np.maximum, np.minimum, np.exp
        for k in range(n_steps):
            ib = current_a + e / rp
            sm = minimum(maximum(s - drift, 0.0), 1.0)
            rcp = rcp0 + rcp1 * exp(rcp2 * sm)
            tau_cp = rcp * ccp0 if const else rcp * (ccp0 + ccp1 * exp(ccp2 * sm))
            a_cp = exp(-dt / tau_cp)
            qb = qb - ib * dt
            qcp = a_cp * qcp + tau_cp * (1.0 - a_cp) * ib
            qcs = a_s * qcs + g_s * ib
            s = socs[k]
            np.subtract(1.0, (qmax - qb) / cmax, out=s)
            sc = minimum(maximum(s, 0.0), 1.0)
            cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
            e = es[k]
            if const:
                np.subtract(qb / cb - qcp / ccp0, qcs / cs, out=e)
            else:
                np.subtract(qb / cb - qcp / (ccp0 + ccp1 * exp(ccp2 * sc)), qcs / cs, out=e)
        x_next = np.empty((m, 3))
        x_next[:, 0], x_next[:, 1], x_next[:, 2] = qb, qcp, qcs
        return x_next, es, 0.0, socs

    def run_to_bound(self, x: list[float], current_a: float, dt_s: float, n_max: int, *,
                     v_eod_v: float, soc_floor: float, source_v: float, soc: float,
                     dv: float, ds: float) -> BoundRun:
        """`RowRunningModel.run_to_bound`: `simulate_steps`' operations on floats.

        With `math.exp` (a few times faster than numpy's on one number, and within an ulp of
        it), so a run agrees with the array methods to rounding, not bit for bit.
        """
        (qmax, cmax, cb0, cb1, cb2, cb3, const, ccp0, ccp1, ccp2, cs, rp, rcp0, rcp1, rcp2,
         tau_s) = self._floats
        exp = math.exp if self._math_exp_safe else _np_exp
        qb, qcp, qcs = x
        i, dt, e, s = current_a, dt_s, source_v, soc
        drift = i * dt / (2.0 * cmax)
        a_s = _exp_decay(dt, tau_s)
        g_s = tau_s * (1.0 - a_s)
        dv_prev, ds_prev = dv, ds
        n = 0
        while n < n_max:
            dv_prev, ds_prev = dv, ds
            ib = i + e / rp
            sm = s - drift
            sm = 0.0 if sm < 0.0 else 1.0 if sm > 1.0 else sm
            rcp = rcp0 + rcp1 * exp(rcp2 * sm)
            tau_cp = rcp * ccp0 if const else rcp * (ccp0 + ccp1 * exp(ccp2 * sm))
            a_cp = exp(-dt / tau_cp)
            qb = qb - ib * dt
            qcp = a_cp * qcp + tau_cp * (1.0 - a_cp) * ib
            qcs = a_s * qcs + g_s * ib
            s = 1.0 - (qmax - qb) / cmax
            sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
            cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
            ccp = ccp0 if const else ccp0 + ccp1 * exp(ccp2 * sc)
            e = qb / cb - qcp / ccp - qcs / cs
            n += 1
            dv = e - v_eod_v
            ds = s - soc_floor
            if dv <= 0.0 or ds <= 0.0:
                break
        return BoundRun(n, (qb, qcp, qcs), e, s, dv_prev, dv, ds_prev, ds)

    def _step_and_observe_rows(self, x: FloatArray, current_a: FloatArray, dt: float,
                               source_v: FloatArray | None, soc: FloatArray | None
                               ) -> tuple[FloatArray, FloatArray, float, FloatArray]:
        """`step_and_observe` row by row on floats, the exponentials one numpy call for all.

        The same operations in the same order as the array version (numpy's `exp` on an array
        gives what it gives on each number, as the float kernels rely on).
        """
        (qmax, cmax, cb0, cb1, cb2, cb3, const, ccp0, ccp1, ccp2, cs, rp, rcp0, rcp1, rcp2,
         tau_s) = self._floats
        rows = x.tolist()
        currents = current_a.tolist()
        ss = ([1.0 - (qmax - row[0]) / cmax for row in rows] if soc is None
              else soc.tolist())
        es = ([self._voltage_floats(*row, 0.0) for row in rows] if source_v is None
              else source_v.tolist())
        half = 2.0 * cmax
        sm = [s - i * dt / half for s, i in zip(ss, currents)]
        sm = [0.0 if v < 0.0 else 1.0 if v > 1.0 else v for v in sm]
        erp = np.exp([rcp2 * v for v in sm]).tolist()
        if const:
            tau = [(rcp0 + rcp1 * e) * ccp0 for e in erp]
        else:
            ecp = np.exp([ccp2 * v for v in sm]).tolist()
            tau = [(rcp0 + rcp1 * e) * (ccp0 + ccp1 * c) for e, c in zip(erp, ecp)]
        a_cp = np.exp([-dt / t for t in tau]).tolist()
        a_s = _exp_decay(dt, tau_s)
        g_s = tau_s * (1.0 - a_s)
        states: list[float] = []
        socs, scs, sources = [], [], []
        for (qb, qcp, qcs), i, e, t, a in zip(rows, currents, es, tau, a_cp):
            ib = i + e / rp
            qb1 = qb - ib * dt
            qcp1 = a * qcp + t * (1.0 - a) * ib
            qcs1 = a_s * qcs + g_s * ib
            states.extend((qb1, qcp1, qcs1))
            s1 = 1.0 - (qmax - qb1) / cmax
            socs.append(s1)
            sc = 0.0 if s1 < 0.0 else 1.0 if s1 > 1.0 else s1
            if const:   # the source now; else once the exponentials of `Ccp` are known
                cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
                sources.append(qb1 / cb - qcp1 / ccp0 - qcs1 / cs)
            else:
                scs.append(sc)
        if not const:
            ccps = (ccp0 + ccp1 * np.exp(np.multiply(ccp2, scs))).tolist()
            for k, (sc, ccp) in enumerate(zip(scs, ccps)):
                qb1, qcp1, qcs1 = states[3 * k:3 * k + 3]
                cb = cb0 + sc * (cb1 + sc * (cb2 + sc * cb3))
                sources.append(qb1 / cb - qcp1 / ccp - qcs1 / cs)
        return np.array(states).reshape(x.shape), np.array(sources), 0.0, np.array(socs)

    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Return d step / d x, analytic (the SOC dependence of the coefficients included)."""
        st = self._advance(x, current_a, dt_s)
        dib = self.output_jacobian(st.x, st.i) / self.rp_ohm        # d ib / d x, (..., 3)
        dtau_dqb = (st.drcp * st.ccp + st.rcp * st.dccp) / self.cmax_c
        da_dtau = st.a_cp * st.dt / st.tau_cp**2
        dg_dtau = (1.0 - st.a_cp) - st.a_cp * st.dt / st.tau_cp
        shape = st.x_next.shape[:-1]
        vec = shape + (3,)
        jac = np.zeros(shape + (3, 3))
        jac[..., 0, :] = np.broadcast_to(-np.asarray(st.dt)[..., None] * dib, vec)
        jac[..., 0, 0] += 1.0
        jac[..., 1, :] = np.broadcast_to(st.g_cp[..., None] * dib, vec)
        jac[..., 1, 0] += np.broadcast_to((da_dtau * st.x[..., 1] + dg_dtau * st.ib) * dtau_dqb,
                                          shape)
        jac[..., 1, 1] += np.broadcast_to(st.a_cp, shape)
        jac[..., 2, :] = np.broadcast_to(np.asarray(st.g_s)[..., None] * dib, vec)
        jac[..., 2, 2] += np.broadcast_to(st.a_s, shape)
        return jac

    def predict_floats(self, state: tuple[float, ...], current_a: float, dt_s: float
                       ) -> tuple[tuple[float, float, float], tuple[tuple[float, ...], ...]]:
        """`FloatStateModel.predict_floats`: the step and its Jacobian, by rows.

        The expressions of `step`, `state_jacobian` and `output_jacobian`, with the SOC
        functions evaluated once at the state's SOC and once at the step's mid-point.
        """
        qb, qcp, qcs = state
        i, dt = current_a, dt_s
        s = 1.0 - (self.qmax_c - qb) / self.cmax_c
        cb, dcb, ccp, dccp = self._cb_ccp_at(s)
        ib = i + (qb / cb - qcp / ccp - qcs / self.cs_f) / self.rp_ohm
        ccp_m, dccp_m, rcp_m, drcp_m = self._ccp_rcp_at(s - i * dt / (2.0 * self.cmax_c))
        tau_cp = rcp_m * ccp_m
        tau_s = self.rs_ohm * self.cs_f
        a_cp = float(np.exp(-dt / tau_cp))
        a_s = _exp_decay(dt, tau_s)
        g_cp = tau_cp * (1.0 - a_cp)
        g_s = tau_s * (1.0 - a_s)
        x_next = (qb - ib * dt, a_cp * qcp + g_cp * ib, a_s * qcs + g_s * ib)
        # d ib / d x: the output Jacobian over Rp.
        dv_dqb = 1.0 / cb + (-qb * dcb / cb**2 + qcp * dccp / ccp**2) / self.cmax_c
        d0 = (dv_dqb + 0.0 * i) / self.rp_ohm
        d1 = (-1.0 / ccp) / self.rp_ohm
        d2 = (-1.0 / self.cs_f) / self.rp_ohm
        dtau_dqb = (drcp_m * ccp_m + rcp_m * dccp_m) / self.cmax_c
        da_dtau = a_cp * dt / tau_cp**2
        dg_dtau = (1.0 - a_cp) - a_cp * dt / tau_cp
        jac = (
            (-dt * d0 + 1.0, -dt * d1, -dt * d2),
            (g_cp * d0 + (da_dtau * qcp + dg_dtau * ib) * dtau_dqb, g_cp * d1 + a_cp, g_cp * d2),
            (g_s * d0, g_s * d1, g_s * d2 + a_s))
        return x_next, jac

    def measure_floats(self, state: tuple[float, ...],
                       current_a: float) -> tuple[float, tuple[float, float, float]]:
        """`FloatStateModel.measure_floats`: the voltage and its gradient."""
        qb, qcp, qcs = state
        cb, dcb, ccp, dccp = self._cb_ccp_at(1.0 - (self.qmax_c - qb) / self.cmax_c)
        v = qb / cb - qcp / ccp - qcs / self.cs_f - 0.0 * current_a
        dv_dqb = 1.0 / cb + (-qb * dcb / cb**2 + qcp * dccp / ccp**2) / self.cmax_c
        return v, (dv_dqb + 0.0 * current_a, -1.0 / ccp, -1.0 / self.cs_f)

    def voltage_floats(self, state: tuple[float, ...], current_a: float) -> float:
        """`FloatStateModel.voltage_floats`: `_voltage_floats` of the unpacked state."""
        qb, qcp, qcs = state
        return self._voltage_floats(qb, qcp, qcs, current_a)

    def soc_floats(self, state: tuple[float, ...]) -> float:
        """`FloatStateModel.soc_floats`: `1 - (qmax - qb)/cmax`."""
        return 1.0 - (self.qmax_c - state[0]) / self.cmax_c

    def soc_gradient_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """`FloatStateModel.soc_gradient_floats`: `(1/cmax, 0, 0)` whatever the state."""
        return (1.0 / self.cmax_c, 0.0, 0.0)

    def clamp_floats(self, state: tuple[float, ...]) -> tuple[float, ...]:
        """`FloatStateModel.clamp_floats`: `qb` clipped as `clamp` does (NaN left as it is)."""
        qb = state[0]
        low, high = self.qmax_c - self.cmax_c, self.qmax_c
        if qb < low:
            return (low, *state[1:])
        if qb > high:
            return (high, *state[1:])
        return state



class _NasaStep(NamedTuple):
    """Intermediate results of one `NasaCircuitModel` step, shared by the step and its Jacobian."""

    x: FloatArray
    i: FloatArray
    dt: FloatArray
    x_next: FloatArray
    ib: FloatArray
    ccp: FloatArray
    dccp: FloatArray
    rcp: FloatArray
    drcp: FloatArray
    tau_cp: FloatArray
    a_cp: FloatArray
    g_cp: FloatArray
    a_s: FloatArray
    g_s: FloatArray


# --- Loads ---------------------------------------------------------------------------------------

def current_for_power(model: BatteryModel, x: FloatArray, power_w: ArrayLike) -> FloatArray:
    """Return the discharge current that draws `power_w` at the terminals, and NaN where none can.

    Solves `(e - r*i)*i = P` for the smaller root (the physical branch, highest voltage):
    `i = (e - sqrt(e^2 - 4 r P)) / (2 r)`. Where `e^2 < 4 r P` the battery cannot deliver the
    power at all (voltage collapse) and NaN is returned, which callers treat as end of discharge.
    """
    p = np.asarray(power_w, dtype=float)
    e, r = model.source_and_resistance(x)
    disc = e * e - 4.0 * r * p
    with np.errstate(invalid='ignore', divide='ignore'):
        root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
        # Written as 2P/(e + root) to stay exact when r -> 0 (i = P/e).
        current = 2.0 * p / (e + root)
    return np.where((disc >= 0.0) & (e > 0.0), current, np.nan)


@dataclass(frozen=True)
class SimulationResult:
    """A simulated profile. Time is the leading axis, then the batch shape.

    `states[k]` is the state at `time_s[k]` (`N + 1` of them, the first is `x0`);
    `current_a[k]` is the current held over step `k` and `voltage_v[k]` the terminal voltage at
    the start of that step under that current (`N` of them). A power the battery cannot deliver
    gives NaN current, and NaN from there on.
    """

    time_s: FloatArray
    states: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray

    @property
    def power_w(self) -> FloatArray:
        """Terminal power at the start of each step, W."""
        return self.voltage_v * self.current_a


def simulate(model: BatteryModel, x0: ArrayLike, dt_s: ArrayLike, *,
             current_a: ArrayLike | None = None,
             power_w: ArrayLike | None = None) -> SimulationResult:
    """Run a current or a power profile through `model` from the state `x0`.

    Parameters
    ----------
    model
        Any `BatteryModel`.
    x0
        Initial state, shape `(..., n_states)`.
    dt_s
        Step length: a number, or one per step, shape `(N,)`.
    current_a, power_w
        Exactly one: the load of each step, shape `(N,)` or `(N, ...)` broadcastable against
        the batch shape `x0.shape[:-1]`. A power is turned into the current that draws it at the
        step's starting state (`current_for_power`).

    Returns
    -------
    SimulationResult
        States `(N + 1, *batch, n)`, voltages and currents `(N, *batch)`, times `(N + 1,)`.
    """
    if (current_a is None) == (power_w is None):
        msg = 'give exactly one of current_a or power_w'
        raise ValueError(msg)
    load = np.asarray(current_a if current_a is not None else power_w, dtype=float)
    if load.ndim == 0:
        msg = f'the load must be a profile with one value per step, got a scalar {load!r}'
        raise ValueError(msg)
    n_steps = load.shape[0]
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (n_steps,))
    if not np.all(np.isfinite(dt) & (dt > 0)):
        msg = 'dt_s must be positive and finite at every step'
        raise ValueError(msg)
    x = _check_state(x0, model.n_states)
    batch = np.broadcast_shapes(x.shape[:-1], load.shape[1:])
    x = np.array(np.broadcast_to(x, batch + (model.n_states,)), dtype=float)
    states = np.empty((n_steps + 1,) + x.shape)
    voltages = np.empty((n_steps,) + batch)
    currents = np.empty((n_steps,) + batch)
    states[0] = x
    for k in range(n_steps):
        lk = np.broadcast_to(load[k], batch)
        i = current_for_power(model, x, lk) if power_w is not None else lk
        currents[k] = i
        voltages[k] = model.voltage(x, i)
        x = model.step(x, i, dt[k])
        states[k + 1] = x
    time = np.concatenate([[0.0], np.cumsum(dt)])
    return SimulationResult(time_s=time, states=states, voltage_v=voltages, current_a=currents)
