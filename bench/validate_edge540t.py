"""Paper 002's Edge-540T experiment, simulated (not a unit test): docs/validation.md's figures.

The truth is the battery file's own model (`config/battery_paper002_edge540t.yaml`, Table 1)
flying paper 002's flight plan (`config/missions/paper002_edge540t_flight_plan.yaml`: phases
1-4, then phase 4's power until EOD, the "had it kept flying" case whose EOD the paper puts at
1410 - 193 = 1217 s), with a power that wanders around the plan and noisy sensors. The product
path then runs over that recording through `bhm_nodes.evaluation.offline` (the library of
`bhm-evaluate`): the UKF, and a prediction every 60 s by paper 002's unscented predictor
(the UKF's state sigma points x the plan's U(0.7, 1.3) load points), beside paper 002's
baseline, the model under the mean power of the last 100 s (`voltage_sim_mean_power`).

It reports (1) the true EOD of the plan on the model against the paper's 1217 s, and that of
the experiment with the landing and taxi against the paper's knee at about 1410 s; (2) for
every prediction, whether it is inside the alpha = 0.3 cone, its relative RUL error (of the
mean, which the metrics score, and of the median, which Fig. 13 draws), and the
width of its bounds: ours (95 % bounds from the UT's mean and standard deviation) against the
bound paper 002's Fig. 13 draws, "the range of the probability distribution" (the lowest to
the highest EOD sample), computed on the same prediction. Our circuit has 3 states, so a
prediction has 7 state sigma points x 3 load points = 21 samples (paper 002: 9 x 3 = 27).

    .venv/bin/python bench/validate_edge540t.py [--plot rul.png] [--seed 0] [--rate-hz 10]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.flight_plan import FlightPlan, KIND_POWER, load_flight_plan
from bhm_nodes.evaluation.metrics import first_crossing
from bhm_nodes.models import simulate
from bhm_nodes.prognosis import EodDistribution, PrognoserConfig
from bhm_nodes.core.tracker import TrackerConfig
from bhm_nodes.evaluation.offline import Evaluation, EvaluationConfig, evaluate
from bhm_nodes.recordings.recording import Recording

ROOT = Path(__file__).resolve().parents[1]
BATTERY = ROOT / 'config' / 'battery_paper002_edge540t.yaml'
PLAN = ROOT / 'config' / 'missions' / 'paper002_edge540t_flight_plan.yaml'
EXPERIMENT = ROOT / 'config' / 'missions' / 'paper002_edge540t_experiment.yaml'
PAPER_EOD_S = 1217.0
PAPER_KNEE_S = 1410.0
ALPHA = 0.3
# The simulated flight: the power wanders around the plan's (Ornstein-Uhlenbeck, relative std
# and correlation time below: gusts and throttle corrections the plan does not know), and the
# sensors add white noise. Chosen, not measured: paper 002 gives no such figures.
POWER_WANDER_STD = 0.05
POWER_WANDER_TAU_S = 20.0
VOLTAGE_NOISE_V = 0.02
CURRENT_NOISE_A = 0.1


def plan_power(plan: FlightPlan, t_s: np.ndarray) -> np.ndarray:
    """The plan's power at each time (its legs are all power legs here)."""
    kinds, values = plan.load_at(t_s)
    if np.any(kinds != KIND_POWER):
        msg = f'{plan.name}: every leg must be a power leg for this experiment'
        raise ValueError(msg)
    return values


def eod_of_plan(battery: Battery, plan: FlightPlan, *, dt_s: float,
                end_s: float = 3000.0) -> float:
    """Time at which the model, from full charge under the plan's powers, reaches the cut-off."""
    t = np.arange(0.0, end_s, dt_s)
    sim = simulate(battery.model, battery.model.initial_state(1.0), dt_s,
                   power_w=plan_power(plan, t))
    volts = np.where(np.isnan(sim.voltage_v), -np.inf, sim.voltage_v)
    return first_crossing(t, volts, battery.v_eod_v)


