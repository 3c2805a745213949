"""The model interface and the array methods every compiled model shares.

A model is a frozen dataclass of its parameters that packs them once into a float64 vector
(`params`); every evaluation goes through the compiled kernels of `bhm_nodes.models.kernels`,
which are the one implementation of each model's dynamics, output and Jacobians.

Shapes: a state is an array `x` of shape `(..., n_states)`; rows are samples (sigma points,
Monte-Carlo samples, load scenarios), so one call advances all of them. Currents and time steps
are arrays broadcastable to `x.shape[:-1]`. Jacobians have shape `(..., n, n)` (state) and
`(..., n)` (output). Current is positive when discharging. See docs/equations.md.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.models import kernels

FloatArray = NDArray[np.float64]

SECONDS_PER_HOUR = 3600.0


class BatteryModel(Protocol):
    """What the estimators, the simulators and the tracker need from a battery model."""

    @property
    def name(self) -> str:
        """Short identifier used in messages and logs."""

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the state components, in order."""

    @property
    def capacity_ah(self) -> float:
        """Usable capacity, Ah."""

    @property
    def n_states(self) -> int:
        """Length of the state vector."""

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """The rested state at `soc`."""

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance by `dt_s` with the current held constant."""

    def voltage(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Terminal voltage."""

    def source_and_resistance(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """`(e, r)`: the terminal voltage is `e - r * i`."""

    def soc(self, x: FloatArray) -> FloatArray:
        """SOC of each state."""

    def soc_gradient(self, x: FloatArray) -> FloatArray:
        """d soc / d x."""

    def clamp(self, x: FloatArray) -> FloatArray:
        """`x` with the SOC clipped to [0, 1]."""

    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """d step / d x."""

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """d voltage / d x."""


def check_state(x: ArrayLike, n: int) -> FloatArray:
    """`x` as a float array whose last axis has `n` states."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != n:
        msg = f'expected a state of shape (..., {n}), got shape {arr.shape}'
        raise ValueError(msg)
    return arr


def _batch(x: FloatArray, *loads: ArrayLike) -> tuple[int, ...]:
    """The batch shape of states `x` and the loads (currents, time steps) broadcast together."""
    shapes = [np.shape(v) for v in loads]
    if all(shape == () for shape in shapes):
        return x.shape[:-1]
    return np.broadcast_shapes(x.shape[:-1], *shapes)


def _rows(x: FloatArray, batch: tuple[int, ...], n: int) -> FloatArray:
    """The states broadcast to `batch`, as contiguous rows `(m, n)`."""
    if x.shape[:-1] != batch:
        x = np.broadcast_to(x, batch + (n,))
    return np.ascontiguousarray(x.reshape(-1, n))


def _flat(v: ArrayLike, batch: tuple[int, ...]) -> FloatArray:
    """A load broadcast to `batch`, as a contiguous vector."""
    size = math.prod(batch)
    if np.ndim(v) == 0:
        return np.full(size, float(v))   # type: ignore[arg-type]
    arr = np.asarray(v, dtype=float)
    if arr.shape != batch:
        arr = np.broadcast_to(arr, batch)
    return np.ascontiguousarray(arr.reshape(size))


def _scalar_or(out: FloatArray, batch: tuple[int, ...]) -> FloatArray:
    """`out` shaped as `batch`; a numpy scalar for one state (as numpy's reductions give)."""
    return out[0] if batch == () else out.reshape(batch)   # type: ignore[no-any-return]


@dataclass(frozen=True)
class CompiledModel:
    """The array methods of a model whose parameters are packed in `params`.

    A subclass packs its parameters in `__post_init__` (`_set_params`) and supplies
    `initial_state`, `name`, `state_names` and `capacity_ah`.
    """

    @property
    def params(self) -> FloatArray:
        """The packed parameter vector the kernels take (do not modify it)."""
        return self._params   # type: ignore[attr-defined,no-any-return]

    def _set_params(self, params: FloatArray) -> None:
        # Left writeable: numba's dispatcher types a read-only array on a slow path (about
        # 4 us a call). Nothing writes it.
        params = np.array(params, dtype=float)
        object.__setattr__(self, '_params', params)
        object.__setattr__(self, '_n', int(kernels.n_states(params)))

    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return self._n   # type: ignore[attr-defined,no-any-return]

    @property
    def capacity_c(self) -> float:
        """Capacity in coulombs."""
        return float(self.capacity_ah) * SECONDS_PER_HOUR   # type: ignore[attr-defined]

    # One state `(n,)` of floats with a Python-float current and step: the filters' calls.

    def predict_one(self, x: FloatArray, current_a: float,
                    dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Return `(step(x, i, dt), state_jacobian(x, i, dt))` of one state."""
        n = x.shape[0]
        out, f = np.empty(n), np.empty((n, n))
        kernels.predict(self.params, x, current_a, dt_s, out, f)
        return out, f

    def measure_one(self, x: FloatArray, current_a: float) -> tuple[float, FloatArray]:
        """Return `(voltage(x, i), output_jacobian(x, i))` of one state."""
        h = np.empty(x.shape[0])
        return float(kernels.measure(self.params, x, current_a, h)), h

    def voltage_one(self, x: FloatArray, current_a: float) -> float:
        """Return `voltage(x, i)` of one state, as a float."""
        return float(kernels.voltage(self.params, x, current_a))

    def step(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Advance by `dt_s` with the current held constant."""
        n = self.n_states
        x = check_state(x, n)
        batch = _batch(x, current_a, dt_s)
        rows = _rows(x, batch, n)
        out = np.empty_like(rows)
        kernels.step_rows(self.params, rows, _flat(current_a, batch), _flat(dt_s, batch), out)
        return out.reshape(batch + (n,))

    def voltage(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return the terminal voltage."""
        n = self.n_states
        x = check_state(x, n)
        batch = _batch(x, current_a)
        rows = _rows(x, batch, n)
        out = np.empty(rows.shape[0])
        kernels.voltage_rows(self.params, rows, _flat(current_a, batch), out)
        return _scalar_or(out, batch)

    def source_and_resistance(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return `(e, r)`: the terminal voltage is `e - r * i`."""
        n = self.n_states
        x = check_state(x, n)
        batch = x.shape[:-1]
        rows = _rows(x, batch, n)
        e, r = np.empty(rows.shape[0]), np.empty(rows.shape[0])
        kernels.source_rows(self.params, rows, e, r)
        return e.reshape(batch), r.reshape(batch)

    def soc(self, x: FloatArray) -> FloatArray:
        """Return the SOC of each state."""
        n = self.n_states
        x = check_state(x, n)
        rows = _rows(x, x.shape[:-1], n)
        out = np.empty(rows.shape[0])
        kernels.soc_rows(self.params, rows, out)
        return _scalar_or(out, x.shape[:-1])

    def soc_gradient(self, x: FloatArray) -> FloatArray:
        """Return d soc / d x."""
        n = self.n_states
        x = check_state(x, n)
        rows = _rows(x, x.shape[:-1], n)
        out = np.empty_like(rows)
        kernels.soc_gradient_rows(self.params, rows, out)
        return out.reshape(x.shape)

    def clamp(self, x: FloatArray) -> FloatArray:
        """Return a copy of `x` with the SOC clipped to [0, 1] (NaN left as it is)."""
        n = self.n_states
        x = check_state(x, n)
        rows = np.array(_rows(x, x.shape[:-1], n))
        kernels.clamp_rows(self.params, rows)
        return rows.reshape(x.shape)

    def state_jacobian(self, x: FloatArray, current_a: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """Return d step / d x, shape `(..., n, n)`."""
        n = self.n_states
        x = check_state(x, n)
        batch = _batch(x, current_a, dt_s)
        rows = _rows(x, batch, n)
        out = np.empty((rows.shape[0], n, n))
        kernels.state_jacobian_rows(self.params, rows, _flat(current_a, batch),
                                    _flat(dt_s, batch), out)
        return out.reshape(batch + (n, n))

    def output_jacobian(self, x: FloatArray, current_a: ArrayLike) -> FloatArray:
        """Return d voltage / d x, shape `(..., n)`."""
        n = self.n_states
        x = check_state(x, n)
        batch = _batch(x, current_a)
        rows = _rows(x, batch, n)
        out = np.empty_like(rows)
        kernels.output_jacobian_rows(self.params, rows, _flat(current_a, batch), out)
        return out.reshape(batch + (n,))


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
    x = check_state(x0, model.n_states)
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
