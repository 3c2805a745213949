"""The tracker under a hostile sensor: every kind of fault is refused or bridged, and the
estimate is back within 2 % of the true SOC after 60 s of good samples (and stays there)."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np
import pytest

from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.tracker import (SKIP_BACKWARDS, SKIP_CURRENT, SKIP_JUMP, STATUS_WARN, Sample,
                                    Skipped, SocEstimate, SocTracker, TrackerConfig)

from .fault_cases import DAYS_S, Flight, flight

RECOVERY_S = 60.0
TOLERANCE = 0.02
FAULT_S = 100.0


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


# Each case: (stamps as sent, voltages, currents, true SOC, real time of each sample, the real
# time the fault ends, the kinds of skip expected).
Case = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, set[str]]


def future_stamp(b: Battery) -> Case:
    """One sample stamped 10^6 s ahead: refused; the samples after it are not."""
    f = flight(b, 300.0)
    k = int(np.searchsorted(f.t, FAULT_S))
    t = f.t.copy()
    t[k] += 1e6
    return t, f.v, f.i, f.soc, f.t, f.t[k], {SKIP_JUMP}


def near_future_stamp(b: Battery) -> Case:
    """One sample 400 s ahead, within max_jump_s: taken as a gap; the true stamps after it go
    backwards until a run of them re-anchors the clock."""
    f = flight(b, 300.0)
    k = int(np.searchsorted(f.t, FAULT_S))
    t = f.t.copy()
    t[k] += 400.0
    return t, f.v, f.i, f.soc, f.t, f.t[k + 5], {SKIP_BACKWARDS}


def current_burst(b: Battery) -> Case:
    """Three samples of +-10^9 A: refused, no divergence, no re-initialization."""
    f = flight(b, 300.0)
    k = int(np.searchsorted(f.t, FAULT_S))
    i = f.i.copy()
    i[k:k + 3] = [1e9, -1e9, 1e9]
    return f.t, f.v, i, f.soc, f.t, f.t[k + 2], {SKIP_CURRENT}


def drop_out(b: Battery) -> Case:
    """600 s without samples in flight (the load goes on): the step is just over max_jump_s,
    so the first samples after it are refused until they re-anchor the clock."""
    f = flight(b, 900.0)
    keep = (f.t < FAULT_S) | (f.t >= FAULT_S + 600.0)
    return f.t[keep], f.v[keep], f.i[keep], f.soc[keep], f.t[keep], FAULT_S + 600.0, {SKIP_JUMP}


def short_drop_out(b: Battery) -> Case:
    """120 s without samples in flight: propagated over at the mean of the bounding currents,
    the SOC variance grown by the charge an unknown current could have moved."""
    f = flight(b, 400.0)
    keep = (f.t < FAULT_S) | (f.t >= FAULT_S + 120.0)
    return f.t[keep], f.v[keep], f.i[keep], f.soc[keep], f.t[keep], FAULT_S + 120.0, set()


def days_of_rest(b: Battery) -> Case:
    """Two days unrecorded (the battery rested), then flying again: the stamps jump ahead,
    a run of them re-anchors the clock, the estimator restarts from the voltage."""
    f: Flight = flight(b, 300.0, rest_after_s=FAULT_S)
    return f.t, f.v, f.i, f.soc, f.t, FAULT_S + DAYS_S, {SKIP_JUMP}


CASES: dict[str, Callable[[Battery], Case]] = {
    'future stamp': future_stamp, 'near-future stamp': near_future_stamp,
    'current burst': current_burst, 'drop-out 600 s': drop_out,
    'drop-out 120 s': short_drop_out, 'days of rest': days_of_rest}


def run(battery: Battery, case: Case, config: TrackerConfig,
        fast: bool = True) -> tuple[float, float, set[str], SocTracker, float]:
    """Worst SOC error before the fault (from 60 s) and from 60 s after its end, the kinds
    skipped, the tracker, and the error of the first estimate after the fault in its stds."""
    t, v, i, soc, real_t, end, _ = case
    tracker = SocTracker(battery, config, fast=fast)
    before, after, kinds, first_z = 0.0, 0.0, set(), None
    for k in range(t.size):
        out = tracker.update(Sample(float(t[k]), float(v[k]), float(i[k])))
        if isinstance(out, Skipped):
            kinds.add(out.kind)
            continue
        assert isinstance(out, SocEstimate) and np.isfinite(out.soc)
        error = abs(out.soc - soc[k])
        if RECOVERY_S <= real_t[k] < FAULT_S:   # after the start's own transient
            before = max(before, error)
        elif real_t[k] >= end + RECOVERY_S:
            after = max(after, error)
        if real_t[k] >= end and first_z is None:
            first_z = error / out.soc_std
    assert first_z is not None
    return before, after, kinds, tracker, first_z


@pytest.fixture(scope='module')
def cases(battery: Battery) -> dict[str, Case]:
    return {name: make(battery) for name, make in CASES.items()}


@pytest.mark.parametrize('name', CASES)
@pytest.mark.parametrize('estimator', ['ekf', 'ukf'])
def test_the_estimate_recovers_within_2_percent_in_60_s(battery: Battery, cases: dict[str, Case],
                                                          name: str, estimator: str) -> None:
    case = cases[name]
    before, after, kinds, _, first_z = run(battery, case, TrackerConfig(estimator=estimator))
    assert first_z < 3.0, f'{name}: {first_z:.1f} std off right after the fault'
    assert before < TOLERANCE
    assert after < TOLERANCE, f'{name}: {after:.3%} off 60 s after the fault'
    assert kinds == case[-1]


def test_the_c_step_and_the_python_path_refuse_the_same(battery: Battery,
                                                        cases: dict[str, Case]) -> None:
    case = cases['current burst']
    config = TrackerConfig()
    fast = run(battery, case, config, fast=True)
    slow = run(battery, case, config, fast=False)
    assert fast[2] == slow[2] == {SKIP_CURRENT}
    assert fast[1] == pytest.approx(slow[1], abs=1e-9)


def test_without_the_limits_a_future_stamp_ruins_the_flight(battery: Battery,
                                                             cases: dict[str, Case]) -> None:
    """The case is real: without the jump limit, the samples after it are all refused."""
    t, v, i, soc, real_t, end, _ = cases['future stamp']
    loose = TrackerConfig(max_jump_s=1e9, relax_s=1e9, reanchor_samples=10 ** 6)
    tracker = SocTracker(battery, loose)
    outs = [tracker.update(Sample(float(a), float(b), float(c))) for a, b, c in zip(t, v, i)]
    k = int(np.searchsorted(real_t, end))
    assert all(isinstance(o, Skipped) and o.kind == SKIP_BACKWARDS for o in outs[k + 1:])


def test_a_run_of_steady_stamps_re_anchors_the_clock(battery: Battery) -> None:
    config = TrackerConfig(reanchor_samples=3)
    tracker = SocTracker(battery, config)
    v = float(battery.model.voltage(battery.model.initial_state(0.8), 5.0))
    assert isinstance(tracker.update(Sample(0.0, v, 5.0)), SocEstimate)
    outs = [tracker.update(Sample(1e6 + 0.1 * k, v, 5.0)) for k in range(4)]
    assert [type(o) for o in outs] == [Skipped, Skipped, SocEstimate, SocEstimate]
    assert isinstance(outs[2], SocEstimate) and outs[2].status == STATUS_WARN
    assert 're-anchored' in outs[2].status_message
    assert tracker.reinitializations == 1
    # Stamps jumping about (not steady) never re-anchor.
    jumpy = SocTracker(battery, config)
    jumpy.update(Sample(0.0, v, 5.0))
    outs = [jumpy.update(Sample(1e6 * (k + 1), v, 5.0)) for k in range(6)]
    assert all(isinstance(o, Skipped) and o.kind == SKIP_JUMP for o in outs)


def test_a_short_gap_grows_the_soc_variance_by_the_unknown_charge(battery: Battery) -> None:
    """Over a 60 s gap at 30 A the charge is known to within 30 A x 60 s."""
    config = TrackerConfig(estimator='cc')
    v = float(battery.model.voltage(battery.model.initial_state(0.8), 30.0))
    tracker = SocTracker(battery, config)
    tracker.update(Sample(0.0, v, 30.0))
    a = tracker.update(Sample(0.2, v, 30.0))
    b = tracker.update(Sample(60.2, v, 30.0))
    assert isinstance(a, SocEstimate) and isinstance(b, SocEstimate)
    assert b.status == STATUS_WARN and 'gap of 60.0 s' in b.status_message
    grown = np.sqrt(b.soc_std ** 2 - a.soc_std ** 2)
    assert grown == pytest.approx(30.0 * 60.0 / (battery.capacity_ah * 3600.0), rel=0.05)


@pytest.mark.parametrize('field, value', [('max_c_rate', 0.0), ('max_jump_s', 1.0),
                                          ('relax_s', -1.0), ('reanchor_samples', 0)])
def test_bad_limits_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        replace(TrackerConfig(), **{field: value})
