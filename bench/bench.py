"""Benchmarks (`make bench`): each figure on its own line as `name: value`, stable names.

Costs are measured in this process against baselines run here on the same data, and reported
as ratios, so the machine's speed cancels out:

- `*_us_per_sample`: one estimator step (predict + update) on NASA's battery circuit (ProgPy's
  `BatteryCircuit` default cell, mapped exactly onto our `NasaCircuitModel`), 1 s samples.
- `thevenin_*_us_per_sample`: the same on the default battery (paper 000's 6S pack, Thevenin
  1RC, its own tuning), 10 Hz samples of a drone-like current.
- `ukf_speedup_vs_progpy`: ProgPy's `UnscentedKalmanFilter` with its `BatteryCircuit` model,
  over our UKF with the same circuit, per sample (best of three runs each, as every figure).
- `ukf_speedup_vs_filterpy`: filterpy's UKF driving our model's vectorized step, over ours.
- `evaluate_samples_per_s`: `bhm-evaluate`'s core (EKF + prognoser every 10 s) over the sample
  flight, samples per second of wall time.
- `ut_predict_speedup_vs_progpy`: one EOD prediction by ProgPy's `UnscentedTransformPredictor`
  (its `BatteryCircuit`, 4 states: 9 sigma points, no load uncertainty, 1 s steps to EOD) over
  our complete one (`UnscentedPredictor`, `ut_predict_full_us`) on the same circuit mapped
  exactly, from the same state and covariance, under the same piecewise current, fixed 1 s
  steps (`max_dt_s=None`): the state's 7 sigma points (2n + 1 for our 3 charges; ProgPy's
  thermal state makes its 9) times the load's 3, 21 samples (paper 002's 27 are 9 x 3 for a
  4-state model). `ut_predict_full_speedup_vs_progpy` is the same figure (an older name).
  `ut_predict_state_only_speedup_vs_progpy` and `ut_predict_us`: ours like for like, the 7
  state points alone. `ut_predict_eod_diff_s`: that mean EOD minus ProgPy's (ProgPy's EOD is
  the first whole step past the cut-off, ours interpolated in the step).
- `evaluate_peak_rss_mb_1e6`: the peak resident memory (MB) of a `bhm-evaluate` process over a
  generated CSV of 10^6 samples (10 Hz, 28 h of 2 A pulses and rests on the default battery):
  the tool reads and writes in chunks, so it stays flat with the length of the recording.
  `python bench/bench.py --only evaluate_peak_rss_mb_1e6` runs this figure alone.
- `prognoser_4_batteries_cpu_pct`: the `Prognoser` (the node's default methods, no flight plan)
  over the sample flight's EKF estimates: the CPU time of one prediction update plus that of
  the 10 Hz updates in between, per second, times four batteries at a 1 s period, in % of one
  core.

ProgPy's filter carries the model's thermal state and output as well (4 states, 2 outputs);
ours filters the 3 charges on the voltage: the ratio includes that difference in work.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np

from bhm_nodes.core.battery import Battery, FilterTuning, load_battery
from bhm_nodes.core.estimators import make_estimator
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan, KIND_CURRENT
from bhm_nodes.models import BatteryModel, NasaCircuitModel
from bhm_nodes.models.base import simulate
from bhm_nodes.prognosis import CutOff, Prognoser, PrognoserConfig, UnscentedPredictor
from bhm_nodes.core.tracker import Sample, SocEstimate, SocTracker, TrackerConfig
from bhm_nodes.evaluation.offline import EvaluationConfig, evaluate
from bhm_nodes.recordings.recording import read_recording
from bhm_nodes.config.share import packaged_battery_file, sample_bag


def best_interleaved(repeats: int, fns: dict[str, Callable[[], int]]) -> dict[str, float]:
    """Best wall time per item of each of `fns`, run in turn `repeats` times: this machine's
    speed drifts by tens of percent within minutes, and runs side by side drift alike, so the
    ratios of their bests hold where bests taken minutes apart do not."""
    best = {name: math.inf for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            n = fn()
            best[name] = min(best[name], (time.perf_counter() - start) / n)
    return best


def best_of(repeats: int, fn: Callable[[], int]) -> float:
    """Best wall time per item over `repeats` runs of `fn` (which returns its item count)."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        n = fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best


