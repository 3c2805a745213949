"""Open-circuit voltage curves: the degree-6 polynomial of paper 000 (eq 5) or a monotone table.

Both are defined per cell and scaled to the pack by the number of cells in series. Each gives the
voltage and its derivative with respect to SOC, element-wise over arrays of any shape, and the
same values for one SOC as plain floats (`voltage_at`, `slope_at`): the filters evaluate one
state per step, where numpy's per-call cost is far above the arithmetic.
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


def _horner(coefficients: tuple[float, tuple[float, ...]],
            s: FloatArray | float) -> FloatArray | float:
    """Evaluate `c0 + c1 s + ... + cn s^n` with the operations of `numpy.polynomial.polyval`.

    `coefficients` is `(cn, (cn-1, ..., c0))`. `polyval` starts from `cn + s*0`; starting from
    `cn` gives the same values without the extra array (for the `s` in [0, 1] or NaN that the
    curves pass).
    """
    acc, rest = coefficients
    for c in rest:
        acc = c + acc * s
    return acc


def _horner_form(coefficients: tuple[float, ...]) -> tuple[float, tuple[float, ...]]:
    """`(cn, (cn-1, ..., c0))` of coefficients in increasing order of power, for `_horner`."""
    return coefficients[-1], tuple(reversed(coefficients[:-1]))


def interp_at(x: float, xp: tuple[float, ...], fp: tuple[float, ...],
              slopes: tuple[float, ...]) -> float:
    """`float(numpy.interp(x, xp, fp))` for one `x`, with numpy's arithmetic.

    `slopes[j]` must be `(fp[j+1] - fp[j]) / (xp[j+1] - xp[j])`; `xp` increasing.
    """
    if x != x:   # NaN
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[-1]:
        return fp[-1]
    j = bisect_right(xp, x) - 1
    if j == len(xp) - 1 or xp[j] == x:
        return fp[j]
    value = slopes[j] * (x - xp[j]) + fp[j]
    if value != value:   # as numpy: NaN one way (infinite slope), try the other
        value = slopes[j] * (x - xp[j + 1]) + fp[j + 1]
        if value != value and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


def segment_slope_at(x: float, xp: tuple[float, ...], slopes: tuple[float, ...]) -> float:
    """Slope of the segment of `xp` holding `x` (the end segments at the ends), 0 outside."""
    if not xp[0] <= x <= xp[-1]:
        return 0.0
    return slopes[min(max(bisect_right(xp, x) - 1, 0), len(slopes) - 1)]


def _invert_monotone(curve: OcvCurve, voltage_v: ArrayLike) -> FloatArray:
    grid = np.linspace(0.0, 1.0, 2001)
    values = curve.voltage(grid)
    # Monotone increasing by construction (checked when the curve is built).
    return np.interp(np.asarray(voltage_v, dtype=float), values, grid)


@dataclass(frozen=True)
class PolynomialOcv:
    """OCV(s) = scale * (k0 + k1 s + ... + kn s^n) (paper 000 eq 5), clamped outside [0, 1].

    `coefficients` are in increasing order of power; `scale` is the number of cells in series
    when the coefficients are per cell.
    """

    coefficients: tuple[float, ...]
    scale: float = 1.0
    _poly: np.polynomial.Polynomial = field(init=False, repr=False, compare=False)
    _deriv: np.polynomial.Polynomial = field(init=False, repr=False, compare=False)
    _coef: tuple[float, tuple[float, ...]] = field(init=False, repr=False, compare=False)
    _dcoef: tuple[float, tuple[float, ...]] = field(init=False, repr=False, compare=False)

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
        object.__setattr__(self, '_poly', poly)
        object.__setattr__(self, '_deriv', poly.deriv())
        # The very coefficients the Polynomial objects hold, for a Horner loop without their
        # per-call overhead (domain mapping, array conversions).
        object.__setattr__(self, '_coef', _horner_form(tuple(poly.coef.tolist())))
        object.__setattr__(self, '_dcoef', _horner_form(tuple(self._deriv.coef.tolist())))
        grid = np.linspace(0.0, 1.0, 1001)
        if np.any(np.diff(poly(grid)) <= 0):
            msg = 'OCV polynomial must increase strictly with SOC on [0, 1]'
            raise ValueError(msg)

    def voltage(self, soc: ArrayLike) -> FloatArray:
        """Return the OCV in volts; SOC outside [0, 1] is clamped."""
        s = np.minimum(np.maximum(np.asarray(soc, dtype=float), 0.0), 1.0)
        return np.asarray(_horner(self._coef, s), dtype=float)

    def slope(self, soc: ArrayLike) -> FloatArray:
        """Return dOCV/dSOC; zero outside [0, 1], where the curve is clamped."""
        s = np.asarray(soc, dtype=float)
        inside = (s >= 0.0) & (s <= 1.0)
        return np.where(inside, _horner(self._dcoef, np.minimum(np.maximum(s, 0.0), 1.0)), 0.0)

    def voltage_at(self, soc: float) -> float:
        """Return `float(voltage(soc))` for one SOC."""
        s = 0.0 if soc < 0.0 else 1.0 if soc > 1.0 else soc   # NaN passes, as with np.clip
        return float(_horner(self._coef, s))

    def slope_at(self, soc: float) -> float:
        """Return `float(slope(soc))` for one SOC."""
        return float(_horner(self._dcoef, soc)) if 0.0 <= soc <= 1.0 else 0.0

    def soc_from_voltage(self, voltage_v: ArrayLike) -> FloatArray:
        """Return the SOC whose OCV is `voltage_v`, clipped to [0, 1]."""
        return _invert_monotone(self, voltage_v)

    def fast_spec(self) -> tuple[object, ...]:
        """The curve for `bhm_nodes.core._fast_tracker`: its Horner coefficients."""
        return ('polynomial', (self._coef[0], *self._coef[1]), (self._dcoef[0], *self._dcoef[1]))


@dataclass(frozen=True)
class TableOcv:
    """OCV by linear interpolation in a strictly increasing table, clamped at the ends."""

    soc: tuple[float, ...]
    voltage_v: tuple[float, ...]
    scale: float = 1.0
    _soc: FloatArray = field(init=False, repr=False, compare=False)
    _volts: FloatArray = field(init=False, repr=False, compare=False)
    _slopes: FloatArray = field(init=False, repr=False, compare=False)
    _knots: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...],
                  tuple[float, ...]] = field(init=False, repr=False, compare=False)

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
        # Converted once here rather than at every call.
        slopes = np.diff(v) / np.diff(s) * self.scale
        object.__setattr__(self, '_soc', s)
        object.__setattr__(self, '_volts', v)
        object.__setattr__(self, '_slopes', slopes)
        object.__setattr__(self, '_knots', (
            tuple(s.tolist()), tuple(v.tolist()), tuple((np.diff(v) / np.diff(s)).tolist()),
            tuple(slopes.tolist())))

    def voltage(self, soc: ArrayLike) -> FloatArray:
        """Return the OCV in volts by linear interpolation."""
        return np.interp(np.asarray(soc, dtype=float), self._soc, self._volts) * self.scale

    def slope(self, soc: ArrayLike) -> FloatArray:
        """Return the slope of the segment holding each SOC (zero outside the table)."""
        s = np.asarray(soc, dtype=float)
        knots = self._soc
        slopes = self._slopes
        idx = np.clip(np.searchsorted(knots, s, side='right') - 1, 0, slopes.size - 1)
        inside = (s >= knots[0]) & (s <= knots[-1])
        return np.where(inside, slopes[idx], 0.0)

    def voltage_at(self, soc: float) -> float:
        """Return `float(voltage(soc))` for one SOC."""
        xp, fp, raw_slopes, _ = self._knots
        return interp_at(soc, xp, fp, raw_slopes) * self.scale

    def slope_at(self, soc: float) -> float:
        """Return `float(slope(soc))` for one SOC."""
        xp, _, _, slopes = self._knots
        return segment_slope_at(soc, xp, slopes)

    def soc_from_voltage(self, voltage_v: ArrayLike) -> FloatArray:
        """Return the SOC whose OCV is `voltage_v`, clipped to the table."""
        v = self._volts * self.scale
        return np.interp(np.asarray(voltage_v, dtype=float), v, self._soc)

    def fast_spec(self) -> tuple[object, ...]:
        """The curve for `bhm_nodes.core._fast_tracker`: its knots, slopes and scale."""
        return ('table', *self._knots, float(self.scale))