def simulated_flight(battery: Battery, plan: FlightPlan, *, rate_hz: float,
                     seed: int) -> tuple[Recording, float]:
    """The recording of the flight (to 20 s past the cut-off) and its noise-free EOD."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t = np.arange(0.0, 3000.0, dt)
    a = math.exp(-dt / POWER_WANDER_TAU_S)
    shocks = rng.normal(0.0, POWER_WANDER_STD * math.sqrt(1.0 - a * a), t.size)
    wander = np.empty(t.size)
    level = 0.0
    for k, shock in enumerate(shocks):
        level = a * level + shock
        wander[k] = level
    sim = simulate(battery.model, battery.model.initial_state(1.0), dt,
                   power_w=plan_power(plan, t) * (1.0 + wander))
    volts = np.where(np.isnan(sim.voltage_v), -np.inf, sim.voltage_v)
    eod = first_crossing(t, volts, battery.v_eod_v)
    if not math.isfinite(eod):
        msg = 'the simulated flight never reaches the cut-off within 3000 s'
        raise ValueError(msg)
    end = int(round((eod + 20.0) * rate_hz))
    volts_meas = np.maximum(volts[:end], 0.0) + rng.normal(0.0, VOLTAGE_NOISE_V, end)
    amps_meas = np.nan_to_num(sim.current_a[:end]) + rng.normal(0.0, CURRENT_NOISE_A, end)
    soc = battery.model.soc(sim.states[:end])
    return Recording(time_s=t[:end], voltage_v=volts_meas, current_a=amps_meas,
                     soc_true=soc, source='simulated Edge-540T flight'), eod


def bounds_widths(pred: Any) -> tuple[float, float]:
    """(our bound width, the width of the samples' range), s; range NaN without samples."""
    ours = pred.eod_upper_s - pred.eod_lower_s
    samples = getattr(pred, 'eod_samples_s', np.zeros(0))
    if isinstance(pred, EodDistribution) and samples.size:
        return ours, float(np.max(samples) - np.min(samples))
    return ours, math.nan


def _seconds(value: float | None) -> str:
    return 'none (the last prediction is outside)' if value is None else f'{value:.1f} s'


def report(ev: Evaluation, method: str) -> list[str]:
    """One line per prediction of `method`, and its summary."""
    eod_true = ev.eod_true_s
    lines = [f'{method}:', f'  {"t":>5} {"EOD":>7} {"lower":>7} {"upper":>7} {"RUL":>6} '
             f'{"RUL*":>6} {"err %":>6} {"cone":>4} {"med %":>6} {"width":>6} {"range":>6}']
    ratios = []
    for p in (p for p in ev.predictions if p.method == method):
        t = p.t_s - ev.t0_s
        if t >= eod_true:
            continue
        rul, rul_true = p.eod_mean_s - p.t_s, eod_true - t
        err = (rul - rul_true) / rul_true
        err_median = (p.eod_median_s - p.t_s - rul_true) / rul_true
        width, spread = bounds_widths(p)
        if math.isfinite(spread) and spread > 0:
            ratios.append(width / spread)
        lines.append(f'  {t:5.0f} {p.eod_mean_s - ev.t0_s:7.1f} {p.eod_lower_s - ev.t0_s:7.1f} '
                     f'{p.eod_upper_s - ev.t0_s:7.1f} {rul:6.1f} {rul_true:6.1f} '
                     f'{100 * err:+6.1f} {"in" if abs(err) <= ALPHA else "OUT":>4} '
                     f'{100 * err_median:+6.1f} {width:6.1f} {spread:6.1f}')
    summary = ev.metrics['prognostics'][method]
    lam = ' '.join(f'{k}:{"in" if v["within"] else "out"}'
                   for k, v in summary['alpha_lambda'].items())
    lines.append(f'  inside the alpha = {ALPHA} cone: {summary["fraction_within_alpha"]:.2f} of '
                 f'{summary["n_predictions"]}; alpha-lambda {lam}; calibration '
                 f'{summary["calibration"]:.2f}; cumulative relative accuracy '
                 f'{summary["cumulative_relative_accuracy"]:.3f}; prognostic horizon (cone) '
                 f'{_seconds(summary["prognostic_horizon_cone_s"])}')
    if ratios:
        lines.append(f'  our 95 % bound width / the samples\' range (paper 002 Fig. 13\'s '
                     f'bounds): mean {np.mean(ratios):.2f}, min {np.min(ratios):.2f}, max '
                     f'{np.max(ratios):.2f}')
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the experiment and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--plot', type=Path, default=None, help='write the RUL/EOD plot here')
    parser.add_argument('--seed', type=int, default=0, help='seed of the load and sensor noise')
    parser.add_argument('--rate-hz', type=float, default=10.0, help='sample rate')
    args = parser.parse_args(argv)
    battery = load_battery(BATTERY)
    plan = load_flight_plan(PLAN)
    experiment = load_flight_plan(EXPERIMENT)
    for dt in (1.0, 0.1):
        print(f'true EOD of the flight plan on the model, dt {dt:g} s: '
              f'{eod_of_plan(battery, plan, dt_s=dt):.1f} s (paper 002: {PAPER_EOD_S:.0f} s)')
    print(f'knee of the experiment with the landing and taxi, dt 0.1 s: '
          f'{eod_of_plan(battery, experiment, dt_s=0.1):.1f} s (paper 002: about '
          f'{PAPER_KNEE_S:.0f} s)')
    recording, eod_sim = simulated_flight(battery, plan, rate_hz=args.rate_hz, seed=args.seed)
    config = EvaluationConfig(
        tracker=TrackerConfig(estimator='ukf'),
        prognoser=PrognoserConfig(methods=('unscented', 'voltage_sim_mean_power'),
                                  period_s=60.0, flight_plan=plan),
        alpha=ALPHA)
    ev = evaluate(recording, battery, config)
    m = ev.metrics
    print(f'simulated flight (power wandering {100 * POWER_WANDER_STD:.0f} % around the plan, '
          f'seed {args.seed}): EOD {eod_sim:.1f} s noise-free, {m["eod_true_s"]:.1f} s on the '
          f'measured voltage; UKF SOC RMSE {100 * m["soc_rmse"]:.2f} %')
    for method in config.prognoser.methods:
        print('\n'.join(report(ev, method)))
    if args.plot is not None:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt

        from bhm_nodes.tools.evaluate import plot_rul

        fig, (ax_rul, ax_eod) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        plot_rul(ax_rul, ax_eod, ev, ALPHA)
        fig.savefig(args.plot, dpi=110, bbox_inches='tight')
        plt.close(fig)
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
