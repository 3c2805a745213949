"""Open-circuit voltage curves: a polynomial in SOC or a monotone table.

Both are defined per cell and scaled to the pack by the number of cells in series. Each gives the
voltage and its derivative with respect to SOC, element-wise over arrays of any shape, and the
same values for one SOC as plain floats (`voltage_at`, `slope_at`): the filters evaluate one
state per step, where numpy's per-call cost is far above the arithmetic.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.models import tables

FloatArray = NDArray[np.float64]


class OcvCurve(Protocol):
    """Open-circuit voltage of a cell (or pack) as a function of SOC in [0, 1]."""

    def voltage(self, soc: ArrayLike) -> FloatArray:
        """Return the OCV in volts, element-wise."""

    def slope(self, soc: ArrayLike) -> FloatArray:
        """Return dOCV/dSOC in volts per unit SOC, element-wise."""

    def soc_from_voltage(self, voltage_v: ArrayLike) -> FloatArray:
        """Return the SOC whose OCV is `voltage_v`, clipped to [0, 1]."""


class ScalarOcvCurve(OcvCurve, Protocol):
    """An `OcvCurve` that also evaluates one SOC on plain floats (optional for a curve)."""

    def voltage_at(self, soc: float) -> float:
        """Return `float(voltage(soc))` for one SOC."""

    def slope_at(self, soc: float) -> float:
        """Return `float(slope(soc))` for one SOC."""


# --- compiled evaluation ------------------------------------------------------------------------
# A curve is a block of a parameter vector: p[o] form (0 polynomial, 1 table), p[o+1] m,
# p[o+2] scale, then the polynomial's m coefficients of the voltage and m-1 of its slope
# (Horner order, highest power first, scaled), or the table's m SOC knots and m voltages per
# cell (times the scale). `pack()` of a curve builds it.

POLYNOMIAL, TABLE = 0.0, 1.0
_JIT = dict(cache=True, nogil=True, error_model='numpy')


@numba.njit(**_JIT)
def value_at(p, o, s):
    """OCV at SOC `s` of the curve at `p[o:]` (clamped to the curve's range; NaN passes)."""
    m = int(p[o + 1])
    if p[o] == POLYNOMIAL:
        sc = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        return tables.horner(p, o + 3, m, sc)
    return tables.value(p, o + 3, o + 3 + m, m, s) * p[o + 2]


@numba.njit(**_JIT)
def slope_at(p, o, s):
    """dOCV/dsoc at `s` of the curve at `p[o:]` (zero outside the curve's range)."""
    m = int(p[o + 1])
    if p[o] == POLYNOMIAL:
        if 0.0 <= s <= 1.0:
            return tables.horner(p, o + 3 + m, m - 1, s)
        return 0.0
    return tables.slope(p, o + 3, o + 3 + m, m, s) * p[o + 2]


@numba.njit(**_JIT)
def _values(p, s, out, slope):
    for k in range(s.shape[0]):
        out[k] = slope_at(p, 0, s[k]) if slope else value_at(p, 0, s[k])


def _evaluate(block: FloatArray, soc: ArrayLike, slope: bool) -> FloatArray:
    s = np.asarray(soc, dtype=float)
    flat = np.ascontiguousarray(s.ravel())
    out = np.empty(flat.shape)
    _values(block, flat, out, slope)
    return out.reshape(s.shape)


def _invert_monotone(curve: OcvCurve, voltage_v: ArrayLike) -> FloatArray:
    grid = np.linspace(0.0, 1.0, 2001)
    values = curve.voltage(grid)
    # Monotone increasing by construction (checked when the curve is built).
    return np.interp(np.asarray(voltage_v, dtype=float), values, grid)


class _CompiledCurve:
    """Evaluation of a curve through its packed block (`pack`), shared by the two forms."""

    _block: FloatArray

    def pack(self) -> FloatArray:
        """The curve's block for a model's parameter vector (see the layout above)."""
        return self._block

    def voltage(self, soc: ArrayLike) -> FloatArray:
        """Return the OCV in volts, element-wise (clamped outside the curve's range)."""
        return _evaluate(self._block, soc, False)

    def slope(self, soc: ArrayLike) -> FloatArray:
        """Return dOCV/dSOC, element-wise (zero outside the curve's range)."""
        return _evaluate(self._block, soc, True)

    def voltage_at(self, soc: float) -> float:
        """Return `float(voltage(soc))` for one SOC."""
        return float(value_at(self._block, 0, float(soc)))

    def slope_at(self, soc: float) -> float:
        """Return `float(slope(soc))` for one SOC."""
        return float(slope_at(self._block, 0, float(soc)))


@dataclass(frozen=True)
class PolynomialOcv(_CompiledCurve):
    """OCV(s) = scale * (k0 + k1 s + ... + kn s^n), clamped outside [0, 1].

    `coefficients` are in increasing order of power; `scale` is the number of cells in series
    when the coefficients are per cell.
    """

    coefficients: tuple[float, ...]
    scale: float = 1.0
    _block: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.coefficients) < 2:
            msg = f'OCV polynomial needs at least 2 coefficients, got {len(self.coefficients)}'
            raise ValueError(msg)
        if not np.all(np.isfinite(self.coefficients)) or not np.isfinite(self.scale):
            msg = f'OCV coefficients must be finite, got {self.coefficients}'
            raise ValueError(msg)
        if self.scale <= 0:
            msg = f'OCV scale must be positive, got {self.scale}'
            raise ValueError(msg)
        poly = np.polynomial.Polynomial(np.asarray(self.coefficients, dtype=float) * self.scale)
        coef = poly.coef[::-1]
        dcoef = poly.deriv().coef[::-1]
        object.__setattr__(self, '_block', np.concatenate(
            [[POLYNOMIAL, coef.size, self.scale], coef, dcoef]).astype(float))
        grid = np.linspace(0.0, 1.0, 1001)
        if np.any(np.diff(poly(grid)) <= 0):
            msg = 'OCV polynomial must increase strictly with SOC on [0, 1]'
            raise ValueError(msg)

    def soc_from_voltage(self, voltage_v: ArrayLike) -> FloatArray:
        """Return the SOC whose OCV is `voltage_v`, clipped to [0, 1]."""
        return _invert_monotone(self, voltage_v)

