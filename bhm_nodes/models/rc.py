"""The RC-circuit model with N branches: Thevenin (N = 1) and dual polarization (N = 2).

State `[soc, v_1, ..., v_N]`: `v = OCV(soc) - r0(soc) i - sum_j v_j`,
`dv_j/dt = -v_j / (r_j c_j) + i / c_j`, `dsoc/dt = -eta i / Q`. Each branch is advanced by its
exact zero-order-hold solution with its parameters at the step's starting SOC, so the step stays
accurate at the 1 s sample times of a drone log even for time constants of a few seconds.
Parameters are numbers or tables over `soc_breakpoints` (linear interpolation, clamped at the
ends; one value is a constant), at the level of the battery the model describes (pack values
for a pack; `bhm_nodes.core.battery` scales cells to packs). The kernels are in
`bhm_nodes.models.rc_kernels`; the equations in docs/equations.md (RC-circuit models).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.models import rc_kernels, tables
from bhm_nodes.models.base import CompiledModel, SECONDS_PER_HOUR
from bhm_nodes.models.ocv import OcvCurve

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
    if not 0.5 <= value <= 1.0:
        msg = f'coulombic_efficiency must be in [0.5, 1], got {value!r}'
        raise ValueError(msg)


def check_positive(**values: float) -> None:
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


class _RcModel(CompiledModel):
    """What the RC models share: the state's first component is the SOC."""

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

    def branch_time_constants_s(self, soc: ArrayLike) -> tuple[FloatArray, ...]:
        """`r_j c_j` of each branch at `soc`, s."""
        n = int(self.params[1])
        return tuple(self._table(j, soc) * self._table(n + j, soc) for j in range(1, n + 1))

@dataclass(frozen=True)
class TheveninModel(_RcModel):
    """Thevenin 1RC model: state `[soc, up_v]`, `v = OCV(soc) - r0 i - up`.

    `r0_ohm`, `rp_ohm` and `cp_f` are numbers, or tuples of values at the SOCs
    `soc_breakpoints` (a 1-tuple is a constant).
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
    _params: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('r0_ohm', 'rp_ohm', 'cp_f'):
            value = getattr(self, label)
            if isinstance(value, list):  # keep the dataclass hashable
                object.__setattr__(self, label, tuple(value))
        if isinstance(self.soc_breakpoints, list):
            object.__setattr__(self, 'soc_breakpoints', tuple(self.soc_breakpoints))
        check_positive(capacity_ah=self.capacity_ah)
        check_efficiency(self.coulombic_efficiency)
        self._set_params(pack(
            self.ocv, self.capacity_ah * SECONDS_PER_HOUR, self.coulombic_efficiency,
            self.soc_breakpoints, _as_tuple(self.r0_ohm),
            ((_as_tuple(self.rp_ohm), _as_tuple(self.cp_f)),), ('r0_ohm', 'rp_ohm', 'cp_f')))

    @property
    def tau_s(self) -> float:
        """Time constant of the RC branch, s (constant parameters only)."""
        if np.size(self.rp_ohm) > 1 or np.size(self.cp_f) > 1:
            msg = 'tau_s depends on SOC for tabulated rp_ohm/cp_f; use time_constant_s(soc)'
            raise ValueError(msg)
        return float(np.ravel(self.rp_ohm)[0] * np.ravel(self.cp_f)[0])

    def time_constant_s(self, soc: ArrayLike) -> FloatArray:
        """Time constant `rp*cp` of the RC branch at `soc`, s."""
        return self.branch_time_constants_s(soc)[0]


@dataclass(frozen=True)
class Rc2Model(_RcModel):
    """Dual polarization 2RC model: state `[soc, v1_v, v2_v]`,
    `v = OCV(soc) - r0(soc) i - v1 - v2`.

    The parameters are tables over `soc_breakpoints`, each of the same length as the
    breakpoints or of length 1 for a constant (`soc_breakpoints` may then be empty).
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
    _params: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for label in ('soc_breakpoints', 'r0_ohm', 'r1_ohm', 'c1_f', 'r2_ohm', 'c2_f'):
            object.__setattr__(self, label, _as_tuple(getattr(self, label)))
        check_positive(capacity_ah=self.capacity_ah)
        check_efficiency(self.coulombic_efficiency)
        self._set_params(pack(
            self.ocv, self.capacity_ah * SECONDS_PER_HOUR, self.coulombic_efficiency,
            self.soc_breakpoints, self.r0_ohm,
            ((self.r1_ohm, self.c1_f), (self.r2_ohm, self.c2_f)),
            ('r0_ohm', 'r1_ohm', 'c1_f', 'r2_ohm', 'c2_f')))

    @classmethod
    def from_time_constants(cls, ocv: OcvCurve, capacity_ah: float, *,
                            soc_breakpoints: tuple[float, ...] = (),
                            r0_ohm: float | tuple[float, ...],
                            r1_ohm: float | tuple[float, ...],
                            tau1_s: float | tuple[float, ...],
                            r2_ohm: float | tuple[float, ...],
                            tau2_s: float | tuple[float, ...],
                            coulombic_efficiency: float = 1.0) -> Rc2Model:
        """Build the model from time constants `tau_j = r_j * c_j`."""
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

    def time_constants_s(self, soc: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Return `(r1*c1, r2*c2)` at `soc`, s."""
        tau1, tau2 = self.branch_time_constants_s(soc)
        return tau1, tau2
