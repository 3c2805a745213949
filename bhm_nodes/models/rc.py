"""The RC-circuit model with N branches: Thevenin (N = 1) and dual polarization (N = 2).

State `[soc, v_1, ..., v_N]`: `v = OCV(soc) - r0(soc) i - sum_j v_j`,
`dv_j/dt = -v_j / (r_j c_j) + i / c_j`, `dsoc/dt = -eta i / Q`. Each branch is advanced by its
exact zero-order-hold solution with its parameters at the step's starting SOC, so the step stays
accurate at the 1 s sample times of a drone log even for time constants of a few seconds.
Parameters are numbers or tables over `soc_breakpoints` (linear interpolation, clamped at the
ends; one value is a constant), at the level of the battery the model describes (pack values
for a pack; `RC_SCHEMAS` says how a battery file writes them and scales a cell to a pack).
The kernels are in `bhm_nodes.models.rc_kernels`; the equations in docs/equations.md
(RC-circuit models).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.config.schema import (choice, mapping, number, numbers, reject_unknown, require,
                                     SchemaError)
from bhm_nodes.models import rc_kernels, tables
from bhm_nodes.models.base import CompiledModel, SECONDS_PER_HOUR
from bhm_nodes.models.ocv import OcvCurve, PolynomialOcv, TableOcv
from bhm_nodes.models.schema import LEVELS, ModelSchema, ModelValues, Parameter, SCALINGS, Value

FloatArray = NDArray[np.float64]


def _as_tuple(value: float | tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """Return a parameter given as a number or a sequence of numbers as a tuple of floats."""
    if isinstance(value, (tuple, list)):
        return tuple(float(v) for v in value)
    return (float(value),)


def _check_breakpoints(breakpoints: tuple[float, ...]) -> FloatArray:
    bp = np.asarray(breakpoints, dtype=float)
    if bp.ndim != 1:
        msg = f'soc_breakpoints must be a flat sequence of SOC values, got shape {bp.shape}'
        raise ValueError(msg)
    if not np.all(np.isfinite(bp)) or np.any(bp < 0.0) or np.any(bp > 1.0):
        msg = f'soc_breakpoints must be SOC fractions in [0, 1], got {breakpoints}'
        raise ValueError(msg)
    if np.any(np.diff(bp) <= 0):
        msg = f'soc_breakpoints must increase strictly, got {breakpoints}'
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


def check_efficiency(value: float) -> None:
    """Refuse a coulombic efficiency outside [0.5, 1]."""
    if not 0.5 <= value <= 1.0:
        msg = f'coulombic_efficiency must be in [0.5, 1], got {value!r}'
        raise ValueError(msg)


def check_positive(**values: float) -> None:
    """Refuse any value that is not a positive finite number (named by its keyword)."""
    for label, value in values.items():
        if not (math.isfinite(value) and value > 0):
            msg = f'{label} must be a positive finite number, got {value!r}'
            raise ValueError(msg)


def pack(ocv: OcvCurve, capacity_c: float, coulombic_efficiency: float,
         breakpoints: tuple[float, ...] | None, r0: tuple[float, ...],
         branches: tuple[tuple[tuple[float, ...], tuple[float, ...]], ...],
         labels: tuple[str, ...]) -> FloatArray:
    """The parameter vector of `rc_kernels` (validated; `labels` name r0 and each r_j, c_j)."""
    bp = np.zeros(0) if not breakpoints else _check_breakpoints(breakpoints)
    k = max(bp.size, 1)
    raw = [r0] + [rj for rj, _ in branches] + [cj for _, cj in branches]
    order = [labels[0]] + list(labels[1::2]) + list(labels[2::2])
    rows = []
    for label, values in zip(order, raw):
        arr = _check_table(label, values, bp.size)
        rows.append(np.full(k, arr[0]) if arr.size == 1 else arr)
    if k == 1:                       # constants: every table is its one value
        rows = [row[:1] for row in rows]
    block = getattr(ocv, 'pack', None)
    if block is None:
        msg = f'the OCV curve {type(ocv).__name__} cannot be compiled (it has no pack())'
        raise TypeError(msg)
    offset = rc_kernels.HEADER + k * (1 + len(rows))
    header = [rc_kernels.KIND, len(branches), capacity_c, coulombic_efficiency, k, offset, 0, 0]
    return np.concatenate([header, bp if bp.size else [0.0], *rows, block()]).astype(float)



# Names of the model by its number of branches (the battery file's `model.type`).
TYPE_NAMES = {1: 'thevenin', 2: 'rc2'}


@dataclass(frozen=True)
class RcModel(CompiledModel):
    """RC-circuit model with `N = len(r_ohm)` branches: state `[soc, v1_v, ..., vN_v]`,
    `v = OCV(soc) - r0(soc) i - sum_j v_j`.

    `r0_ohm` and each branch's `r_ohm[j]`, `c_f[j]` are tables over `soc_breakpoints`, each of
    the same length as the breakpoints or of length 1 for a constant (`soc_breakpoints` may
    then be empty). `from_parameters` builds it from the battery file's names (`r1_ohm`,
    `c1_f`, ...).
    """

    ocv: OcvCurve
    capacity_ah: float
    r0_ohm: tuple[float, ...]
    r_ohm: tuple[tuple[float, ...], ...]
    c_f: tuple[tuple[float, ...], ...]
    soc_breakpoints: tuple[float, ...] = ()
    coulombic_efficiency: float = 1.0
    _params: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'r0_ohm', _as_tuple(self.r0_ohm))
        object.__setattr__(self, 'r_ohm', tuple(_as_tuple(r) for r in self.r_ohm))
        object.__setattr__(self, 'c_f', tuple(_as_tuple(c) for c in self.c_f))
        object.__setattr__(self, 'soc_breakpoints', _as_tuple(self.soc_breakpoints or ()))
        if all(len(t) == 1 for t in (self.r0_ohm, *self.r_ohm, *self.c_f)):
            object.__setattr__(self, 'soc_breakpoints', ())     # constants: no SOC tables
        if not self.r_ohm or len(self.r_ohm) != len(self.c_f):
            msg = (f'an RC model needs one r_ohm and one c_f per branch (at least one), got '
                   f'{len(self.r_ohm)} and {len(self.c_f)}')
            raise ValueError(msg)
        check_positive(capacity_ah=self.capacity_ah)
        check_efficiency(self.coulombic_efficiency)
        n = len(self.r_ohm)
        labels = ('r0_ohm',) + tuple(f'{x}{j}_{u}' for j in range(1, n + 1)
                                     for x, u in (('r', 'ohm'), ('c', 'f')))
        self._set_params(pack(
            self.ocv, self.capacity_ah * SECONDS_PER_HOUR, self.coulombic_efficiency,
            self.soc_breakpoints, self.r0_ohm, tuple(zip(self.r_ohm, self.c_f)), labels))

    @classmethod
    def from_parameters(cls, *, ocv: OcvCurve, capacity_ah: float,
                        r0_ohm: float | tuple[float, ...],
                        soc_breakpoints: tuple[float, ...] = (),
                        coulombic_efficiency: float = 1.0,
                        **branches: float | tuple[float, ...]) -> RcModel:
        """Build the model from the battery file's names: `r1_ohm, c1_f, r2_ohm, c2_f, ...`."""
        n = len(branches) // 2
        expected = {f'{x}{j}_{u}' for j in range(1, n + 1) for x, u in (('r', 'ohm'), ('c', 'f'))}
        if len(branches) % 2 or set(branches) != expected:
            msg = (f'give r_j_ohm and c_j_f for each branch j = 1..N (r1_ohm, c1_f, ...), got '
                   f'{sorted(branches)}')
            raise TypeError(msg)
        return cls(ocv=ocv, capacity_ah=capacity_ah, r0_ohm=_as_tuple(r0_ohm),
                   r_ohm=tuple(_as_tuple(branches[f'r{j}_ohm']) for j in range(1, n + 1)),
                   c_f=tuple(_as_tuple(branches[f'c{j}_f']) for j in range(1, n + 1)),
                   soc_breakpoints=soc_breakpoints, coulombic_efficiency=coulombic_efficiency)

    @classmethod
    def from_time_constants(cls, *, ocv: OcvCurve, capacity_ah: float,
                            r0_ohm: float | tuple[float, ...],
                            r_ohm: tuple[float | tuple[float, ...], ...],
                            tau_s: tuple[float | tuple[float, ...], ...],
                            soc_breakpoints: tuple[float, ...] = (),
                            coulombic_efficiency: float = 1.0) -> RcModel:
        """Build the model from each branch's resistance and time constant `tau_j = r_j c_j`."""
        if len(r_ohm) != len(tau_s):
            msg = f'give one time constant per branch: {len(r_ohm)} r_ohm, {len(tau_s)} tau_s'
            raise ValueError(msg)
        capacitances = []
        for j, (r, t) in enumerate(zip(r_ohm, tau_s), start=1):
            r_arr = np.asarray(_as_tuple(r), dtype=float)
            t_arr = np.asarray(_as_tuple(t), dtype=float)
            if r_arr.size != t_arr.size and 1 not in (r_arr.size, t_arr.size):
                msg = (f'r{j}_ohm has {r_arr.size} values but tau{j}_s has {t_arr.size}: give '
                       'one value or one per SOC breakpoint')
                raise ValueError(msg)
            capacitances.append(tuple(np.atleast_1d(t_arr / r_arr).tolist()))
        return cls(ocv=ocv, capacity_ah=capacity_ah, r0_ohm=_as_tuple(r0_ohm),
                   r_ohm=tuple(_as_tuple(r) for r in r_ohm), c_f=tuple(capacitances),
                   soc_breakpoints=soc_breakpoints, coulombic_efficiency=coulombic_efficiency)

    @property
    def n_branches(self) -> int:
        """Number of RC branches `N`."""
        return len(self.r_ohm)

    @property
    def name(self) -> str:
        """`thevenin` (N = 1), `rc2` (N = 2), else `rcN`."""
        return TYPE_NAMES.get(self.n_branches, f'rc{self.n_branches}')

    @property
    def state_names(self) -> tuple[str, ...]:
        """`('soc', 'v1_v', ..., 'vN_v')`."""
        return ('soc',) + tuple(f'v{j}_v' for j in range(1, self.n_branches + 1))

    def parameters(self) -> dict[str, tuple[float, ...]]:
        """The tables by the battery file's names: `r0_ohm, r1_ohm, c1_f, r2_ohm, ...`."""
        out = {'r0_ohm': self.r0_ohm}
        for j, (r, c) in enumerate(zip(self.r_ohm, self.c_f), start=1):
            out[f'r{j}_ohm'] = r
            out[f'c{j}_f'] = c
        return out

    def initial_state(self, soc: ArrayLike) -> FloatArray:
        """Return the rested state at `soc`: `[soc, 0, ...]`."""
        s = np.asarray(soc, dtype=float)
        out = np.zeros(s.shape + (self.n_states,))
        out[..., 0] = s
        return out

    def _table(self, which: int, soc: ArrayLike) -> FloatArray:
        """Table `which` (0 = r0, 1..N = r_j, N+1..2N = c_j) at each SOC."""
        p = self.params
        k = int(p[4])
        s = np.asarray(soc, dtype=float)
        flat = np.ascontiguousarray(s.ravel())
        out = np.empty(flat.shape)
        tables.values(p, rc_kernels.HEADER, rc_kernels.HEADER + k * (which + 1), k, flat, out)
        return out.reshape(s.shape)

    def resistance_ohm(self, soc: ArrayLike) -> FloatArray:
        """Ohmic resistance `r0` at `soc`."""
        return self._table(0, soc)

    def time_constants_s(self, soc: ArrayLike) -> tuple[FloatArray, ...]:
        """`r_j c_j` of each branch at `soc`, s."""
        n = self.n_branches
        return tuple(self._table(j, soc) * self._table(n + j, soc) for j in range(1, n + 1))


