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
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache
import math
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.adaptive import ResistanceAugmentedModel, augmented_tuning
from bhm_nodes.core.battery import FilterTuning
from bhm_nodes.core.models import BatteryModel, SingleStateModel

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
    if all(callable(getattr(model, name, None))
           for name in ('predict_one', 'measure_one', 'voltage_one')):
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
    msg = f'unknown estimator {name!r}; expected one of {", ".join(ESTIMATOR_NAMES)}'
    raise ValueError(msg)


Estimator = _Estimator
