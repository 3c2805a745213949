"""State-of-charge estimators on the common model interface (SPEC section 4).

Every estimator holds a state `x` (shape `(n,)`) and covariance `P` (shape `(n, n)`) of its
model and offers the same call, `step(dt_s, current_a, voltage_v, output_current_a)`:
propagate over `dt_s` under `current_a` (discharge positive; the mean over the step), then
correct with the terminal voltage measured together with `output_current_a` (the current at the
sample itself; the ohmic drop follows it instantly) where the method does. Coulomb counting
(001 eq 2.3) only propagates; the EKF (000 eqs 12-15) linearizes the voltage output around the
prediction and updates in Joseph form; the UKF (001 section 2.5, SPEC 4) propagates scaled sigma
points through the model.

A step costs tens of microseconds, most of it the fixed cost of numpy calls on 2-4 numbers. So
the filters evaluate their single state through the model's `SingleStateModel` methods where it
has them (on floats, each shared quantity once), keep the process noise of the last time step,
and factor covariances with LAPACK's `potrf` directly; the arithmetic and its order are those of
the plain formulas, so the results are the same.

On a model with the `FloatStateModel` methods (the Thevenin, 2RC and NASA models),
`make_estimator` goes further for Coulomb counting and the EKF: `FloatCoulombCounter` and
`FloatExtendedKalmanFilter` hold the state and covariance as tuples of floats and do the
small-matrix products in plain Python, with code unrolled for the state's size
(`_float_kernels`), so a step makes no numpy call at all. Their results are those of the
array filters up to the order in which BLAS sums a product (an ulp or so).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache
import math
from typing import Any, Callable, NamedTuple

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.adaptive import ResistanceAugmentedModel, augmented_tuning
from bhm_nodes.core.battery import FilterTuning
from bhm_nodes.core.models import (BatteryModel, FloatStateModel, SingleStateModel,
                                   has_float_state, has_methods)

FloatArray = NDArray[np.float64]

ESTIMATOR_NAMES = ('cc', 'ekf', 'ukf', 'ekf_joint', 'ukf_joint')
JOINT_SUFFIX = '_joint'


@dataclass(frozen=True)
class StepResult:
    """What one estimator step produced."""

    voltage_pred_v: float      # model voltage at the posterior state and the measured current
    innovation_v: float        # measured minus predicted (prior) voltage; 0 for Coulomb counting
    innovation_std_v: float    # predicted standard deviation of the innovation; 0 for cc


def _symmetrize(p: FloatArray) -> FloatArray:
    return 0.5 * (p + p.T)


class _ThroughArrays:
    """`SingleStateModel` methods of any `BatteryModel`, through its array methods."""

    def __init__(self, model: BatteryModel) -> None:
        self.model = model

    def predict_one(self, x: FloatArray, current_a: float,
                    dt_s: float) -> tuple[FloatArray, FloatArray]:
        return (self.model.step(x, current_a, dt_s),
                self.model.state_jacobian(x, current_a, dt_s))

    def measure_one(self, x: FloatArray, current_a: float) -> tuple[float, FloatArray]:
        return float(self.model.voltage(x, current_a)), self.model.output_jacobian(x, current_a)

    def voltage_one(self, x: FloatArray, current_a: float) -> float:
        return float(self.model.voltage(x, current_a))


def _single_state(model: BatteryModel) -> SingleStateModel | _ThroughArrays:
    """The model itself if it evaluates one state on floats, else an adapter to its arrays."""
    if has_methods(model, ('predict_one', 'measure_one', 'voltage_one')):
        return model  # type: ignore[return-value]
    return _ThroughArrays(model)


def _sqrt(s: float) -> float:
    """`float(np.sqrt(s))`: NaN (numpy's warning included) rather than an exception below 0."""
    return math.sqrt(s) if s >= 0.0 else float(np.sqrt(s))


class _Estimator:
    """State, covariance and the pieces common to every estimator."""

    name = ''

    def __init__(self, model: BatteryModel, tuning: FilterTuning) -> None:
        if len(tuning.initial_std) != model.n_states:
            msg = (f'tuning has {len(tuning.initial_std)} values per state, model {model.name!r} '
                   f'has {model.n_states}')
            raise ValueError(msg)
        self.model = model
        self.tuning = tuning
        self._q_density = np.asarray(tuning.process_noise_density, dtype=float)
        self._r_v2 = tuning.voltage_noise_std_v ** 2
        self._one = _single_state(model)
        # (dt, soc gradient) -> discrete process noise; the sample time mostly repeats.
        self._q_last: tuple[float, bytes, FloatArray] | None = None
        self._q_parts: tuple[bytes, FloatArray, FloatArray | None, float] | None = None
        self.x = model.initial_state(1.0)
        self.p = np.diag(np.square(tuning.initial_std))

    def reset(self, x: FloatArray, p: FloatArray | None = None) -> None:
        """Set the state (and covariance; the tuning's initial one if not given)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.model.n_states,):
            msg = f'expected a state of shape ({self.model.n_states},), got {x.shape}'
            raise ValueError(msg)
        self.x = x.copy()
        self.p = np.diag(np.square(self.tuning.initial_std)) if p is None else _symmetrize(p)

    def snapshot(self) -> tuple[float, float, FloatArray, FloatArray]:
        """Return `(soc, soc_std, x, p)`, the state and covariance as copies (an estimate's)."""
        return self.soc, self.soc_std, self.x.copy(), self.p.copy()

    @property
    def soc(self) -> float:
        """Current SOC estimate."""
        return float(self.model.soc(self.x))

    @property
    def soc_std(self) -> float:
        """Standard deviation of the SOC estimate, `sqrt(g P g')` with `g = d soc / d x`."""
        g = self.model.soc_gradient(self.x)
        return float(np.sqrt(max(float(g @ self.p @ g), 0.0)))

    def _process_noise(self, dt_s: float) -> FloatArray:
        """Discrete process noise over `dt_s` at the current state (read-only; do not modify)."""
        with_current = self.tuning.current_noise_std_a > 0
        g = self.model.soc_gradient(self.x) if with_current else None
        key = b'' if g is None else g.tobytes()
        last = self._q_last
        if last is not None and last[0] == dt_s and last[1] == key:
            return last[2]
        # Real stamps make every dt a little different: what does not depend on dt is kept
        # for the gradient it was made for (the same values as computing it anew).
        parts = self._q_parts
        if parts is None or parts[0] != key:
            outer = None if g is None else np.outer(g, g)
            scale = 1.0 if g is None else max(float(g @ g), 1e-300) ** 2
            parts = self._q_parts = (key, np.diag(self._q_density), outer, scale)
        _, diag, outer, scale = parts
        # `diag(q) dt` is `diag(q dt)` for a finite dt (0 dt = 0 off the diagonal).
        qd = diag * dt_s if math.isfinite(dt_s) else np.diag(self._q_density * dt_s)
        if outer is not None:
            # Current-sensor noise integrates into SOC: var = (sigma_i * dt / Q)^2 per step,
            # along the SOC direction of the state.
            sigma_soc = self.tuning.current_noise_std_a * dt_s / (self.model.capacity_ah * 3600.0)
            qd = qd + outer * sigma_soc ** 2 / scale
        qd.flags.writeable = False   # shared by the steps that reuse it
        self._q_last = (dt_s, key, qd)
        return qd

    def _predict(self, dt_s: float, current_a: float) -> None:
        self.x, f = self._one.predict_one(self.x, current_a, dt_s)
        self.p = _symmetrize(f @ self.p @ f.T + self._process_noise(dt_s))

    def _clamp_soc(self) -> None:
        # Clamping the mean only keeps P intact (and positive definite).
        self.x = self.model.clamp(self.x)

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Propagate over `dt_s` with `current_a`, then correct with `voltage_v`.

        `output_current_a` is the current measured with `voltage_v` (default `current_a`).
        """
        raise NotImplementedError


class CoulombCounter(_Estimator):
    """Ampere-hour counting: `soc' = soc - eta*i*dt/Q`; no correction from the voltage.

    The polarization states are propagated with the model too, so the predicted voltage is
    meaningful; the covariance grows with the process noise and is never reduced.
    """

    name = 'cc'

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Propagate only; the voltage is used for the reported prediction error alone."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        self._predict(dt_s, current_a)
        self._clamp_soc()
        v_pred = self._one.voltage_one(self.x, i_out)
        return StepResult(voltage_pred_v=v_pred, innovation_v=voltage_v - v_pred,
                          innovation_std_v=0.0)


class ExtendedKalmanFilter(_Estimator):
    """EKF with the terminal voltage as the measurement and a Joseph-form update."""

    name = 'ekf'

    def __init__(self, model: BatteryModel, tuning: FilterTuning) -> None:
        super().__init__(model, tuning)
        self._eye = np.eye(model.n_states)

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Predict with the model, then update with the measured voltage."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        self._predict(dt_s, current_a)
        v_prior, h = self._one.measure_one(self.x, i_out)
        r = self._r_v2
        innovation = voltage_v - v_prior
        ph = self.p @ h
        s = float(h @ ph) + r
        gain = ph / s
        self.x = self.x + gain * innovation
        # `outer` as numpy computes it (a column times a row), without its wrapper.
        i_kh = self._eye - gain[:, None] * h[None, :]
        self.p = _symmetrize(i_kh @ self.p @ i_kh.T + r * (gain[:, None] * gain[None, :]))
        self._clamp_soc()
        v_post = self._one.voltage_one(self.x, i_out)
        return StepResult(voltage_pred_v=v_post, innovation_v=innovation,
                          innovation_std_v=_sqrt(s))


# --- Filters on floats ---------------------------------------------------------------------------

def _divisor(s: float) -> float:
    """`s` to divide by: a zero as numpy's float, so the quotient is inf or NaN, not an error.

    The array EKF divides an array by the innovation variance, which numpy turns into inf or
    NaN (with its warning) when it is 0; Python would raise `ZeroDivisionError` instead.
    """
    return s if s != 0.0 else np.float64(s)  # type: ignore[return-value]


class _FloatKernels(NamedTuple):
    """The filters' small-matrix arithmetic for one state size, on floats (`_float_kernels`).

    Matrices are tuples of rows, vectors tuples (a list will do as an argument).
    """

    # (F, P, Q) -> `sym(F P F' + Q)`: the covariance of the prediction.
    propagate: Callable[..., tuple[tuple[float, ...], ...]]
    # (F, P, Q, x, h, innovation, r) -> (x', P', s): `propagate`, then the Joseph-form update
    # of the predicted `x` with the measurement row `h`, innovation and noise variance `r`; `s`
    # is the innovation variance.
    predict_update: Callable[..., tuple[tuple[float, ...], tuple[tuple[float, ...], ...], float]]
    # (g, P) -> `g P g'`.
    quadratic: Callable[..., float]
    # (q, dt) -> `diag(q) dt`, exactly 0 off the diagonal.
    diagonal_noise: Callable[..., tuple[tuple[float, ...], ...]]
    # (q, dt, G, var, scale) -> `diag(q) dt + G var / scale`, with `G = g g'`.
    noise: Callable[..., tuple[tuple[float, ...], ...]]


_Names = list[str]
_MatrixNames = list[list[str]]


def _names(prefix: str, n: int) -> _Names:
    return [f'{prefix}{i}' for i in range(n)]


def _matrix_names(prefix: str, n: int) -> _MatrixNames:
    return [[f'{prefix}{i}_{j}' for j in range(n)] for i in range(n)]


def _target(names: _Names | _MatrixNames) -> str:
    """An unpacking target for a vector or a matrix of names: `[a, b]`, `[[a, b], [c, d]]`."""
    return '[' + ', '.join(_target(v) if isinstance(v, list) else v for v in names) + ']'


def _tuple(items: list[str]) -> str:
    return '(' + ', '.join(items) + (',)' if len(items) == 1 else ')')


def _rows(m: _MatrixNames) -> str:
    return _tuple([_tuple(row) for row in m])


def _product(out: _MatrixNames, a: _MatrixNames, b: _MatrixNames, *, b_transposed: bool = False,
             plus: list[list[str]] | None = None) -> list[str]:
    """Lines `out = a b` (or `a b'`), each entry plus `plus` if given, as numpy adds them."""
    n = len(out)
    lines = []
    for i in range(n):
        for j in range(n):
            terms = ' + '.join(f'{a[i][k]} * {b[j][k] if b_transposed else b[k][j]}'
                               for k in range(n))
            lines.append(f'    {out[i][j]} = ' + (terms if plus is None
                                                  else f'({terms}) + {plus[i][j]}'))
    return lines


def _symmetrized(prefix: str, m: _MatrixNames) -> tuple[list[str], _MatrixNames]:
    """Lines computing `0.5 * (M + M')`, and the names of its entries.

    The two entries of an off-diagonal pair are the same sum, computed once.
    """
    n = len(m)
    lines = [f'    {prefix}{i}_{j} = 0.5 * ({m[i][j]} + {m[j][i]})'
             for i in range(n) for j in range(i, n)]
    return lines, [[f'{prefix}{min(i, j)}_{max(i, j)}' for j in range(n)] for i in range(n)]


def _kernel_source(n: int) -> str:
    """Source of the functions of `_FloatKernels` for `n` states, as straight-line Python.

    One name per entry. Each entry is the sum of its products in index order, as the textbook
    product (BLAS may add them in another order, which changes the last bit at most), and the
    expressions are those of `ExtendedKalmanFilter` and `_Estimator._process_noise`: `F P F' + Q`
    as `(F P) F'`, the Joseph form `(I - k h) P (I - k h)' + r k k'`, both symmetrized as
    `0.5 (M + M')`.
    """
    r = range(n)
    f, p, q = _matrix_names('f', n), _matrix_names('p', n), _matrix_names('q', n)
    x, h, ph, k = _names('x', n), _names('h', n), _names('ph', n), _names('k', n)
    e = _matrix_names('e', n)
    unpack = {'f': f'    {_target(f)} = f', 'p': f'    {_target(p)} = p',
              'q': f'    {_target(q)} = q', 'x': f'    {_target(x)} = x',
              'h': f'    {_target(h)} = h'}
    # The prediction's covariance `y`, from `f`, `p`, `q`.
    prediction = (_product(_matrix_names('a', n), f, p)
                  + _product(_matrix_names('m', n), _matrix_names('a', n), f, b_transposed=True,
                             plus=q))
    sym_lines, y = _symmetrized('y', _matrix_names('m', n))
    prediction += sym_lines
    # The update of `x` and of the covariance `y`, into `z`.
    update = [f'    {ph[i]} = ' + ' + '.join(f'{y[i][j]} * {h[j]}' for j in r) for i in r]
    update += ['    s = (' + ' + '.join(f'{h[i]} * {ph[i]}' for i in r) + ') + r',
               '    d = _divisor(s)']
    update += [f'    {k[i]} = {ph[i]} / d' for i in r]
    # `I - k h'` entry by entry, as numpy subtracts the outer product from the identity.
    update += [f'    {e[i][j]} = {1.0 if i == j else 0.0!r} - {k[i]} * {h[j]}'
               for i in r for j in r]
    update += _product(_matrix_names('b', n), e, y)
    update += _product(_matrix_names('c', n), _matrix_names('b', n), e, b_transposed=True,
                       plus=[[f'r * ({k[i]} * {k[j]})' for j in r] for i in r])
    sym_lines, z = _symmetrized('z', _matrix_names('c', n))
    update += sym_lines
    x_new = _tuple([f'{x[i]} + {k[i]} * innovation' for i in r])
    g, qs, o = _names('g', n), _names('q', n), _matrix_names('o', n)
    diagonal = [[f'{qs[i]} * dt' if i == j else '0.0' for j in r] for i in r]
    lines = [
        'def propagate(f, p, q):', unpack['f'], unpack['p'], unpack['q'], *prediction,
        f'    return {_rows(y)}', '',
        'def predict_update(f, p, q, x, h, innovation, r):',
        unpack['f'], unpack['p'], unpack['q'], unpack['x'], unpack['h'], *prediction, *update,
        f'    return {x_new}, {_rows(z)}, s', '',
        'def quadratic(g, p):', f'    {_target(g)} = g', unpack['p'],
        *[f'    t{j} = ' + ' + '.join(f'{g[i]} * {p[i][j]}' for i in r) for j in r],
        '    return ' + ' + '.join(f't{j} * {g[j]}' for j in r), '',
        'def diagonal_noise(q, dt):', f'    {_target(qs)} = q', f'    return {_rows(diagonal)}',
        '',
        'def noise(q, dt, o, var, scale):', f'    {_target(qs)} = q', f'    {_target(o)} = o',
        '    return ' + _rows([[f'{diagonal[i][j]} + {o[i][j]} * var / scale' for j in r]
                               for i in r]), '']
    return '\n'.join(lines)


@cache
def _float_kernels(n: int) -> _FloatKernels:
    """The filters' covariance arithmetic for `n` states, on floats, compiled once per size.

    A loop over 2-4 numbers costs more in Python than the arithmetic it does, so the products
    are written out (`_kernel_source`) and compiled.
    """
    namespace: dict[str, object] = {'_divisor': _divisor}
    exec(compile(_kernel_source(n), f'<float filter kernels, n={n}>', 'exec'), namespace)
    return _FloatKernels(*(namespace[name] for name in _FloatKernels._fields))  # type: ignore


class _OnFloats(_Estimator):
    """State and covariance as tuples of floats, through the model's `FloatStateModel` methods.

    `x` and `p` stay arrays to the outside: reading one builds a new array (so changing it in
    place does not change the estimator: assign it), assigning one stores its floats.
    """

    def __init__(self, model: BatteryModel, tuning: FilterTuning) -> None:
        if not has_float_state(model):
            msg = f'model {model.name!r} has no FloatStateModel methods'
            raise TypeError(msg)
        self._n = model.n_states
        self._floats: FloatStateModel = model   # type: ignore[assignment]
        self._kernels = _float_kernels(self._n)
        self._xf: tuple[float, ...] = ()
        self._pf: tuple[tuple[float, ...], ...] = ()
        super().__init__(model, tuning)
        self._q_floats = tuple(float(v) for v in tuning.process_noise_density)
        self._with_current = tuning.current_noise_std_a > 0
        self._current_std = tuning.current_noise_std_a
        self._charge_c = model.capacity_ah * 3600.0
        # (dt, soc gradient) -> discrete process noise, and what of it does not depend on dt
        # (for the gradient it was made for), as the array filters keep them.
        self._qf_key: tuple[float, tuple[float, ...] | None] | None = None
        self._qf: tuple[tuple[float, ...], ...] = ()
        self._qf_parts: tuple[tuple[float, ...], tuple[tuple[float, ...], ...],
                              float] | None = None

    @property  # type: ignore[override]
    def x(self) -> FloatArray:
        """The state, shape `(n,)` (a new array: assign to change it)."""
        return np.array(self._xf)

    @x.setter
    def x(self, value: FloatArray) -> None:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self._n,):
            msg = f'expected a state of shape ({self._n},), got {arr.shape}'
            raise ValueError(msg)
        self._xf = tuple(arr.tolist())

    @property  # type: ignore[override]
    def p(self) -> FloatArray:
        """The covariance, shape `(n, n)` (a new array: assign to change it)."""
        return np.array(self._pf)

    @p.setter
    def p(self, value: FloatArray) -> None:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self._n, self._n):
            msg = f'expected a covariance of shape ({self._n}, {self._n}), got {arr.shape}'
            raise ValueError(msg)
        self._pf = tuple(tuple(row) for row in arr.tolist())

    @property
    def soc(self) -> float:
        """Current SOC estimate."""
        return self._floats.soc_floats(self._xf)

    @property
    def soc_std(self) -> float:
        """Standard deviation of the SOC estimate, `sqrt(g P g')` with `g = d soc / d x`."""
        g = self._floats.soc_gradient_floats(self._xf)
        return math.sqrt(max(self._kernels.quadratic(g, self._pf), 0.0))

    def snapshot(self) -> tuple[float, float, FloatArray, FloatArray]:
        """Return `(soc, soc_std, x, p)`, the state and covariance as new arrays."""
        return self.soc, self.soc_std, np.array(self._xf), np.array(self._pf)

    def float_state(self) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
        """The state and covariance as they are kept: a tuple, a tuple of row tuples."""
        return self._xf, self._pf

    def set_float_state(self, x: tuple[float, ...], p: tuple[tuple[float, ...], ...]) -> None:
        """Take a state and covariance as `float_state` gives them (as they are, unchecked)."""
        self._xf, self._pf = x, p

    def fast_spec(self) -> tuple[object, ...] | None:
        """The filter for `bhm_nodes.core._fast_tracker` (with its model's `fast_spec`):
        `(filter, ocv, r0, branches, eta, capacity_c, q_density, r_v2, current_std_a, charge_c,
        soc_gradient)`, or None when it or its model is not exactly one the C step computes."""
        kind = {FloatExtendedKalmanFilter: 'ekf', FloatCoulombCounter: 'cc'}.get(type(self))
        model_spec = getattr(self.model, 'fast_spec', None)
        spec = model_spec() if kind is not None and model_spec is not None else None
        if spec is None:
            return None
        model: Any = self.model
        return (kind, *spec, float(model.coulombic_efficiency), float(model.capacity_c),
                self._q_floats, self._r_v2, float(self._current_std), self._charge_c,
                tuple(self._floats.soc_gradient_floats(self._xf)))

    def _process_noise_floats(self, dt_s: float,
                              x: tuple[float, ...]) -> tuple[tuple[float, ...], ...]:
        """`_Estimator._process_noise` at the state `x`, by rows of floats."""
        g = self._floats.soc_gradient_floats(x) if self._with_current else None
        key = (dt_s, g)
        if key == self._qf_key:
            return self._qf
        # `diag(q) dt` is exactly 0 off the diagonal, as `_process_noise` makes it for any dt.
        if g is None:
            qd = self._kernels.diagonal_noise(self._q_floats, dt_s)
        else:
            parts = self._qf_parts
            if parts is None or parts[0] != g:
                outer = tuple(tuple(gi * gj for gj in g) for gi in g)
                parts = self._qf_parts = (g, outer, max(sum(v * v for v in g), 1e-300) ** 2)
            # Current-sensor noise along the SOC direction, as in `_process_noise`.
            sigma_soc = self._current_std * dt_s / self._charge_c
            qd = self._kernels.noise(self._q_floats, dt_s, parts[1], sigma_soc ** 2, parts[2])
        self._qf_key, self._qf = key, qd
        return qd

    def _predict_floats(self, dt_s: float, current_a: float
                        ) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...],
                                   tuple[tuple[float, ...], ...]]:
        """The predicted state, the state Jacobian and the process noise (`_predict`'s parts).

        The process noise is that of the predicted state, as in `_predict`.
        """
        x, f = self._floats.predict_floats(self._xf, current_a, dt_s)
        return x, f, self._process_noise_floats(dt_s, x)


class FloatCoulombCounter(_OnFloats, CoulombCounter):
    """`CoulombCounter` on floats, for a model with the `FloatStateModel` methods."""

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Propagate only; the voltage is used for the reported prediction error alone."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        model = self._floats
        x, f, q = self._predict_floats(dt_s, current_a)
        self._pf = self._kernels.propagate(f, self._pf, q)
        x = self._xf = model.clamp_floats(x)
        v_pred = model.voltage_floats(x, i_out)
        return StepResult(voltage_pred_v=v_pred, innovation_v=voltage_v - v_pred,
                          innovation_std_v=0.0)


class FloatExtendedKalmanFilter(_OnFloats, ExtendedKalmanFilter):
    """`ExtendedKalmanFilter` on floats, for a model with the `FloatStateModel` methods.

    The same predict (process noise with the current-sensor term along the SOC gradient),
    Joseph-form update, symmetrization and SOC clamp, in the same order.
    """

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Predict with the model, then update with the measured voltage."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        model = self._floats
        x, f, q = self._predict_floats(dt_s, current_a)
        v_prior, h = model.measure_floats(x, i_out)
        innovation = float(voltage_v) - v_prior
        # The covariance's prediction and update in one go (one call, no tuples in between).
        x, self._pf, s = self._kernels.predict_update(f, self._pf, q, x, h, innovation,
                                                      self._r_v2)
        x = self._xf = model.clamp_floats(x)
        # `StepResult(voltage_pred_v, innovation_v, innovation_std_v)`, by position (faster).
        return StepResult(model.voltage_floats(x, i_out), innovation, _sqrt(s))


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[FloatArray,
                                                                            FloatArray, float]:
    """Mean and covariance weights of the 2n+1 scaled sigma points, and `n + lambda`."""
    lam = alpha * alpha * (n + kappa) - n
    c = n + lam
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = wm.copy()
    wm[0] = lam / c
    wc[0] = lam / c + (1.0 - alpha * alpha + beta)
    return wm, wc, c


@cache
def _lapack_potrf() -> Callable[..., tuple[FloatArray, int]]:
    """LAPACK's `dpotrf` through SciPy's wrapper, imported on first use.

    Importing `scipy.linalg` takes a few tenths of a second, which a process that never runs a
    UKF should not pay.
    """
    from scipy.linalg.lapack import dpotrf
    return dpotrf  # type: ignore[no-any-return]


def guarded_cholesky(p: FloatArray) -> tuple[FloatArray, bool]:
    """Cholesky factor of `p`; if `p` is not positive definite, of its nearest repaired form.

    Returns the factor and whether a repair was needed (eigenvalues clipped to a small floor
    relative to the largest one).
    """
    if type(p) is np.ndarray and p.dtype == np.float64 and p.ndim == 2 \
            and p.shape[0] == p.shape[1]:
        # The `potrf` that `np.linalg.cholesky` runs, without its checks and error-state
        # context (about 8 of the 10 us it takes on a 3x3 matrix). `info > 0`: not positive
        # definite, where numpy raises; NaN passes through (no error) in both.
        root, info = _lapack_potrf()(p, lower=1, clean=1)
        if info == 0:
            return root, False
        if info < 0:
            msg = f'LAPACK dpotrf rejected argument {-info} for a matrix of shape {p.shape}'
            raise ValueError(msg)
    else:
        try:
            return np.linalg.cholesky(p), False
        except np.linalg.LinAlgError:
            pass
    w, v = np.linalg.eigh(_symmetrize(p))
    floor = max(float(np.max(np.abs(w))), 1e-300) * 1e-12
    repaired = (v * np.maximum(w, floor)) @ v.T
    return np.linalg.cholesky(_symmetrize(repaired)), True


class UnscentedKalmanFilter(_Estimator):
    """UKF with scaled (Merwe) sigma points; the measurement is the terminal voltage.

    All 2n+1 sigma points go through the model in one vectorized call. The covariance is kept
    symmetric positive definite: a factorization that fails is repaired (eigenvalues floored)
    and counted in `repairs`.
    """

    name = 'ukf'

    def __init__(self, model: BatteryModel, tuning: FilterTuning, *, alpha: float = 1.0,
                 beta: float = 2.0, kappa: float = 0.0) -> None:
        super().__init__(model, tuning)
        if not 0.0 < alpha <= 1.0:
            msg = f'alpha must be in (0, 1], got {alpha}'
            raise ValueError(msg)
        n = model.n_states
        if n + kappa <= 0:
            msg = f'n + kappa must be > 0, got n={n}, kappa={kappa}'
            raise ValueError(msg)
        self.wm, self.wc, self._c = merwe_weights(n, alpha, beta, kappa)
        self._wc_col = self.wc[:, None]
        self._sqrt_c = float(np.sqrt(self._c))
        self._selector_t = np.concatenate([np.zeros((1, n)), self._sqrt_c * np.eye(n),
                                           -self._sqrt_c * np.eye(n)]).T
        self.repairs = 0
        _lapack_potrf()   # now, not in the first step

    def _sigma_points(self) -> FloatArray:
        """The 2n+1 points `x`, `x + sqrt(c) L[:, j]`, `x - sqrt(c) L[:, j]`, shape (2n+1, n)."""
        root, repaired = guarded_cholesky(self.p)
        self.repairs += int(repaired)
        # `S @ L.T` with `S = [0; sqrt(c) I; -sqrt(c) I]`: each sum has one nonzero term, so
        # the offsets are exactly `+-sqrt(c) L[k, j]` (for a finite factor), in one call.
        # Computed as `(L @ S.T).T` to come out column-major, as `np.concatenate` laid out the
        # points from the transposed factor before: BLAS rounds a product with a transposed
        # operand differently, by an ulp or so.
        return self.x + (root @ self._selector_t).T

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Unscented predict through the model, unscented update with the voltage."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        sigmas = self.model.step(self._sigma_points(), current_a, dt_s)
        self.x = self.wm @ sigmas
        dx = sigmas - self.x
        self.p = _symmetrize((self._wc_col * dx).T @ dx + self._process_noise(dt_s))
        # Redraw the points around the prior so the update sees the process noise too.
        sigmas = self._sigma_points()
        volts = self.model.voltage(sigmas, i_out)
        v_prior = float(self.wm @ volts)
        dv = volts - v_prior
        dx = sigmas - self.x
        s = float(self.wc @ (dv * dv)) + self._r_v2
        gain = (self.wc * dv) @ dx / s
        innovation = voltage_v - v_prior
        self.x = self.x + gain * innovation
        # Exactly symmetric already (a symmetric P minus s g g', whose products commute), so
        # symmetrizing it again would give the same numbers.
        self.p = self.p - s * (gain[:, None] * gain[None, :])
        self._clamp_soc()
        v_post = self._one.voltage_one(self.x, i_out)
        return StepResult(voltage_pred_v=v_post, innovation_v=innovation,
                          innovation_std_v=_sqrt(s))


def make_estimator(name: str, model: BatteryModel, tuning: FilterTuning) -> _Estimator:
    """Build the estimator called `name` (one of `ESTIMATOR_NAMES`).

    `ekf_joint` and `ukf_joint` run the filter on the model augmented with a resistance factor
    (`bhm_nodes.core.adaptive`): SOC and the ohmic resistance are estimated together, so a
    resistance drifting during the flight is not read as lost charge. Their `model` is the
    augmented one (one more state, `r0_scale`).

    `cc` and `ekf` run on floats (`FloatCoulombCounter`, `FloatExtendedKalmanFilter`) when the
    model has the `FloatStateModel` methods, else on arrays.
    """
    if name in ('ekf' + JOINT_SUFFIX, 'ukf' + JOINT_SUFFIX):
        return make_estimator(name.removesuffix(JOINT_SUFFIX), ResistanceAugmentedModel(model),
                              augmented_tuning(tuning))
    if name == 'cc':
        return (FloatCoulombCounter if has_float_state(model) else CoulombCounter)(model, tuning)
    if name == 'ekf':
        return (FloatExtendedKalmanFilter if has_float_state(model)
                else ExtendedKalmanFilter)(model, tuning)
    if name == 'ukf':
        return UnscentedKalmanFilter(model, tuning)
    msg = f'unknown estimator {name!r}; expected one of {", ".join(ESTIMATOR_NAMES)}'
    raise ValueError(msg)


Estimator = _Estimator
