"""State-of-charge estimators on the common model interface.

Every estimator holds a state `x` (shape `(n,)`) and covariance `P` (shape `(n, n)`) of its
model and offers the same call, `step(dt_s, current_a, voltage_v, output_current_a)`:
propagate over `dt_s` under `current_a` (discharge positive; the mean over the step), then
correct with the terminal voltage measured together with `output_current_a` (the current at the
sample itself; the ohmic drop follows it instantly) where the method does. Coulomb counting only
propagates; the EKF linearizes the voltage output around the prediction and updates in Joseph
form; the UKF propagates scaled sigma points through the model. See docs/equations.md, Filters.

Coulomb counting and the EKF are compiled steps (`bhm_nodes.core.filter_kernels`) on the
model's compiled kernels; the UKF runs its sigma points through the model's compiled rows.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.adaptive import ResistanceAugmentedModel, augmented_tuning
from bhm_nodes.core.battery import FilterTuning
from bhm_nodes.core import filter_kernels
from bhm_nodes.models import kernels
from bhm_nodes.models import BatteryModel

FloatArray = NDArray[np.float64]

ESTIMATOR_NAMES = ('cc', 'ekf', 'ukf', 'ekf_joint', 'ukf_joint', 'ekf_ffrls')
JOINT_SUFFIX = '_joint'


@dataclass(frozen=True)
class StepResult:
    """What one estimator step produced."""

    voltage_pred_v: float      # model voltage at the posterior state and the measured current
    innovation_v: float        # measured minus predicted (prior) voltage; 0 for Coulomb counting
    innovation_std_v: float    # predicted standard deviation of the innovation; 0 for cc


def _symmetrize(p: FloatArray) -> FloatArray:
    return 0.5 * (p + p.T)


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
        self._params = np.asarray(model.params)   # type: ignore[attr-defined]
        self._fs = filter_kernels.filter_spec(tuning, model.capacity_ah)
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
        return float(kernels.soc(self._params, np.ascontiguousarray(self.x, dtype=float)))

    @property
    def soc_std(self) -> float:
        """Standard deviation of the SOC estimate, `sqrt(g P g')` with `g = d soc / d x`."""
        return float(filter_kernels.soc_std(self._params, np.ascontiguousarray(self.x, dtype=float),
                                            np.ascontiguousarray(self.p, dtype=float)))

    def process_noise(self, dt_s: float) -> FloatArray:
        """Discrete process noise over `dt_s` at the current state (`filter_kernels`)."""
        q = np.zeros((self.model.n_states, self.model.n_states))
        filter_kernels.add_process_noise(self._params, self._fs,
                                         np.ascontiguousarray(self.x, dtype=float),
                                         float(dt_s), q)
        return q

    def _prepare(self) -> None:
        """`x` and `p` as the compiled steps update them: writable contiguous float arrays
        (a caller may have assigned any array)."""
        if not (self.x.flags.c_contiguous and self.x.dtype == np.float64
                and self.x.flags.writeable):
            self.x = np.array(self.x, dtype=float)
        if not (self.p.flags.c_contiguous and self.p.dtype == np.float64
                and self.p.flags.writeable):
            self.p = np.array(self.p, dtype=float)

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Propagate over `dt_s` with `current_a`, then correct with `voltage_v`.

        `output_current_a` is the current measured with `voltage_v` (default `current_a`).
        """
        raise NotImplementedError


class _CompiledFilter(_Estimator):
    """The state and covariance held as arrays that the compiled step updates in place."""

    def __init__(self, model: BatteryModel, tuning: FilterTuning) -> None:
        super().__init__(model, tuning)
        self._out = np.empty(3)

    def reset(self, x: FloatArray, p: FloatArray | None = None) -> None:
        super().reset(x, p)
        self.x = np.ascontiguousarray(self.x, dtype=float)
        self.p = np.ascontiguousarray(self.p, dtype=float)

    def float_state(self) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
        """The state and covariance as floats: a tuple, a tuple of row tuples."""
        return tuple(self.x.tolist()), tuple(tuple(row) for row in self.p.tolist())

    def set_float_state(self, x: tuple[float, ...], p: tuple[tuple[float, ...], ...]) -> None:
        """Take a state and covariance as `float_state` gives them."""
        self.x = np.array(x, dtype=float)
        self.p = np.array(p, dtype=float)