def nasa_model_and_data(n: int) -> tuple[NasaCircuitModel, dict, np.ndarray, np.ndarray]:
    from progpy.models import BatteryCircuit

    p = dict(BatteryCircuit().parameters)
    model = NasaCircuitModel(
        qmax_c=p['qMax'], cmax_c=p['CMax'],
        ccb0_f=p['Cbp3'], ccb1_f=p['Cbp2'], ccb2_f=p['Cbp1'], ccb3_f=p['Cbp0'],
        rs_ohm=p['Rs'], cs_f=p['Cs'], rcp0_ohm=p['Rcp0'],
        rcp1_ohm=p['Rcp1'] * math.exp(p['Rcp2']), rcp2=-p['Rcp2'],
        ccp0_f=p['Ccp'], ccp1_f=0.0, ccp2=0.0, rp_ohm=p['Rp'])
    rng = np.random.default_rng(0)
    current = np.repeat(rng.uniform(1.0, 4.0, n // 10 + 1), 10)[:n]
    x = model.initial_state(1.0)
    volts = np.empty(n)
    for k, i in enumerate(current):
        x = model.step(x, i, 1.0)
        volts[k] = float(model.voltage(x, i)) + rng.normal(0.0, 0.01)
    return model, p, current, volts


def thevenin_data(n: int) -> tuple[Battery, np.ndarray, np.ndarray]:
    """The default battery and a 10 Hz drone-like current (2 s steps, 5-35 A) with voltages."""
    battery = load_battery(packaged_battery_file())
    rng = np.random.default_rng(1)
    current = np.repeat(rng.uniform(5.0, 35.0, n // 20 + 1), 20)[:n]
    x = battery.model.initial_state(0.95)
    volts = np.empty(n)
    for k, i in enumerate(current):
        x = battery.model.step(x, i, 0.1)
        volts[k] = float(battery.model.voltage(x, i)) + rng.normal(0.0, 0.02)
    return battery, current, volts


def estimator_cost_once(name: str, model: BatteryModel, tuning: FilterTuning, x0: np.ndarray,
                        dt_s: float, current: np.ndarray, volts: np.ndarray) -> int:
    """Run `name` over the profile; return its number of steps."""
    est = make_estimator(name, model, tuning)
    est.reset(x0)
    for i, v in zip(current, volts):
        est.step(dt_s, i, v, i)
    return len(current)


def estimator_cost(name: str, model: BatteryModel, tuning: FilterTuning, x0: np.ndarray,
                   dt_s: float, current: np.ndarray, volts: np.ndarray) -> float:
    """Best wall time of one `name` step over the profile, s."""
    return best_of(3, lambda: estimator_cost_once(name, model, tuning, x0, dt_s, current, volts))


# The load of the UT prediction bench: (until s, current A) for ProgPy's default cell, then the
# last current until EOD (about 2400 s from full charge).
UT_LOAD = ((600.0, 4.0), (1200.0, 2.0), (math.inf, 3.0))
UT_STATE_STD = (1.0, 50.0, 1.0, 1.0)      # tb (K), qb, qcp, qcs (C): ProgPy's state order


def ut_load_plan() -> FlightPlan:
    """`UT_LOAD` as our flight plan (current legs, the last repeated)."""
    legs, start = [], 0.0
    for end, current in UT_LOAD:
        duration = end - start if math.isfinite(end) else 1.0
        legs.append(FlightLeg(duration_s=duration, kind=KIND_CURRENT, value=current))
        start = end
    return FlightPlan(legs=tuple(legs), uncertainty=0.0, after_last_leg='repeat')


def ut_predict_costs(model: NasaCircuitModel, params: dict) -> dict[str, float]:
    """Best time of one UT prediction: ProgPy's, ours like for like, ours with load points."""
    from progpy.models import BatteryCircuit
    from progpy.predictors import UnscentedTransformPredictor
    from progpy.uncertain_data import MultivariateNormalDist

    pp = BatteryCircuit()
    x0 = pp.initialize()
    keys = list(x0.keys())
    mean = np.array([float(np.squeeze(x0[k])) for k in keys])
    cov = np.diag(np.square(UT_STATE_STD))

    def current_at(t: float, x: object = None) -> object:
        return pp.InputContainer({'i': next(i for end, i in UT_LOAD if t < end)})

    progpy_eod = []

    def run_progpy() -> int:
        predictor = UnscentedTransformPredictor(pp)
        result = predictor.predict(MultivariateNormalDist(keys, mean, cov), current_at, dt=1.0,
                                   events=['EOD'], horizon=20000.0)
        progpy_eod.append(float(result.time_of_event.mean['EOD']))
        return 1

    plans = {u: dataclasses.replace(ut_load_plan(), uncertainty=u) for u in (0.0, 0.3)}
    estimate = SimpleNamespace(t_s=0.0, state=mean[1:], covariance=cov[1:, 1:])
    ours_eod = []

    def run_ours(uncertainty: float) -> int:
        predictor = UnscentedPredictor(model, CutOff(v_eod_v=params['VEOD'], dt_s=1.0,
                                                     horizon_s=20000.0))
        dist = predictor.predict(estimate, plans[uncertainty])
        ours_eod.append(dist.eod_mean_s)
        return 1

    costs = best_interleaved(3, {'progpy': run_progpy, 'ours': lambda: run_ours(0.0),
                                 'full': lambda: run_ours(0.3)})
    costs['eod_diff_s'] = ours_eod[-2] - progpy_eod[-1]   # like for like (no load points)
    return costs


def prognoser_cpu_fraction() -> float:
    """Seconds of CPU per second of flight of one battery's `Prognoser` at a 1 s period."""
    battery = load_battery(packaged_battery_file())
    recording = read_recording(sample_bag())
    tracker = SocTracker(battery, TrackerConfig())
    estimates = [e for e in map(tracker.update, recording.samples())
                 if isinstance(e, SocEstimate)]
    prognoser = Prognoser(battery, PrognoserConfig(period_s=10.0))
    predicting, between = [], []
    # CPU time of this process, not wall time: on a shared machine the wait for a core is not
    # a cost of the prognoser.
    for estimate in estimates:
        start = time.process_time()
        made = prognoser.update(estimate)
        (predicting if made else between).append(time.process_time() - start)
    rate_hz = (len(estimates) - 1) / (estimates[-1].t_s - estimates[0].t_s)
    # At a 1 s period: one predicting update and the others of that second.
    return float(np.mean(predicting) + (rate_hz - 1.0) * np.mean(between))


def main() -> int:
    """Print the figures."""
    warnings.simplefilter('ignore', DeprecationWarning)
    n = 600
    model, params, current, volts = nasa_model_and_data(n)
    tuning = FilterTuning(initial_std=(50.0, 1.0, 1.0), process_noise_density=(1.0, 1e-2, 1e-2),
                          voltage_noise_std_v=0.01)
    ours: dict[str, float] = {}
    for name in ('cc', 'ekf', 'ukf'):
        ours[name] = estimator_cost(name, model, tuning, model.initial_state(0.98), 1.0,
                                    current, volts)
        print(f'{name}_us_per_sample: {1e6 * ours[name]:.1f}')
    pack, pack_current, pack_volts = thevenin_data(2000)
    for name in ('cc', 'ekf', 'ukf'):
        cost = estimator_cost(name, pack.model, pack.tuning, pack.model.initial_state(0.85), 0.1,
                              pack_current, pack_volts)
        print(f'thevenin_{name}_us_per_sample: {1e6 * cost:.1f}')
    # The tracker's whole update (checks, step, estimate) on its C step and on its Python path.
    tracker_s = {}
    for fast in (True, False):
        def run_tracker(fast: bool = fast) -> int:
            tracker = SocTracker(pack, TrackerConfig(initial_soc=0.85), fast=fast)
            for k, (i, v) in enumerate(zip(pack_current, pack_volts)):
                tracker.update(Sample(0.1 * k, float(v), float(i)))
            return len(pack_current)
        tracker_s[fast] = best_of(3, run_tracker)
    print(f'tracker_update_us_per_sample: {1e6 * tracker_s[True]:.1f}')
    print(f'tracker_update_python_path_us_per_sample: {1e6 * tracker_s[False]:.1f}')

    from progpy.models import BatteryCircuit
    from progpy.state_estimators import UnscentedKalmanFilter as ProgpyUkf
    from progpy.uncertain_data import MultivariateNormalDist

    def run_progpy() -> int:
        pp = BatteryCircuit()
        x0 = pp.initialize()
        keys = list(x0.keys())
        mean = np.array([float(np.squeeze(x0[k])) for k in keys])
        ukf = ProgpyUkf(pp, MultivariateNormalDist(keys, mean, np.diag([1.0, 50.0, 1.0, 1.0])))
        for k, (i, v) in enumerate(zip(current, volts)):
            ukf.estimate(float(k + 1), {'i': float(i)}, {'t': 18.95, 'v': float(v)})
        return n
    side_by_side = best_interleaved(4, {
        'progpy': run_progpy,
        'ours': lambda: estimator_cost_once('ukf', model, tuning, model.initial_state(0.98), 1.0,
                                            current, volts)})
    progpy_s = side_by_side['progpy']
    print(f'progpy_ukf_us_per_sample: {1e6 * progpy_s:.1f}')
    print(f'ukf_speedup_vs_progpy: {progpy_s / side_by_side["ours"]:.1f}')

    from filterpy.kalman import MerweScaledSigmaPoints
    from filterpy.kalman import UnscentedKalmanFilter as FilterpyUkf

    def run_filterpy() -> int:
        points = MerweScaledSigmaPoints(3, alpha=1.0, beta=2.0, kappa=0.0)
        ukf = FilterpyUkf(dim_x=3, dim_z=1, dt=1.0, points=points,
                          fx=lambda x, dt, i: model.step(x, i, dt),
                          hx=lambda x, i: np.atleast_1d(model.voltage(x, i)))
        ukf.x = model.initial_state(0.98)
        ukf.P = np.diag(np.square(tuning.initial_std))
        ukf.Q = np.diag(tuning.process_noise_density)
        ukf.R = np.array([[tuning.voltage_noise_std_v ** 2]])
        for i, v in zip(current, volts):
            ukf.predict(i=i)
            ukf.update(np.array([v]), i=i)
        return n
    filterpy_s = best_of(3, run_filterpy)
    print(f'filterpy_ukf_us_per_sample: {1e6 * filterpy_s:.1f}')
    print(f'ukf_speedup_vs_filterpy: {filterpy_s / ours["ukf"]:.2f}')

    battery = load_battery(packaged_battery_file())
    recording = read_recording(sample_bag())
    per_sample = best_of(3, lambda: len(evaluate(recording, battery,
                                                 EvaluationConfig()).estimates))
    print(f'evaluate_samples_per_s: {1.0 / per_sample:.0f}')

    ut = ut_predict_costs(model, params)
    print(f'progpy_ut_predict_us: {1e6 * ut["progpy"]:.0f}')
    print(f'ut_predict_us: {1e6 * ut["ours"]:.0f}')
    print(f'ut_predict_full_us: {1e6 * ut["full"]:.0f}')
    print(f'ut_predict_eod_diff_s: {ut["eod_diff_s"]:.1f}')
    # The figure is the complete prediction, the state's sigma points x the load's 3
    # (21 samples here, against ProgPy's 9 over the state alone); also like for like (7 vs 9).
    print(f'ut_predict_speedup_vs_progpy: {ut["progpy"] / ut["full"]:.1f}')
    print(f'ut_predict_full_speedup_vs_progpy: {ut["progpy"] / ut["full"]:.1f}')
    print(f'ut_predict_state_only_speedup_vs_progpy: {ut["progpy"] / ut["ours"]:.1f}')
    print(f'prognoser_4_batteries_cpu_pct: {400.0 * prognoser_cpu_fraction():.1f}')
    return 0


def write_long_flight(path: Path, n_samples: int, *, block: int = 100_000) -> None:
    """A CSV of `n_samples` 10 Hz samples of the default battery under 2 A pulses of 2 min
    every 22 min (rests in between), with sensor noise, written in blocks. The model is
    simulated at 1 s and each second held for its ten samples: cheap, and the load on
    `bhm-evaluate` is that of a 10 Hz recording."""
    battery = load_battery(packaged_battery_file())
    model = battery.model
    rng = np.random.default_rng(7)
    x = model.initial_state(0.95)
    with path.open('w', encoding='utf-8') as handle:
        handle.write('time_s,voltage_v,current_a\n')
        for start in range(0, n_samples, block):
            k = np.arange(start, min(start + block, n_samples))
            seconds = np.arange(k[0] // 10, k[-1] // 10 + 1)
            current_1s = np.where(seconds % 1320 < 120, 2.0, 0.0)
            run = simulate(model, x, 1.0, current_a=current_1s)
            x = run.states[-1]
            held = k // 10 - seconds[0]
            rows = np.column_stack([0.1 * k, run.voltage_v[held] + rng.normal(0.0, 0.01, k.size),
                                    current_1s[held] + rng.normal(0.0, 0.05, k.size)])
            np.savetxt(handle, rows, fmt=('%.1f', '%.4f', '%.3f'), delimiter=',')


def evaluate_peak_rss_mb(n_samples: int = 1_000_000) -> float:
    """Peak RSS (MB) of one `bhm-evaluate` process over `write_long_flight(n_samples)`."""
    with tempfile.TemporaryDirectory() as tmp:
        flight = Path(tmp) / 'long.csv'
        write_long_flight(flight, n_samples)
        proc = subprocess.Popen([sys.executable, '-m', 'bhm_nodes.tools.evaluate', str(flight),
                                 '--output', str(Path(tmp) / 'out'), '--quiet'],
                                stdout=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)   # this child's own peak, not the others'
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            msg = f'bhm-evaluate exited {proc.returncode}'
            raise RuntimeError(msg)
    return usage.ru_maxrss / 1024.0   # ru_maxrss is in kB on Linux


# Figures that can be run alone (`--only NAME`); `main` runs them all after the others.
STANDALONE = {'evaluate_peak_rss_mb_1e6': lambda: f'{evaluate_peak_rss_mb(1_000_000):.0f}'}


def cli(argv: list[str] | None = None) -> int:
    """`bench.py [--only NAME]`: every figure, or one of `STANDALONE`."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--only', choices=sorted(STANDALONE), default=None,
                        help='print this figure alone')
    args = parser.parse_args(argv)
    if args.only is None:
        code = main()
        names = sorted(STANDALONE)
    else:
        code, names = 0, [args.only]
    for name in names:
        print(f'{name}: {STANDALONE[name]()}', flush=True)
    return code


if __name__ == '__main__':
    raise SystemExit(cli())
