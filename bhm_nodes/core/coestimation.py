"""SOC and circuit parameters estimated together: the EKF on a Thevenin model whose R0, Rp and Cp
follow the FFRLS identifier (paper 000's co-estimation; docs/equations.md, FFRLS).

`FfrlsKalmanFilter` (estimator `ekf_ffrls`) runs the EKF step with the parameters it has, then
gives the sample to `Ffrls` with the OCV at the updated SOC; each accepted identification
rescales the filter's own copy of the battery's r0, r_1 and c_1 tables so that they take the
identified values at the present SOC (the SOC shape of the tables is kept). The battery's model
itself is never changed: the prognoser and other estimators keep the battery file's values.

Compared with the joint filters (`ekf_joint`, `ukf_joint`, which estimate one ohmic-resistance
factor as a state): FFRLS follows all three parameters, the polarization too, but needs current
excitation (steps of the load) and a steady sample rate, and it trusts the OCV curve (an OCV
error biases mostly Rp). docs/design.md says when to prefer which.
"""
from __future__ import annotations

import numpy as np

from bhm_nodes.core.battery import FilterTuning
from bhm_nodes.core.estimators import ExtendedKalmanFilter, StepResult
from bhm_nodes.core.ffrls import Ffrls, FfrlsConfig, FfrlsResult
from bhm_nodes.models import BatteryModel, rc_kernels


def _branches(model: BatteryModel) -> int:
    params = np.asarray(getattr(model, 'params', ()), dtype=float)
    if params.size < rc_kernels.HEADER or params[0] != rc_kernels.KIND:
        return 0
    return int(params[1])


class FfrlsKalmanFilter(ExtendedKalmanFilter):
    """EKF whose Thevenin parameters are identified online by FFRLS as the samples come.

    The identifier's nominal sample time is the first step's `dt_s`; steps off it by more than
    the tolerance restart its history (`FfrlsConfig.sample_time_tolerance`). `last_identification`
    is the identifier's last result (status, parameters).
    """

    name = 'ekf_ffrls'

    def __init__(self, model: BatteryModel, tuning: FilterTuning, *, forgetting: float = 0.999,
                 excitation_current_a: float | None = None) -> None:
        if _branches(model) != 1:
            msg = (f'ekf_ffrls identifies one RC branch: it needs a Thevenin model, '
                   f'not {model.name!r}')
            raise ValueError(msg)
        super().__init__(model, tuning)
        self._nominal = np.array(model.params, dtype=float)   # type: ignore[attr-defined]
        self._params = self._nominal.copy()
        self.forgetting = forgetting
        # Load steps well above the current sensor's noise: by default 2 % of 1C.
        self.excitation_current_a = (0.02 * model.capacity_ah if excitation_current_a is None
                                     else excitation_current_a)
        self._ffrls: Ffrls | None = None
        self._t_s = 0.0
        self.last_identification: FfrlsResult | None = None

    def reset(self, x: np.ndarray, p: np.ndarray | None = None) -> None:
        super().reset(x, p)
        if self._ffrls is not None:
            self._ffrls.reset()

    def _identifier(self, dt_s: float) -> Ffrls:
        if self._ffrls is None:
            values = rc_kernels.branch_values(self._nominal, float(self.x[0]))
            self._ffrls = Ffrls(FfrlsConfig(
                sample_time_s=dt_s, initial_r0_ohm=values[0], initial_rp_ohm=values[1],
                initial_cp_f=values[2], forgetting=self.forgetting,
                excitation_current_a=self.excitation_current_a))
        return self._ffrls

    def step(self, dt_s: float, current_a: float, voltage_v: float,
             output_current_a: float | None = None) -> StepResult:
        """The EKF step, then one identification sample; accepted values retune the filter."""
        result = super().step(dt_s, current_a, voltage_v, output_current_a)
        if not dt_s > 0:
            return result
        identifier = self._identifier(float(dt_s))
        self._t_s += float(dt_s)
        i_out = float(current_a if output_current_a is None else output_current_a)
        s = float(self.x[0])
        ocv = float(rc_kernels.ocv(self._params, s))
        found = identifier.update(self._t_s, i_out, float(voltage_v), ocv)
        self.last_identification = found
        if found.accepted:
            rc_kernels.retune(self._nominal, self._params, s, found.r0_ohm, (found.rp_ohm,),
                              (found.cp_f,))
        return result