class CoulombCounter(_CompiledFilter):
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
        self._prepare()
        v_pred = float(filter_kernels.cc_step(self._params, self._fs, self.x, self.p, current_a,
                                              dt_s, i_out))
        return StepResult(voltage_pred_v=v_pred, innovation_v=float(voltage_v) - v_pred,
                          innovation_std_v=0.0)


class ExtendedKalmanFilter(_CompiledFilter):
    """EKF with the terminal voltage as the measurement and a Joseph-form update."""

    name = 'ekf'

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Predict with the model, then update with the measured voltage."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        self._prepare()
        out = self._out
        filter_kernels.ekf_step(self._params, self._fs, self.x, self.p, current_a, dt_s,
                                float(voltage_v), i_out, out)
        v_post, innovation, s = out.tolist()
        return StepResult(v_post, innovation, _sqrt(s))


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


def guarded_cholesky(p: FloatArray) -> tuple[FloatArray, bool]:
    """Cholesky factor of `p`; if `p` is not positive definite, of its nearest repaired form.

    Returns the factor and whether a repair was needed (eigenvalues clipped to a small floor
    relative to the largest one). A stack of matrices `(..., n, n)` is factored matrix by
    matrix. The compiled `filter_kernels.guarded_cholesky` is the implementation.
    """
    a = np.asarray(p, dtype=float)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        msg = f'expected square matrices (..., n, n), got shape {a.shape}'
        raise ValueError(msg)
    flat = np.ascontiguousarray(a.reshape(-1, a.shape[-1], a.shape[-1]))
    out = np.empty_like(flat)
    repaired = False
    for k in range(flat.shape[0]):
        repaired |= bool(filter_kernels.guarded_cholesky(flat[k], out[k]))
    return out.reshape(a.shape), repaired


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
        self._sqrt_c = float(np.sqrt(self._c))
        self._out = np.empty(3)
        self.repairs = 0

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """Unscented predict through the model, unscented update with the voltage."""
        current_a, dt_s = float(current_a), float(dt_s)
        i_out = current_a if output_current_a is None else float(output_current_a)
        self._prepare()
        out = self._out
        self.repairs += int(filter_kernels.ukf_step(
            self._params, self._fs, self.x, self.p, current_a, dt_s, float(voltage_v), i_out,
            self.wm, self.wc, self._sqrt_c, out))
        v_post, innovation, s = out.tolist()
        return StepResult(voltage_pred_v=v_post, innovation_v=innovation,
                          innovation_std_v=_sqrt(s))


def make_estimator(name: str, model: BatteryModel, tuning: FilterTuning) -> _Estimator:
    """Build the estimator called `name` (one of `ESTIMATOR_NAMES`).

    `ekf_joint` and `ukf_joint` run the filter on the model augmented with a resistance factor
    (`bhm_nodes.core.adaptive`): SOC and the ohmic resistance are estimated together, so a
    resistance drifting during the flight is not read as lost charge. Their `model` is the
    augmented one (one more state, `r0_scale`). `ekf_ffrls` is the EKF whose Thevenin R0, Rp
    and Cp follow an online FFRLS identification (`bhm_nodes.core.coestimation`).
    """
    if name in ('ekf' + JOINT_SUFFIX, 'ukf' + JOINT_SUFFIX):
        return make_estimator(name.removesuffix(JOINT_SUFFIX), ResistanceAugmentedModel(model),
                              augmented_tuning(tuning))
    if name == 'cc':
        return CoulombCounter(model, tuning)
    if name == 'ekf':
        return ExtendedKalmanFilter(model, tuning)
    if name == 'ukf':
        return UnscentedKalmanFilter(model, tuning)
    if name == 'ekf_ffrls':
        from bhm_nodes.core.coestimation import FfrlsKalmanFilter   # it builds on this module
        return FfrlsKalmanFilter(model, tuning)
    msg = f'unknown estimator {name!r}; expected one of {", ".join(ESTIMATOR_NAMES)}'
    raise ValueError(msg)


Estimator = _Estimator
