"""Electrical power of a multirotor flight, leg by leg (energy model: docs/equations.md).

Hover and climb from momentum theory, `P = (m g)^1.5 / sqrt(2 rho A) / eta` (plus the climb
power `m g v_z / eta`); cruise from paper 000 eq 1, `P[kW] = m v[km/h] / (370 eta r) + P_elec`,
floored at a fraction of hover power (a multirotor never flies for less than it takes to stay up).
Turbulence and pilot input are an Ornstein-Uhlenbeck multiplier on the power.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

G = 9.80665
RHO_AIR = 1.225


@dataclass(frozen=True)
class Multirotor:
    """A multirotor's mass, rotors and efficiencies."""

    mass_kg: float = 4.2
    rotor_count: int = 4
    rotor_diameter_m: float = 0.38
    efficiency: float = 0.62          # electrical to induced power (figure of merit x drives)
    lift_to_drag: float = 3.0          # paper 000's r
    electronics_w: float = 25.0

    def hover_power_w(self, payload_kg: float = 0.0) -> float:
        """Momentum-theory hover power."""
        area = self.rotor_count * math.pi * (self.rotor_diameter_m / 2.0) ** 2
        weight = (self.mass_kg + payload_kg) * G
        return weight ** 1.5 / math.sqrt(2.0 * RHO_AIR * area) / self.efficiency + self.electronics_w

    def climb_power_w(self, climb_rate_mps: float, payload_kg: float = 0.0) -> float:
        """Hover power plus the work against gravity."""
        weight = (self.mass_kg + payload_kg) * G
        return self.hover_power_w(payload_kg) + weight * climb_rate_mps / self.efficiency

    def cruise_power_w(self, speed_mps: float, payload_kg: float = 0.0) -> float:
        """Paper 000 eq 1 (speed in km/h, power in kW), floored at 85 % of hover power."""
        speed_kmh = speed_mps * 3.6
        eq1_kw = ((self.mass_kg + payload_kg) * speed_kmh
                  / (370.0 * self.efficiency * self.lift_to_drag) + self.electronics_w / 1000.0)
        return max(1000.0 * eq1_kw, 0.85 * self.hover_power_w(payload_kg))


def power_profile(legs: list[tuple[float, float]], dt_s: float, *, total_s: float,
                  turbulence: float = 0.05, tau_s: float = 3.0,
                  rng: np.random.Generator) -> FloatArray:
    """Return the power every `dt_s` for `total_s`: the legs in order, the last one repeated.

    `legs` are `(duration_s, power_w)`; leg changes ramp over 2 s (rotor and attitude dynamics);
    `turbulence` is the standard deviation of the multiplicative Ornstein-Uhlenbeck noise.
    """
    n = int(round(total_s / dt_s))
    t = np.arange(n) * dt_s
    ends = np.cumsum([d for d, _ in legs])
    powers = np.array([p for _, p in legs])
    idx = np.minimum(np.searchsorted(ends, t, side='right'), len(legs) - 1)
    base = powers[idx]
    ramp = max(1, int(round(2.0 / dt_s)))
    base = np.convolve(np.pad(base, (ramp - 1, 0), mode='edge'), np.ones(ramp) / ramp, 'valid')
    a = math.exp(-dt_s / tau_s)
    noise = np.empty(n)
    level = 0.0
    scale = turbulence * math.sqrt(1.0 - a * a)
    for k, w in enumerate(rng.standard_normal(n)):
        level = a * level + scale * w
        noise[k] = level
    return base * (1.0 + noise)
