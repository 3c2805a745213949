"""A detailed equivalent-circuit battery used as the simulated truth of the sample bags.

It is deliberately richer than, and different from, every estimator model of the product, so a
test against it is not a test of a model against itself:

- two RC branches (fast and slow) whose resistances grow at low SOC;
- an ohmic resistance that grows at low SOC plus a Butler-Volmer charge-transfer overpotential,
  `eta = Ns * (2RT/F) * asinh(i / (2 i0))`, so the instantaneous resistance falls with current;
- an OCV curve that is the nominal one plus a smooth deviation of a few millivolts per cell;
- a capacity a few percent below the nominal one.

The default resistances are chosen so that, at mid SOC and a 20 A drone current, the effective
ohmic resistance and the sum of the two polarization resistances are those of paper 000's
Table 3 (70 and 48 mOhm): the pack an identification at that operating point would describe.

The load is a power (a multirotor's load); the current is solved at every fine step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.models.ocv import OcvCurve

FloatArray = NDArray[np.float64]

_TWO_RT_OVER_F = 2.0 * 8.314462618 * 298.15 / 96485.33212   # V, at 25 degC


@dataclass(frozen=True)
class TruthCell:
    """Parameters of the truth pack (pack level; `series` only scales the overpotential)."""

    ocv: OcvCurve
    capacity_ah: float
    series: int
    r0_ohm: float = 0.062
    r0_low_soc_gain: float = 0.6      # r0 * (1 + gain * (1 - soc)^3)
    exchange_current_a: float = 40.0  # i0 of the Butler-Volmer term
    r1_ohm: float = 0.021
    tau1_s: float = 12.0
    r2_ohm: float = 0.023
    tau2_s: float = 240.0
    ocv_wiggle_v: float = 0.006       # per cell
    initial_soc: float = 1.0


def truth_ocv(cell: TruthCell, soc: FloatArray | float) -> FloatArray:
    """OCV of the truth: the nominal curve plus a smooth per-cell deviation."""
    s = np.clip(soc, 0.0, 1.0)
    return cell.ocv.voltage(s) + cell.series * cell.ocv_wiggle_v * np.sin(2.5 * math.pi * s)


def _overpotential(cell: TruthCell, current_a: FloatArray | float) -> FloatArray:
    return cell.series * _TWO_RT_OVER_F * np.arcsinh(
        np.asarray(current_a) / (2.0 * cell.exchange_current_a))


def simulate_power(cell: TruthCell, power_w: FloatArray, dt_s: float) -> dict[str, FloatArray]:
    """Simulate the truth under a power profile sampled every `dt_s` (discharge positive).

    Returns arrays `t_s, voltage_v, current_a, soc` of the same length as `power_w` (the state at
    the start of each step, with that step's current). Stops early (shorter arrays) if the power
    can no longer be delivered.
    """
    n = len(power_w)
    out = {k: np.empty(n) for k in ('t_s', 'voltage_v', 'current_a', 'soc')}
    soc, v1, v2 = cell.initial_soc, 0.0, 0.0
    q_c = cell.capacity_ah * 3600.0
    a1, a2 = math.exp(-dt_s / cell.tau1_s), math.exp(-dt_s / cell.tau2_s)
    current = power_w[0] / float(truth_ocv(cell, soc))
    for k in range(n):
        low = (1.0 - soc) ** 3
        r0 = cell.r0_ohm * (1.0 + cell.r0_low_soc_gain * low)
        e = float(truth_ocv(cell, soc)) - v1 - v2
        # Solve (e - r0 i - eta(i)) i = P by Newton iterations from the last current.
        for _ in range(6):
            eta = float(_overpotential(cell, current))
            deta = cell.series * _TWO_RT_OVER_F / math.sqrt(
                (2.0 * cell.exchange_current_a) ** 2 + current ** 2)
            v = e - r0 * current - eta
            g = v * current - power_w[k]
            dg = v - (r0 + deta) * current
            if dg <= 0:
                break
            current -= g / dg
        v = e - r0 * current - float(_overpotential(cell, current))
        if not (v > 0 and np.isfinite(current)):
            return {key: arr[:k] for key, arr in out.items()}
        out['t_s'][k], out['voltage_v'][k], out['current_a'][k], out['soc'][k] = (
            k * dt_s, v, current, soc)
        r1 = cell.r1_ohm * (1.0 + 0.8 * low)
        r2 = cell.r2_ohm * (1.0 + 0.5 * low)
        v1 = a1 * v1 + r1 * (1.0 - a1) * current
        v2 = a2 * v2 + r2 * (1.0 - a2) * current
        soc -= current * dt_s / q_c
    return out
