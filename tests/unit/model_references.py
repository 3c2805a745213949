"""Shared pieces of the model tests: drone-like load profiles and fine-step ODE references.

The references integrate the continuous-time circuit equations of docs/equations.md, written here
again independently of `bhm_nodes.models`, with `scipy.integrate.solve_ivp` at tight
tolerances over each leg of constant current.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Legs:
    """A piecewise-constant load: `values[k]` held for `durations_s[k]` (whole seconds)."""

    durations_s: FloatArray
    values: FloatArray

    def sampled(self, dt_s: float) -> FloatArray:
        """The load of each step of length `dt_s` (the leg boundaries fall on the step grid)."""
        counts = np.rint(self.durations_s / dt_s).astype(int)
        return np.repeat(self.values, counts)


def drone_legs(rng: np.random.Generator, mean_current_a: float, charge_c: float) -> Legs:
    """A multirotor-like current profile drawing `charge_c` coulombs in total.

    A take-off burst, then legs of 10-90 s at 0.5-1.5 times the mean (hover, climb, cruise)
    and, one leg in ten, a near-zero leg (landing, a pause on the ground) that lets the
    polarization relax. Durations are whole seconds; the last leg is cut where the charge is
    reached.
    """
    durations = [30.0]
    values = [1.8 * mean_current_a]
    drawn = durations[0] * values[0]
    while drawn < charge_c:
        value = (0.02 if rng.random() < 0.1 else rng.uniform(0.5, 1.5)) * mean_current_a
        duration = float(rng.integers(10, 91))
        duration = min(duration, max(1.0, float(np.ceil((charge_c - drawn) / value))))
        durations.append(duration)
        values.append(value)
        drawn += duration * value
    return Legs(np.asarray(durations), np.asarray(values))


def integrate_legs(rhs: Callable[[float, FloatArray, float], FloatArray], y0: FloatArray,
                   legs: Legs, dt_s: float, *, rtol: float = 1e-11,
                   atol: float | FloatArray = 1e-12) -> FloatArray:
    """Integrate `dy/dt = rhs(t, y, i)` leg by leg; return the state at every multiple of `dt_s`.

    Returns shape `(N + 1, len(y0))`, row k at time `k * dt_s`.
    """
    out = [np.asarray(y0, dtype=float)]
    y = np.asarray(y0, dtype=float)
    for duration, current in zip(legs.durations_s, legs.values):
        n = int(round(duration / dt_s))
        t_eval = np.arange(1, n + 1) * dt_s
        sol = solve_ivp(lambda t, yy, c=current: rhs(t, yy, c), (0.0, t_eval[-1]), y,
                        method='DOP853', t_eval=t_eval, rtol=rtol, atol=atol)
        if not sol.success:
            msg = f'reference integration failed: {sol.message}'
            raise RuntimeError(msg)
        out.extend(sol.y.T)
        y = sol.y[:, -1]
    return np.asarray(out)


def central_jacobian(f: Callable[[FloatArray], FloatArray], x: FloatArray,
                     rel_step: float = 1e-6, abs_step: FloatArray | float = 1e-6) -> FloatArray:
    """Central-difference Jacobian of a batched `f` at `x` (shape `(..., n)`), `(..., m, n)`."""
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    h = np.maximum(rel_step * np.abs(x), abs_step)
    cols = []
    for j in range(n):
        e = np.zeros_like(x)
        e[..., j] = h[..., j]
        diff = f(x + e) - f(x - e)
        step = 2.0 * h[..., j]
        cols.append(diff / (step[..., None] if diff.ndim == x.ndim else step))
    return np.stack(cols, axis=-1)
