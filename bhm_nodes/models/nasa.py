"""NASA's Edge-540T 3-capacitor equivalent circuit (see docs/equations.md, NASA circuit).

State `[qb_c, qcp_c, qcs_c]`: the charges in `Cb`, `Ccp`, `Cs`; `soc = 1 - (qmax - qb)/cmax`.
The terminal voltage has no instantaneous ohmic term (`source_and_resistance` gives `r = 0`):
the `Rs, Cs` pair gives the fast drop. A step holds the parasitic current `v/Rp` at its
start-of-step value and advances each branch by its exact exponential solution with `Rcp`,
`Ccp` at the step's mid-point SOC. The SOC functions are evaluated at the SOC clipped to [0, 1]:
the model is identified only there. The kernels are in `bhm_nodes.models.nasa_kernels`;
`NASA_SCHEMA` says how a battery file writes the model and scales a cell to a pack.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.models import nasa_kernels
from bhm_nodes.models.base import CompiledModel, SECONDS_PER_HOUR
from bhm_nodes.models.rc import check_positive
from bhm_nodes.models.schema import ModelSchema, ModelValues, Parameter, Value

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class NasaCircuitModel(CompiledModel):
    """Edge-540T circuit: `Cb = ccb0 + ccb1 s + ccb2 s^2 + ccb3 s^3`,
    `Ccp = ccp0 + ccp1 exp(ccp2 s)`, `Rcp = rcp0 + rcp1 exp(rcp2 s)`;
    `v = qb/Cb - qcp/Ccp - qcs/Cs`, `ib = i + v/Rp`, `dqb/dt = -ib`,
    `dqcp/dt = ib - qcp/(Rcp Ccp)`, `dqcs/dt = ib - qcs/(Rs Cs)`. Values are at the level of
    the battery the model describes.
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
    _params: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('qmax_c', 'cmax_c', 'ccb0_f', 'ccb1_f', 'ccb2_f', 'ccb3_f', 'rs_ohm',
                      'cs_f', 'rcp0_ohm', 'rcp1_ohm', 'rcp2', 'ccp0_f', 'ccp1_f', 'ccp2'):
            value = getattr(self, label)
            if isinstance(value, bool) or not math.isfinite(float(value)):
                msg = f'{label} must be a finite number, got {value!r}'
                raise ValueError(msg)
        check_positive(qmax_c=self.qmax_c, cmax_c=self.cmax_c, rs_ohm=self.rs_ohm,
                       cs_f=self.cs_f)
        if not self.rp_ohm > 0:  # math.inf is allowed: no self-discharge
            msg = f'rp_ohm must be > 0 (inf for no self-discharge), got {self.rp_ohm!r}'
            raise ValueError(msg)
        if self.cmax_c > self.qmax_c:
            msg = (f'cmax_c must not exceed qmax_c (qb = qmax - cmax >= 0 at SOC 0), got '
                   f'cmax_c={self.cmax_c!r}, qmax_c={self.qmax_c!r}')
            raise ValueError(msg)
        # A constant `Ccp` (ccp1 = 0, as ProgPy's BatteryCircuit) skips its exponential.
        constant = self.ccp1_f == 0.0 and self.ccp2 < 700.0
        self._set_params(np.array([
            nasa_kernels.KIND, self.qmax_c, self.cmax_c, self.ccb0_f, self.ccb1_f, self.ccb2_f,
            self.ccb3_f, float(constant), self.ccp0_f, self.ccp1_f, self.ccp2, self.cs_f,
            self.rp_ohm, self.rcp0_ohm, self.rcp1_ohm, self.rcp2, self.rs_ohm], dtype=float))
        grid = np.linspace(0.0, 1.0, 1001)
        coefficients = self.coefficients(grid)
        for column, (label, form) in enumerate((
                ('Cb', 'ccb0_f + ccb1_f s + ccb2_f s^2 + ccb3_f s^3'),
                ('Ccp', 'ccp0_f + ccp1_f exp(ccp2 s)'),
                ('Rcp', 'rcp0_ohm + rcp1_ohm exp(rcp2 s)'))):
            values = coefficients[:, column]
            if np.any(values <= 0):
                k = int(np.argmin(values))
                msg = (f'{label} = {form} must be > 0 for SOC in [0, 1], got {values[k]:.6g} '
                       f'at SOC {grid[k]:.3f}')
                raise ValueError(msg)
        if np.any(np.diff(self.open_circuit_voltage(grid)) <= 0):
            msg = 'the open-circuit voltage qb/Cb must increase strictly with SOC on [0, 1]'
            raise ValueError(msg)

    @property
    def capacity_ah(self) -> float:
        """Charge drawn from SOC 1 to SOC 0 (`cmax`), Ah."""
        return self.cmax_c / SECONDS_PER_HOUR

    def coefficients(self, soc: ArrayLike) -> FloatArray:
        """`(Cb, Ccp, Rcp)` at each SOC (clipped to [0, 1]), shape `(..., 3)`."""
        s = np.asarray(soc, dtype=float)
        flat = np.ascontiguousarray(s.ravel())
        out = np.empty((flat.size, 3))
        nasa_kernels.coefficients_rows(self.params, flat, out)
        return out.reshape(s.shape + (3,))

    def open_circuit_voltage(self, soc: ArrayLike) -> FloatArray:
        """Rested terminal voltage `qb/Cb` at `soc`, V."""
        return self.voltage(self.initial_state(soc), 0.0)

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state at `soc`: `[qmax - cmax (1 - soc), 0, 0]`."""
        s = np.asarray(soc, dtype=float)
        return np.stack([self.qmax_c - self.cmax_c * (1.0 - s), np.zeros_like(s),
                         np.zeros_like(s)], axis=-1)


# The cell-to-pack scaling keeps every capacitor voltage x Ns and every time constant: charges
# x Np, capacitances x Np/Ns, resistances x Ns/Np, the exponents on SOC unchanged.
_PARAMETERS = (
    Parameter('qmax_c', 'C', 'charge'),
    Parameter('cmax_c', 'C', 'charge'),
    Parameter('ccb0_f', 'F', 'capacitance', positive=False),
    Parameter('ccb1_f', 'F', 'capacitance', positive=False),
    Parameter('ccb2_f', 'F', 'capacitance', positive=False),
    Parameter('ccb3_f', 'F', 'capacitance', positive=False),
    Parameter('rs_ohm', 'Ohm', 'resistance'),
    Parameter('cs_f', 'F', 'capacitance'),
    Parameter('rcp0_ohm', 'Ohm', 'resistance', positive=False),
    Parameter('rcp1_ohm', 'Ohm', 'resistance', positive=False),
    Parameter('rcp2', '1', 'none', positive=False),
    Parameter('ccp0_f', 'F', 'capacitance', positive=False),
    Parameter('ccp1_f', 'F', 'capacitance', positive=False),
    Parameter('ccp2', '1', 'none', positive=False),
    Parameter('rp_ohm', 'Ohm', 'resistance'),
)


def _build(read: ModelValues) -> NasaCircuitModel:
    return NasaCircuitModel(**{key: float(v) for key, v in read.values.items()})  # type: ignore


def _export(model: NasaCircuitModel, level: str, series: int,
            parallel: int) -> tuple[dict[str, Value], tuple[float, ...], dict[str, Any]]:
    values = {f.name: getattr(model, f.name) for f in fields(model) if f.init}
    return values, (), {}


NASA_SCHEMA = ModelSchema(
    type='nasa_circuit', parameters=_PARAMETERS, build=_build, export=_export,
    refused={'ocv': 'its open-circuit voltage is qb/Cb(soc) of the model section',
             'capacity_ah': 'its capacity is model.cmax_c',
             'capacity_level': 'its capacity is model.cmax_c',
             'coulombic_efficiency': 'the circuit has no efficiency parameter'})
