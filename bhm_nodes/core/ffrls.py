"""Online identification of the Thevenin 1RC parameters by forgetting-factor RLS (docs/equations.md, FFRLS).

The 1RC circuit seen from `y = OCV(soc) - v` (discharge-positive current `i`) is the ARX model
`y_k = a1*y_{k-1} + a2*i_k + a3*i_{k-1}`, regressor `phi_k = [y_{k-1}, i_k, i_{k-1}]`. `Ffrls`
tracks `theta = [a1, a2, a3]` with the RLS update of paper 000 eqs 6-9 and maps it back to
`(R0, Rp, Cp)`.

Two discretizations map `theta` to the circuit, both for a nominal sample time `T`:

* `'bilinear'`: the corrected Tustin formulas (paper 000 eqs 10-11 have typos). They
  assume the current is linear between samples, so on data where the current is held constant
  over each interval they are biased: `R0` by `+Rp*tanh(T/(2*tau))` (first order in `T/tau`),
  `tau` by a factor `(T/(2*tau))*coth(T/(2*tau))`; `R0 + Rp` is exact.
* `'zoh'` (default): the exact discretization for a current held over `(t_{k-1}, t_k]`, the
  convention of the Thevenin `RcModel.step` and of the estimators (propagate with `i_k`, then correct
  with `v_k`): `a1 = exp(-T/tau)`, `a2 = R0 + Rp*(1 - a1)`, `a3 = -a1*R0`, hence
  `R0 = -a3/a1`, `R0 + Rp = (a2 + a3)/(1 - a1)`, `tau = -T/ln(a1)`. It is unbiased on data
  following that convention, which is why it is the default.

Design choices (the reasons are in the docstrings of `FfrlsConfig` and `Ffrls`):

* A constant `theta` only exists for a constant sample time, so the identifier uses a nominal
  `T`; intervals within a relative tolerance of it are used as if they were `T`, and any other
  interval restarts the regression history (no update on that sample, `theta` and `P` kept).
* Covariance wind-up: the update is frozen (no change to `theta` nor `P`, no forgetting) unless
  the current moved by more than a threshold within a recent window, and `trace(P)` is capped
  by rescaling `P`.
* Non-physical estimates are rejected: the RLS state keeps running (it must, to converge or to
  follow a real change) but the reported parameters stay the last physical ones.
* Bad samples (non-finite values, time not increasing) are skipped with a status and a reason
  rather than raised: the identifier runs inside a streaming estimator, where one bad message
  must not stop the stream, and the state is left exactly as it was.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
import math
from typing import Literal, NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Discretization = Literal['zoh', 'bilinear']
DISCRETIZATIONS: tuple[Discretization, ...] = ('zoh', 'bilinear')

MIN_FORGETTING = 0.9
MAX_SAMPLE_TIME_TOLERANCE = 0.5


class ArxCoefficients(NamedTuple):
    """Coefficients of `y_k = a1*y_{k-1} + a2*i_k + a3*i_{k-1}` (a1 dimensionless, a2, a3 ohm)."""

    a1: float
    a2: float
    a3: float


class RcParameters(NamedTuple):
    """Thevenin 1RC parameters; a raw mapping of `theta`, so not necessarily physical."""

    r0_ohm: float
    rp_ohm: float
    cp_f: float
    tau_s: float


def arx_coefficients(r0_ohm: float, rp_ohm: float, cp_f: float, dt_s: float, *,
                     discretization: Discretization = 'zoh') -> ArxCoefficients:
    """Return the ARX coefficients of the 1RC circuit sampled every `dt_s`.

    Parameters
    ----------
    r0_ohm, rp_ohm, cp_f
        Series resistance, polarization resistance and capacitance.
    dt_s
        Sample time.
    discretization
        `'zoh'`: exact for a current held constant over `(t_{k-1}, t_k]`;
        `'bilinear'`: Tustin.

    Returns
    -------
    ArxCoefficients
        `(a1, a2, a3)`.
    """
    tau = rp_ohm * cp_f
    if discretization == 'zoh':
        a1 = math.exp(-dt_s / tau)
        return ArxCoefficients(a1, r0_ohm + rp_ohm * (1.0 - a1), -a1 * r0_ohm)
    if discretization == 'bilinear':
        den = dt_s + 2.0 * tau
        return ArxCoefficients((2.0 * tau - dt_s) / den,
                               (r0_ohm * (dt_s + 2.0 * tau) + rp_ohm * dt_s) / den,
                               (r0_ohm * (dt_s - 2.0 * tau) + rp_ohm * dt_s) / den)
    msg = f'discretization must be one of {DISCRETIZATIONS}, got {discretization!r}'
    raise ValueError(msg)


def rc_parameters(coefficients: Sequence[float] | FloatArray, dt_s: float, *,
                  discretization: Discretization = 'zoh') -> RcParameters:
    """Map ARX coefficients back to `(R0, Rp, Cp, tau)`; the inverse of `arx_coefficients`.

    Where the mapping is undefined (`a1` outside `(0, 1)` for ZOH, `a1 = +-1` for bilinear)
    the affected values are NaN or infinite; no check of physical sense is made here.

    Parameters
    ----------
    coefficients
        `(a1, a2, a3)`.
    dt_s
        Sample time the coefficients were identified at.
    discretization
        As for `arx_coefficients`.

    Returns
    -------
    RcParameters
        `(r0_ohm, rp_ohm, cp_f, tau_s)`, possibly non-physical.
    """
    a1, a2, a3 = (float(c) for c in coefficients)
    with np.errstate(divide='ignore', invalid='ignore'):
        if discretization == 'zoh':
            r0 = float(np.divide(-a3, a1))
            dc_gain = float(np.divide(a2 + a3, 1.0 - a1))
            tau = float(np.divide(-dt_s, np.log(a1))) if a1 > 0.0 else math.nan
        elif discretization == 'bilinear':
            r0 = float(np.divide(a2 - a3, 1.0 + a1))
            dc_gain = float(np.divide(a2 + a3, 1.0 - a1))
            tau = float(np.divide(dt_s * (1.0 + a1), 2.0 * (1.0 - a1)))
        else:
            msg = f'discretization must be one of {DISCRETIZATIONS}, got {discretization!r}'
            raise ValueError(msg)
        rp = dc_gain - r0
        cp = float(np.divide(tau, rp))
    return RcParameters(r0, rp, cp, tau)


def _positive_finite(label: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0.0:
        msg = f'{label} must be a positive finite number, got {value!r}'
        raise ValueError(msg)


@dataclass(frozen=True)
class FfrlsConfig:
    """Settings of the FFRLS identifier; validated on construction.

    Attributes
    ----------
    sample_time_s
        Nominal sample time `T`. The ARX coefficients depend on it, so a constant `theta`
        only exists for a constant `T`.
    initial_r0_ohm, initial_rp_ohm, initial_cp_f
        Initial guess; also the reported parameters until the first accepted estimate.
    forgetting
        Forgetting factor `lambda` in [0.9, 1]; the memory is about `T/(1 - lambda)` seconds.
    initial_covariance
        `P0 = initial_covariance * I`. Large values let the data override the guess at once.
    max_covariance_trace
        Cap on `trace(P)`; `None` means `trace(P0)` (never less certain than at the start).
    excitation_current_a
        The current must move by more than this from its reference level within
        `excitation_window_s` for an update to happen; choose it above the peak current noise
        and below the load steps. `0` disables the gate (every sample updates).
    excitation_window_s
        How long after the last current change the data still counts as informative; the
        relaxation of the RC branch that follows a step carries `tau`, so about `3*tau`.
    sample_time_tolerance
        Relative tolerance on each interval: intervals in `[T(1 - tol), T(1 + tol)]` are used
        as `T`; any other restarts the regression history. At most 0.5.
    min_tau_s, max_tau_s
        Sane range of the time constant; estimates outside are rejected.
    discretization
        `'zoh'` (default, exact for the project's sample convention) or `'bilinear'`
        (the corrected Tustin formulas); see the module docstring.
    """

    sample_time_s: float
    initial_r0_ohm: float
    initial_rp_ohm: float
    initial_cp_f: float
    forgetting: float = 0.999
    initial_covariance: float = 1.0e3
    max_covariance_trace: float | None = None
    excitation_current_a: float = 1.0
    excitation_window_s: float = 60.0
    sample_time_tolerance: float = 0.2
    min_tau_s: float = 1.0
    max_tau_s: float = 1000.0
    discretization: Discretization = 'zoh'

    def __post_init__(self) -> None:
        for label in ('sample_time_s', 'initial_r0_ohm', 'initial_rp_ohm', 'initial_cp_f',
                      'initial_covariance', 'min_tau_s', 'max_tau_s'):
            _positive_finite(label, getattr(self, label))
        if not MIN_FORGETTING <= self.forgetting <= 1.0:
            msg = f'forgetting must be in [{MIN_FORGETTING}, 1], got {self.forgetting!r}'
            raise ValueError(msg)
        p0_trace = 3.0 * self.initial_covariance
        if self.max_covariance_trace is not None and not (
                math.isfinite(self.max_covariance_trace)
                and self.max_covariance_trace >= p0_trace):
            msg = (f'max_covariance_trace must be finite and >= trace(P0) = {p0_trace!r}, '
                   f'got {self.max_covariance_trace!r}')
            raise ValueError(msg)
        if not (math.isfinite(self.excitation_current_a) and self.excitation_current_a >= 0.0):
            msg = ('excitation_current_a must be finite and >= 0, '
                   f'got {self.excitation_current_a!r}')
            raise ValueError(msg)
        if not self.excitation_window_s > 0.0:  # also rejects NaN; inf means no expiry
            msg = f'excitation_window_s must be > 0, got {self.excitation_window_s!r}'
            raise ValueError(msg)
        if not 0.0 < self.sample_time_tolerance <= MAX_SAMPLE_TIME_TOLERANCE:
            msg = (f'sample_time_tolerance must be in (0, {MAX_SAMPLE_TIME_TOLERANCE}], '
                   f'got {self.sample_time_tolerance!r}')
            raise ValueError(msg)
        if self.min_tau_s >= self.max_tau_s:
            msg = (f'min_tau_s must be < max_tau_s, got min_tau_s={self.min_tau_s!r}, '
                   f'max_tau_s={self.max_tau_s!r}')
            raise ValueError(msg)
        tau0 = self.initial_rp_ohm * self.initial_cp_f
        if not self.min_tau_s <= tau0 <= self.max_tau_s:
            msg = (f'initial tau = initial_rp_ohm * initial_cp_f must be in '
                   f'[{self.min_tau_s!r}, {self.max_tau_s!r}] s, got {tau0!r}')
            raise ValueError(msg)
        if self.discretization not in DISCRETIZATIONS:
            msg = f'discretization must be one of {DISCRETIZATIONS}, got {self.discretization!r}'
            raise ValueError(msg)

    @property
    def covariance_trace_bound(self) -> float:
        """The cap on `trace(P)` actually applied."""
        if self.max_covariance_trace is None:
            return 3.0 * self.initial_covariance
        return self.max_covariance_trace


class FfrlsStatus(str, Enum):
    """What one `Ffrls.update` did with its sample."""

    ACCEPTED = 'accepted'            # updated; the new estimate is physical and reported
    REJECTED = 'rejected'            # updated; the new estimate is non-physical, last one kept
    NO_EXCITATION = 'no_excitation'  # frozen: the current has been flat, nothing updated
    RESTARTED = 'restarted'          # first sample or interval off nominal: history restarted
    INVALID_INPUT = 'invalid_input'  # non-finite value or time not increasing: sample ignored


@dataclass(frozen=True)
class FfrlsResult:
    """Outcome of one sample.

    `r0_ohm`, `rp_ohm`, `cp_f`, `tau_s` are the reported (last physical) parameters.
    `prediction_error_v` is the a-priori error `y_k - phi_k' theta_{k-1}` (NaN when there is no
    regressor). `covariance_reset` tells that `P` lost positive definiteness and was reset to
    `P0`. `detail` explains a status other than `ACCEPTED` with the values involved.
    """

    r0_ohm: float
    rp_ohm: float
    cp_f: float
    tau_s: float
    status: FfrlsStatus
    prediction_error_v: float
    covariance_trace: float
    covariance_reset: bool = False
    detail: str = ''

    @property
    def accepted(self) -> bool:
        """Whether this sample produced a new, physical estimate."""
        return self.status is FfrlsStatus.ACCEPTED


class Ffrls:
    """Forgetting-factor RLS identifier of the Thevenin 1RC parameters (docs/equations.md, FFRLS).

    Call `update` once per sample. Update, with `phi = [y_{k-1}, i_k, i_{k-1}]`:
    `K = P phi/(lambda + phi' P phi)`, `theta += K (y_k - phi' theta)`,
    `P = (P - K phi' P)/lambda`, then `P` is symmetrized, its trace capped by rescaling, and
    reset to `P0` if it is no longer positive definite.

    Wind-up guard: with a flat current `phi` keeps one direction, so `P` grows as
    `lambda^-n` in the other two and noise then drives `theta` along them. The update is
    therefore frozen unless the current moved by more than `excitation_current_a` within the
    last `excitation_window_s` (during the freeze neither `theta` nor `P` changes: no
    forgetting without information). `phi' P phi` is not used as the gate because, under
    forgetting, it settles to about `1 - lambda` times the number of excited directions both
    with rich and with flat data, so it does not separate the two. The trace cap bounds what
    slips through (weak excitation above the threshold).

    Rejection: an estimate is physical when `a1` is in `(0, 1)` (ZOH) or `(-1, 1)` (bilinear),
    `R0`, `Rp`, `Cp` are positive and finite and `tau` is in `[min_tau_s, max_tau_s]`.
    """

    def __init__(self, config: FfrlsConfig) -> None:
        self.config = config
        self._theta0 = np.array(arx_coefficients(
            config.initial_r0_ohm, config.initial_rp_ohm, config.initial_cp_f,
            config.sample_time_s, discretization=config.discretization), dtype=float)
        self._p0 = config.initial_covariance * np.eye(3)
        self._trace_bound = config.covariance_trace_bound
        self.reset()

    def reset(self) -> None:
        """Return to the initial guess and `P0`, and forget the sample history."""
        cfg = self.config
        self._theta = self._theta0.copy()
        self._p = self._p0.copy()
        self._parameters = RcParameters(cfg.initial_r0_ohm, cfg.initial_rp_ohm, cfg.initial_cp_f,
                                        cfg.initial_rp_ohm * cfg.initial_cp_f)
        self._identified = False
        self._last: tuple[float, float, float] | None = None  # (t_s, i_a, y_v) of the last sample
        self._reference_current_a = math.nan
        self._last_change_s = -math.inf

    @property
    def parameters(self) -> RcParameters:
        """The last physical parameters (the initial guess until one is accepted)."""
        return self._parameters

    @property
    def identified(self) -> bool:
        """Whether an estimate from data has been accepted since the last reset."""
        return self._identified

    @property
    def coefficients(self) -> ArxCoefficients:
        """The current RLS estimate `(a1, a2, a3)`, physical or not."""
        return ArxCoefficients(*(float(c) for c in self._theta))

    @property
    def covariance(self) -> FloatArray:
        """A copy of `P`, shape `(3, 3)`."""
        return self._p.copy()

    def update(self, t_s: float, current_a: float, voltage_v: float,
               ocv_v: float) -> FfrlsResult:
        """Process one sample.

        Parameters
        ----------
        t_s
            Sample time stamp; must increase.
        current_a
            Current, positive when discharging.
        voltage_v
            Measured terminal voltage.
        ocv_v
            Open-circuit voltage at the (estimated) SOC of this sample. An error in it biases
            mostly `Rp`, through the DC gain `(a2 + a3)/(1 - a1)`.

        Returns
        -------
        FfrlsResult
            The reported parameters and what happened to the sample.
        """
        t, i, v, ocv = float(t_s), float(current_a), float(voltage_v), float(ocv_v)
        if not all(math.isfinite(value) for value in (t, i, v, ocv)):
            return self._result(FfrlsStatus.INVALID_INPUT, detail=(
                f'non-finite input: t_s={t!r}, current_a={i!r}, voltage_v={v!r}, ocv_v={ocv!r}'))
        if self._last is not None and t <= self._last[0]:
            return self._result(FfrlsStatus.INVALID_INPUT, detail=(
                f'time must increase: t_s={t!r} after {self._last[0]!r}'))
        y = ocv - v
        excited = self._track_excitation(t, i)
        last, self._last = self._last, (t, i, y)
        if last is None:
            return self._result(FfrlsStatus.RESTARTED, detail='first sample: history started')
        dt = t - last[0]
        nominal = self.config.sample_time_s
        tol = self.config.sample_time_tolerance
        if abs(dt - nominal) > tol * nominal:
            return self._result(FfrlsStatus.RESTARTED, detail=(
                f'interval {dt!r} s outside {nominal!r} s +- {tol:.0%}: history restarted'))
        phi = np.array([last[2], i, last[1]])
        error = y - float(phi @ self._theta)
        if not excited:
            return self._result(FfrlsStatus.NO_EXCITATION, error, detail=(
                f'current within {self.config.excitation_current_a!r} A of '
                f'{self._reference_current_a!r} A for {t - self._last_change_s!r} s '
                f'(window {self.config.excitation_window_s!r} s): frozen'))
        reset = self._rls_step(phi, error)
        estimate = rc_parameters(self._theta, nominal, discretization=self.config.discretization)
        why = self._unphysical(estimate)
        if why:
            return self._result(FfrlsStatus.REJECTED, error, reset, detail=why)
        self._parameters = estimate
        self._identified = True
        return self._result(FfrlsStatus.ACCEPTED, error, reset)

    def _track_excitation(self, t: float, i: float) -> bool:
        threshold = self.config.excitation_current_a
        if math.isnan(self._reference_current_a):
            self._reference_current_a = i
        elif abs(i - self._reference_current_a) > threshold:
            self._reference_current_a = i
            self._last_change_s = t
        if threshold == 0.0:
            return True
        # A change must have been seen: an infinite window must not count the start as one.
        return (math.isfinite(self._last_change_s)
                and t - self._last_change_s <= self.config.excitation_window_s)

    def _rls_step(self, phi: FloatArray, error: float) -> bool:
        lam = self.config.forgetting
        p_phi = self._p @ phi
        gain = p_phi / (lam + float(phi @ p_phi))
        theta = self._theta + gain * error
        # K phi' P = K (P phi)' because P is symmetric.
        p = (self._p - np.outer(gain, p_phi)) / lam
        p = 0.5 * (p + p.T)
        trace = float(np.trace(p))
        if trace > self._trace_bound:
            p *= self._trace_bound / trace
        if not (np.all(np.isfinite(theta)) and _positive_definite(p)):
            self._p = self._p0.copy()
            return True
        self._theta = theta
        self._p = p
        return False

    def _unphysical(self, estimate: RcParameters) -> str:
        a1 = float(self._theta[0])
        low = 0.0 if self.config.discretization == 'zoh' else -1.0
        if not low < a1 < 1.0:
            return f'a1 = {a1!r} outside ({low}, 1)'
        for label, value in (('r0_ohm', estimate.r0_ohm), ('rp_ohm', estimate.rp_ohm),
                             ('cp_f', estimate.cp_f)):
            if not (math.isfinite(value) and value > 0.0):
                return f'{label} = {value!r} is not positive'
        if not self.config.min_tau_s <= estimate.tau_s <= self.config.max_tau_s:
            return (f'tau_s = {estimate.tau_s!r} outside '
                    f'[{self.config.min_tau_s!r}, {self.config.max_tau_s!r}]')
        return ''

    def _result(self, status: FfrlsStatus, error: float = math.nan, reset: bool = False,
                detail: str = '') -> FfrlsResult:
        if reset:
            detail = f'{detail}; ' if detail else ''
            detail += 'covariance lost positive definiteness: reset to P0'
        r0, rp, cp, tau = self._parameters
        return FfrlsResult(r0, rp, cp, tau, status, error, float(np.trace(self._p)), reset,
                           detail)


def _positive_definite(p: FloatArray) -> bool:
    if not np.all(np.isfinite(p)):
        return False
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return False
    return True
