"""Simulated flights with the input faults of a hostile sensor, and their truth (for the tests
of the tracker's plausibility checks and of the estimator node's recovery)."""
from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery
from bhm_nodes.models import simulate

FloatArray = NDArray[np.float64]
RATE_HZ = 5.0
DAYS_S = 2 * 86400.0


@dataclass(frozen=True)
class Flight:
    """Samples (time s, voltage V, current A discharge positive) and the true SOC at each."""

    t: FloatArray
    v: FloatArray
    i: FloatArray
    soc: FloatArray


def _segment(battery: Battery, x0: FloatArray, seconds: float, seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    hold = int(20.0 * RATE_HZ)   # a new load every 20 s, 0.15 to 1.5 C
    levels = rng.uniform(0.15, 1.5, size=n // hold + 1) * battery.capacity_ah
    current = np.repeat(levels, hold)[:n]
    sim = simulate(battery.model, x0, 1.0 / RATE_HZ, current_a=current)
    noise = rng.normal(0.0, 0.004 * battery.series, size=n)
    return (sim.time_s[:-1], sim.voltage_v + noise, current,
            battery.model.soc(sim.states[:-1]), sim.states[-1])


@functools.cache
def flight(battery: Battery, seconds: float, *, soc0: float = 0.95, seed: int = 1,
           rest_after_s: float | None = None, rest_s: float = DAYS_S) -> Flight:
    """A flight of steps of load from rest at `soc0`; with `rest_after_s`, the battery rests
    `rest_s` (unrecorded) after that many seconds and flies the rest of the time after it.
    (Made once for each set of arguments: treat it as read-only.)"""
    x0 = battery.model.initial_state(soc0)
    if rest_after_s is None:
        t, v, i, soc, _ = _segment(battery, x0, seconds, seed)
        return Flight(t, v, i, soc)
    t1, v1, i1, s1, x1 = _segment(battery, x0, rest_after_s, seed)
    x_rest = simulate(battery.model, x1, rest_s / 100, current_a=np.zeros(100)).states[-1]
    t2, v2, i2, s2, _ = _segment(battery, x_rest, seconds - rest_after_s, seed + 1)
    t2 = t2 + rest_after_s + rest_s
    return Flight(np.concatenate([t1, t2]), np.concatenate([v1, v2]), np.concatenate([i1, i2]),
                  np.concatenate([s1, s2]))