@dataclass(frozen=True)
class TableOcv(_CompiledCurve):
    """OCV by linear interpolation in a strictly increasing table, clamped at the ends."""

    soc: tuple[float, ...]
    voltage_v: tuple[float, ...]
    scale: float = 1.0
    _block: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        s = np.asarray(self.soc, dtype=float)
        v = np.asarray(self.voltage_v, dtype=float)
        if s.shape != v.shape or s.size < 2:
            msg = (f'OCV table needs matching soc and voltage lists of length >= 2, got '
                   f'{s.size} and {v.size}')
            raise ValueError(msg)
        if np.any(np.diff(s) <= 0) or np.any(np.diff(v) <= 0):
            msg = 'OCV table must be strictly increasing in both soc and voltage'
            raise ValueError(msg)
        if s[0] > 0.0 or s[-1] < 1.0:
            msg = f'OCV table must cover SOC 0..1, covers {s[0]}..{s[-1]}'
            raise ValueError(msg)
        object.__setattr__(self, '_block', np.concatenate(
            [[TABLE, s.size, self.scale], s, v]).astype(float))

    def soc_from_voltage(self, voltage_v: ArrayLike) -> FloatArray:
        """Return the SOC whose OCV is `voltage_v`, clipped to the table."""
        v = np.asarray(self.voltage_v, dtype=float) * self.scale
        return np.interp(np.asarray(voltage_v, dtype=float), v, np.asarray(self.soc, dtype=float))
