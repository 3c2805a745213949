"""The one simulation to the cut-off: every row of states under a future load until EOD.

EOD is the first time the terminal voltage reaches `v_eod_v` or the SOC `soc_floor`, whichever
comes first, the crossing interpolated inside the step; a power the battery cannot deliver at all
(voltage collapse) is an EOD by voltage. A row that reaches neither within the horizon has time
to EOD `inf`. The loop itself is the compiled `bhm_nodes.models.eod.run_to_eod`, which every
predictor uses (docs/equations.md, EOD prediction).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan, KIND_CURRENT, KIND_POWER
from bhm_nodes.models import BatteryModel
from bhm_nodes.models.eod import run_to_eod
from bhm_nodes.prognosis.distribution import CRITERIA

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CutOff:
    """Where a simulation ends and how it steps.

    `v_eod_v` and `soc_floor`: the cut-off voltage and the SOC floor (EOD is whichever comes
    first). Steps of `dt_s` (ending on leg boundaries, so no step mixes two legs), adaptive up to
    `max_dt_s` while every row is far from EOD (None: fixed steps); `horizon_s`: how far.
    """

    v_eod_v: float
    soc_floor: float = 0.0
    dt_s: float = 1.0
    horizon_s: float = 3600.0
    max_dt_s: float | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.v_eod_v):
            msg = f'v_eod_v must be a finite number, got {self.v_eod_v!r}'
            raise ValueError(msg)
        if not (math.isfinite(self.soc_floor) and 0.0 <= self.soc_floor < 1.0):
            msg = f'soc_floor must be in [0, 1), got {self.soc_floor!r}'
            raise ValueError(msg)
        for label in ('dt_s', 'horizon_s'):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                msg = f'{label} must be a positive number, got {value!r}'
                raise ValueError(msg)
        if self.max_dt_s is not None and not (math.isfinite(self.max_dt_s)
                                              and self.max_dt_s >= self.dt_s):
            msg = f'max_dt_s must be None or a number >= dt_s ({self.dt_s}), got {self.max_dt_s!r}'
            raise ValueError(msg)


@dataclass(frozen=True, eq=False)
class EodSimulation:
    """Time to EOD of each simulated row: `inf` where none was reached within the horizon."""

    time_to_eod_s: FloatArray
    criteria: tuple[str, ...]
    n_steps: int

    @property
    def reached(self) -> NDArray[np.bool_]:
        """True for the rows that reached EOD within the horizon."""
        return np.isfinite(self.time_to_eod_s)


def constant_load(value: float, kind: str = KIND_CURRENT, *, uncertainty: float = 0.0,
                  name: str = 'constant') -> FlightPlan:
    """A plan holding one load for ever (A or W as `kind` says, discharge positive), with the
    multiplier half-width `uncertainty`."""
    leg = FlightLeg(duration_s=1.0, kind=kind, value=float(value), name=name)
    return FlightPlan(legs=(leg,), uncertainty=uncertainty, after_last_leg='repeat', name=name)


def simulate_to_eod(model: BatteryModel, x0: ArrayLike, load: FlightPlan, cut_off: CutOff, *,
                    multipliers: ArrayLike | None = None) -> EodSimulation:
    """Simulate every state of `x0` under `load` (from its t = 0) until EOD, all rows at once.

    Parameters
    ----------
    model
        A compiled model (`bhm_nodes.models`).
    x0
        States, shape `(m, n)` (rows are samples).
    load
        The future load from now (`FlightPlan.remaining(t)` for a prediction at `t`).
    cut_off
        The cut-off, the steps and the horizon.
    multipliers
        Load multipliers, shape `(m,)` (one for all legs of a row) or `(m, C)`: column `j` for
        leg `j`, the last column for the legs after it (default: all ones).
    """
    x = np.array(x0, dtype=float, ndmin=2)
    if x.ndim != 2 or x.shape[1] != model.n_states:
        msg = f'expected states of shape (m, {model.n_states}), got {np.shape(x0)}'
        raise ValueError(msg)
    m = x.shape[0]
    mult = (np.ones((m, 1)) if multipliers is None
            else np.array(multipliers, dtype=float, ndmin=1))
    if mult.ndim == 1:
        mult = mult[:, None]
    if mult.ndim != 2 or mult.shape[0] != m or mult.shape[1] < 1:
        msg = f'multipliers must have shape ({m},) or ({m}, C), got {mult.shape}'
        raise ValueError(msg)
    if not np.all(np.isfinite(mult) & (mult >= 0)):
        msg = 'multipliers must be finite and >= 0'
        raise ValueError(msg)
    params = getattr(model, 'params', None)
    if params is None:
        msg = f'the model {model.name!r} is not compiled (it has no params)'
        raise TypeError(msg)
    time_to_eod = np.empty(m)
    code = np.empty(m, dtype=np.int64)
    ends = np.ascontiguousarray(load.ends_s, dtype=float)
    if ends.size == 0:
        ends = np.array([math.inf])
    c = cut_off
    n_steps = run_to_eod(
        params, np.ascontiguousarray(x), ends,
        np.ascontiguousarray(load.values, dtype=float), np.ascontiguousarray(load.is_power),
        len(load.legs), load.after_last_leg == 'repeat', np.ascontiguousarray(mult),
        float(c.v_eod_v), float(c.soc_floor), float(c.dt_s), float(c.horizon_s),
        float(c.max_dt_s) if c.max_dt_s is not None else float(c.dt_s), time_to_eod, code)
    return EodSimulation(time_to_eod_s=time_to_eod,
                         criteria=tuple(CRITERIA[k] for k in code), n_steps=int(n_steps))


__all__ = ['CutOff', 'EodSimulation', 'KIND_CURRENT', 'KIND_POWER', 'constant_load',
           'simulate_to_eod']