# --- the battery file ---------------------------------------------------------------------------

def _ocv(section: Any, series: int) -> OcvCurve:
    kind = choice(mapping(section, 'ocv'), 'type', 'ocv', ('polynomial', 'table'))
    reject_unknown(section, ('type', 'level') + (('coefficients',) if kind == 'polynomial'
                                                 else ('soc', 'voltage_v')), 'ocv')
    level = choice(section, 'level', 'ocv', LEVELS, default='cell')
    scale = float(series) if level == 'cell' else 1.0
    try:
        if kind == 'polynomial':
            return PolynomialOcv(numbers(section, 'coefficients', 'ocv'), scale=scale)
        return TableOcv(numbers(section, 'soc', 'ocv'), numbers(section, 'voltage_v', 'ocv'),
                        scale=scale)
    except SchemaError:
        raise
    except ValueError as err:
        msg = f'ocv: {err}'
        raise SchemaError(msg) from err


def _ocv_section(curve: OcvCurve, series: int) -> dict[str, Any]:
    """The `ocv:` section of `curve` (per cell when its scale is the cells in series)."""
    scale = float(getattr(curve, 'scale', 1.0))
    level, factor = ('cell', 1.0) if scale == series else ('pack', scale)
    if isinstance(curve, PolynomialOcv):
        return {'type': 'polynomial', 'level': level,
                'coefficients': [c * factor for c in curve.coefficients]}
    if isinstance(curve, TableOcv):
        return {'type': 'table', 'level': level, 'soc': list(curve.soc),
                'voltage_v': [v * factor for v in curve.voltage_v]}
    msg = f'an OCV curve {type(curve).__name__} cannot be written to a battery file'
    raise TypeError(msg)


