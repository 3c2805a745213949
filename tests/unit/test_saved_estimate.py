"""The saved estimate a restarted estimator resumes from: file round trip, refusals, and the
resumed tracker against one never stopped."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.core import saved_estimate
from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.saved_estimate import SavedEstimate
from bhm_nodes.core.tracker import Sample, SocEstimate, SocTracker, TrackerConfig
from bhm_nodes.sim.truth import TruthCell, simulate_power


def _saved(estimate: SocEstimate, tracker: SocTracker) -> SavedEstimate:
    model = tracker.model
    return SavedEstimate('b', model.name, 'ekf', tuple(model.state_names), estimate.t_s,
                         estimate.voltage_v, estimate.current_a, estimate.state,
                         estimate.covariance, estimate.soc, estimate.soc_std)


@pytest.fixture(scope='module')
def flight() -> dict[str, np.ndarray]:
    battery = load_battery(packaged_battery_file())
    rng = np.random.default_rng(3)
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=0.97 * battery.capacity_ah,
                     series=battery.series, initial_soc=0.9)
    truth = simulate_power(cell, np.repeat(rng.uniform(380.0, 520.0, 40), 100), 0.1)
    truth['voltage_v'] = truth['voltage_v'] + rng.normal(0.0, 0.02, len(truth['t_s']))
    return truth


def _samples(flight: dict[str, np.ndarray], ks: range) -> list[Sample]:
    return [Sample(float(flight['t_s'][k]), float(flight['voltage_v'][k]),
                   float(flight['current_a'][k])) for k in ks]


def test_resumed_tracker_keeps_the_error_of_the_one_never_stopped(
        flight: dict[str, np.ndarray], tmp_path: Path) -> None:
    battery = load_battery(packaged_battery_file())
    n = len(flight['t_s'])
    kill, back = 2000, 2050   # killed at 200 s, the first sample after the restart 5 s later
    whole = SocTracker(battery, TrackerConfig())
    estimates = [whole.update(s) for s in _samples(flight, range(n))]
    assert all(isinstance(e, SocEstimate) for e in estimates)
    path = tmp_path / 'b1' / 'estimator.json'
    saved_estimate.save(path, _saved(estimates[kill], whole))
    saved, problem = saved_estimate.load(path)
    assert problem == '' and saved is not None
    assert np.array_equal(saved.covariance, estimates[kill].covariance)

    def error_after(tracker: SocTracker) -> float:
        socs = [tracker.update(s) for s in _samples(flight, range(back, n))]
        errors = np.array([e.soc for e in socs]) - flight['soc'][back:n]
        return float(np.sqrt(np.mean(errors ** 2)))
    resumed = SocTracker(battery, TrackerConfig())
    resumed.resume(saved.state, saved.covariance,
                   Sample(saved.t_s, saved.voltage_v, saved.current_a))
    fresh = SocTracker(battery, TrackerConfig())
    # The error of the tracker never stopped over the same samples: the error "before".
    uninterrupted = float(np.sqrt(np.mean((np.array([e.soc for e in estimates[back:]])
                                           - flight['soc'][back:n]) ** 2)))
    after_resumed, after_fresh = error_after(resumed), error_after(fresh)
    assert abs(after_resumed - uninterrupted) < 0.005, (uninterrupted, after_resumed)
    assert after_fresh > after_resumed


def test_refusals_and_bad_files(flight: dict[str, np.ndarray], tmp_path: Path) -> None:
    battery = load_battery(packaged_battery_file())
    tracker = SocTracker(battery, TrackerConfig())
    estimate = tracker.update(_samples(flight, range(1))[0])
    assert isinstance(estimate, SocEstimate)
    saved = _saved(estimate, tracker)
    mine = dict(battery='b', model=tracker.model.name, estimator='ekf',
                state_names=tuple(tracker.model.state_names), max_gap_s=60.0)
    assert saved_estimate.refusal(saved, t_s=saved.t_s + 5.0, **mine) == ''
    assert 'a new run' in saved_estimate.refusal(saved, t_s=saved.t_s - 100.0, **mine)
    assert 'at most 60 s resumed' in saved_estimate.refusal(saved, t_s=saved.t_s + 61.0,
                                                            **mine)
    assert saved_estimate.refusal(saved, t_s=saved.t_s + 5.0, soc_from_voltage=saved.soc - 0.1,
                                  **mine) == ''
    assert 'another pack' in saved_estimate.refusal(saved, t_s=saved.t_s + 5.0,
                                                    soc_from_voltage=saved.soc - 0.5, **mine)
    other = dict(mine, estimator='ukf')
    assert 'estimator ekf' in saved_estimate.refusal(saved, t_s=saved.t_s + 1.0, **other)
    assert saved_estimate.load(tmp_path / 'none.json') == (None, '')
    bad = tmp_path / 'bad.json'
    bad.write_text(saved.to_json()[:40])   # cut while written by something else
    assert 'not JSON' in saved_estimate.load(bad)[1]
    bad.write_text(saved.to_json().replace('"state": [', '"state": [1.0, '))
    assert 'state of shape' in saved_estimate.load(bad)[1]
