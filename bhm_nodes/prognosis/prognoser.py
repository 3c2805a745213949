"""The stream of SOC estimates of one battery turned into EOD predictions (docs/equations.md, EOD
prediction): what the prognoser node and the offline evaluation run.

`Prognoser.update(estimate)` returns the predictions due at that estimate's stamp, one per
method, every `period_s` of stamp time (not wall time), so replays at any speed agree. Each
method is a predictor (`bhm_nodes.prognosis.predictors`) asked with a future load:

- `unscented`: `UnscentedPredictor` under the flight plan (from the estimate's time on its
  clock), or without a plan under the recent mean power with the multiplier `U(1 - u, 1 + u)`,
  `u = load_uncertainty`.
- `monte_carlo`: `MonteCarloPredictor` under the same load, `mc_samples` seeded samples.
- `voltage_sim_mean_power`: `UnscentedPredictor` over the state alone under the mean power of
  the last `load_window_s`, held (paper 002's baseline load forecast, no load uncertainty).
- `soc_slope_ema` (paper 001 eq 2.7): `SocTrendPredictor` under the current the SOC slope
  implies, the slope smoothed by an exponential moving average of time constant `ema_tau_s`.

Every result is an `EodDistribution`; an EOD not reached within the horizon is `inf`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from bhm_nodes.core.adaptive import ResistanceAugmentedModel
from bhm_nodes.core.battery import Battery
from bhm_nodes.core.flight_plan import KIND_CURRENT, KIND_POWER, FlightPlan
from bhm_nodes.core.tracker import SocEstimate
from bhm_nodes.models import BatteryModel
from bhm_nodes.prognosis.distribution import EodDistribution
from bhm_nodes.prognosis.predictors import (MonteCarloPredictor, Predictor, RecentLoad,
                                            SocTrendPredictor, UnscentedPredictor)
from bhm_nodes.prognosis.simulation import CutOff, constant_load

METHOD_NAMES = ('voltage_sim_mean_power', 'soc_slope_ema', 'unscented', 'monte_carlo')


@dataclass(frozen=True)
class PrognoserConfig:
    """Options of `Prognoser`."""

    methods: tuple[str, ...] = ('unscented', 'voltage_sim_mean_power', 'soc_slope_ema')
    period_s: float = 10.0
    horizon_s: float = 3600.0
    sim_dt_s: float = 1.0
    load_window_s: float = 100.0
    ema_tau_s: float = 30.0
    v_eod_v: float | None = None    # None: the battery file's
    soc_floor: float | None = None  # None: the battery file's
    flight_plan: FlightPlan | None = None   # None: the recent mean power, held
    plan_start_s: float | None = None       # stamp of the plan's t = 0; None: the first estimate
    load_uncertainty: float = 0.3   # u of the load multiplier without a plan (a plan has its own)
    max_dt_s: float = 10.0          # longest adaptive step of the simulations
    mc_samples: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHOD_NAMES]
        if unknown or not self.methods:
            msg = f'unknown prognostic methods {unknown}; expected some of {list(METHOD_NAMES)}'
            raise ValueError(msg)
        for label in ('period_s', 'horizon_s', 'sim_dt_s', 'load_window_s', 'ema_tau_s'):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                msg = f'{label} must be a positive number, got {value}'
                raise ValueError(msg)
        if self.sim_dt_s > self.horizon_s:
            msg = f'sim_dt_s ({self.sim_dt_s}) must not exceed horizon_s ({self.horizon_s})'
            raise ValueError(msg)
        if not 0.0 <= self.load_uncertainty < 1.0:
            msg = f'load_uncertainty must be in [0, 1), got {self.load_uncertainty}'
            raise ValueError(msg)
        if not self.max_dt_s >= self.sim_dt_s:
            msg = f'max_dt_s ({self.max_dt_s}) must be >= sim_dt_s ({self.sim_dt_s})'
            raise ValueError(msg)
        if self.mc_samples < 2:
            msg = f'mc_samples must be >= 2, got {self.mc_samples}'
            raise ValueError(msg)


class Prognoser:
    """Turns the stream of SOC estimates of one battery into EOD predictions."""

    def __init__(self, battery: Battery, config: PrognoserConfig) -> None:
        self.battery = battery
        self.config = config
        self.v_eod_v = battery.v_eod_v if config.v_eod_v is None else config.v_eod_v
        self.soc_floor = battery.soc_floor if config.soc_floor is None else config.soc_floor
        self.cut_off = CutOff(v_eod_v=self.v_eod_v, soc_floor=self.soc_floor,
                              dt_s=config.sim_dt_s, horizon_s=config.horizon_s,
                              max_dt_s=config.max_dt_s)
        self._power = RecentLoad(config.load_window_s)
        self._last: SocEstimate | None = None
        self._slope: float | None = None
        self._next_due: float | None = None
        self._plan_start: float | None = config.plan_start_s
        models = (battery.model, ResistanceAugmentedModel(battery.model))
        self._predictors = {model.n_states: self._predictors_for(model) for model in models}
        # Due times passed with no estimate in their period (a gap in the estimates, or
        # estimates lost by a starved subscriber): one prediction is made for the latest.
        self.periods_skipped = 0

    def _predictors_for(self, model: BatteryModel) -> dict[str, Predictor]:
        c, cfg = self.cut_off, self.config
        return {
            'unscented': UnscentedPredictor(model, c),
            'monte_carlo': MonteCarloPredictor(model, c, n_samples=cfg.mc_samples, rng=cfg.seed),
            'voltage_sim_mean_power': UnscentedPredictor(model, c,
                                                         method='voltage_sim_mean_power'),
            'soc_slope_ema': SocTrendPredictor(model, c),
        }

    def model_for(self, estimate: SocEstimate) -> BatteryModel:
        """The model whose state `estimate` carries: the battery's, or, for a joint SOC and
        resistance estimate (one state more, `r0_scale`), the battery's with that factor, so the
        prediction flies the resistance the estimator has found."""
        return self._predictor(estimate, 'unscented').model   # type: ignore[attr-defined]

    def _predictor(self, estimate: SocEstimate, method: str) -> Predictor:
        predictors = self._predictors.get(len(estimate.state))
        if predictors is None:
            model = self.battery.model
            msg = (f'an estimate with {len(estimate.state)} states does not fit model '
                   f'{model.name!r} ({model.n_states} states, or one more for a joint estimate)')
            raise ValueError(msg)
        return predictors[method]

    def update(self, estimate: SocEstimate) -> list[EodDistribution]:
        """Take one estimate; return the predictions due at its stamp (possibly none)."""
        last = self._last
        if last is not None and estimate.t_s <= last.t_s:
            return []
        if self._plan_start is None:
            self._plan_start = estimate.t_s
        if last is not None:
            dt = estimate.t_s - last.t_s
            power = 0.5 * (estimate.voltage_v * estimate.current_a
                           + last.voltage_v * last.current_a)
            self._power.add(estimate.t_s, dt, power)
            slope = (estimate.soc - last.soc) / dt
            w = 1.0 - math.exp(-dt / self.config.ema_tau_s)
            self._slope = slope if self._slope is None else self._slope + w * (slope - self._slope)
        self._last = estimate
        if self._next_due is None:
            self._next_due = estimate.t_s + self.config.period_s
            return []
        if estimate.t_s < self._next_due:
            return []
        due = max(1, math.floor((estimate.t_s - self._next_due) / self.config.period_s) + 1)
        self._next_due += self.config.period_s * due
        self.periods_skipped += due - 1
        return [self.predict(estimate, method) for method in self.config.methods]

    def future_load(self, estimate: SocEstimate, method: str) -> FlightPlan:
        """The load `method` is asked with at `estimate`, from its time on."""
        cfg = self.config
        if method == 'soc_slope_ema':
            slope = self._slope if self._slope is not None else 0.0
            current = -slope * 3600.0 * self.battery.model.capacity_ah
            return constant_load(max(current, 0.0), KIND_CURRENT)
        if cfg.flight_plan is not None and method in ('unscented', 'monte_carlo'):
            start = self._plan_start if self._plan_start is not None else estimate.t_s
            return cfg.flight_plan.remaining(estimate.t_s - start)
        u = cfg.load_uncertainty if method in ('unscented', 'monte_carlo') else 0.0
        return self._power.plan(kind=KIND_POWER, uncertainty=u,
                                fallback=estimate.voltage_v * estimate.current_a)

    def predict(self, estimate: SocEstimate, method: str) -> EodDistribution:
        """Predict EOD from `estimate` with `method`, using the load history seen so far."""
        if method not in METHOD_NAMES:
            msg = f'unknown method {method!r}'
            raise ValueError(msg)
        return self._predictor(estimate, method).predict(estimate,
                                                         self.future_load(estimate, method))