def _build(read: ModelValues) -> RcModel:
    battery = read.battery
    capacity_ah = number(battery, 'capacity_ah', 'battery', positive=True)
    # The capacity is at the model's level unless `capacity_level` says otherwise.
    if choice(battery, 'capacity_level', 'battery', LEVELS, default=read.level) == 'cell':
        capacity_ah *= SCALINGS['charge'](read.series, read.parallel)
    ocv = _ocv(require(battery, 'ocv', 'battery'), read.series)
    return RcModel.from_parameters(
        ocv=ocv, capacity_ah=capacity_ah, soc_breakpoints=read.breakpoints,
        coulombic_efficiency=number(battery, 'coulombic_efficiency', 'battery', default=1.0),
        **{key: _as_tuple(value) for key, value in read.values.items()})


def _export(model: RcModel, level: str, series: int,
            parallel: int) -> tuple[dict[str, Value], tuple[float, ...], dict[str, Any]]:
    def plain(t: tuple[float, ...]) -> Value:
        return t[0] if len(t) == 1 else t
    values = {key: plain(t) for key, t in model.parameters().items()}
    factor = SCALINGS['charge'](series, parallel) if level == 'cell' else 1.0
    battery = {'capacity_ah': model.capacity_ah / factor, 'capacity_level': level,
               'coulombic_efficiency': model.coulombic_efficiency,
               'ocv': _ocv_section(model.ocv, series)}
    return values, model.soc_breakpoints, battery


def _schema(n: int) -> ModelSchema:
    params = [Parameter('r0_ohm', 'Ohm', 'resistance', table=True)]
    for j in range(1, n + 1):
        # The Thevenin model's branch was written `rp_ohm`, `cp_f` in earlier battery files.
        params.append(Parameter(f'r{j}_ohm', 'Ohm', 'resistance', table=True,
                                aliases=('rp_ohm',) if n == 1 else ()))
        params.append(Parameter(f'c{j}_f', 'F', 'capacitance', table=True,
                                aliases=('cp_f',) if n == 1 else ()))
    return ModelSchema(
        type=TYPE_NAMES[n], parameters=tuple(params),
        build=_build, export=_export,
        battery_keys=('capacity_ah', 'capacity_level', 'coulombic_efficiency', 'ocv'))


RC_SCHEMAS = tuple(_schema(n) for n in sorted(TYPE_NAMES))
