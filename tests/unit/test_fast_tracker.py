"""The C step of SocTracker (`bhm_nodes.core._fast_tracker`) is its Python path.

The tracker sends the ordinary sample to the C step and everything else to its Python path,
moving the state between the two. These tests run the same streams through a tracker with the
C step and one without (`fast=False`): every model, OCV and filter the C step takes, irregular
time steps, charge, discharge and rest, and every event that needs the Python path (bad samples,
stamps going backwards, a gap, a divergence, a start under load). Each answer is the same kind
(estimate or skipped, the same status and message), and the numbers agree to round-off: the C
step computes what the float filters compute, in the same order, except `exp`, where numpy's may
differ from the C library's in the last bit.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bhm_nodes import models
from bhm_nodes.core import tracker as tracker_module
from bhm_nodes.core.battery import Battery, FilterTuning, load_battery
from bhm_nodes.models import BatteryModel
from bhm_nodes.models.ocv import TableOcv
from bhm_nodes.core.tracker import Sample, Skipped, SocEstimate, SocTracker, TrackerConfig
from tests.unit.filter_cases import CONFIG, TUNING_2, TUNING_3, _rc2_tables, _thevenin_tables

pytestmark = pytest.mark.skipif(tracker_module.FastTracker is None,
                                reason='bhm_nodes.core._fast_tracker is not built')

RTOL = 1e-9


def _battery(model: BatteryModel, tuning: FilterTuning, base: Battery) -> Battery:
    return dataclasses.replace(base, model=model, tuning=tuning)


def _batteries() -> dict[str, Battery]:
    pack = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    uav = load_battery(CONFIG / 'battery_paper001_uav.yaml')
    return {
        'thevenin_constant': pack,
        'thevenin_tables': _battery(_thevenin_tables(), TUNING_2, pack),
        'thevenin_no_current_noise': _battery(
            _thevenin_tables(), dataclasses.replace(TUNING_2, current_noise_std_a=0.0), pack),
        'rc2_pack': uav,
        'rc2_tables': _battery(_rc2_tables(), TUNING_3, pack),
    }


def _stream(battery: Battery, n: int, seed: int) -> list[Sample]:
    """A flight: irregular steps, discharge at several rates, a charge, a rest, noise."""
    model = battery.model
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.002, 0.2, n)
    t = np.cumsum(dt)
    c = battery.capacity_ah
    current = np.where(t < 0.6 * t[-1], c * (1.0 + 2.0 * np.sin(t / 3.0) ** 2), 0.0)
    current[(t > 0.7 * t[-1]) & (t < 0.8 * t[-1])] = -0.5 * c
    x = model.initial_state(0.8)
    voltages = []
    for k in range(n):
        x = model.step(x, current[k], dt[k])
        voltages.append(float(model.voltage(x, current[k])))
    v = np.asarray(voltages) + rng.normal(0.0, 0.01, n)
    return [Sample(float(t[k]), float(v[k]), float(current[k])) for k in range(n)]


def _events(samples: list[Sample], battery: Battery) -> list[Sample]:
    """The stream with what the C step declines: NaN, a wrong unit, a stamp going backwards, a
    duplicate, a 12 s gap, and a voltage offset large enough to make the filter diverge."""
    out = list(samples)
    k = len(out) // 5
    s = out[k]
    out[k + 1:k + 1] = [Sample(s.t_s + 1e-3, math.nan, s.current_a),
                        Sample(s.t_s + 2e-3, s.voltage_v * 1000.0, s.current_a),
                        Sample(s.t_s - 1.0, s.voltage_v, s.current_a),
                        Sample(s.t_s, s.voltage_v, s.current_a)]
    shifted = []
    for j, smp in enumerate(out):
        if j > 2 * len(out) // 5:
            smp = dataclasses.replace(smp, t_s=smp.t_s + 12.0)
        if 3 * len(out) // 5 < j < 3 * len(out) // 5 + 400:
            smp = dataclasses.replace(smp, voltage_v=smp.voltage_v - 0.2 * battery.v_max_v)
        shifted.append(smp)
    return shifted


def _assert_same(fast: SocEstimate | Skipped, slow: SocEstimate | Skipped, k: int) -> None:
    assert type(fast) is type(slow), k
    if isinstance(slow, Skipped):
        assert fast == slow, k
        return
    assert isinstance(fast, SocEstimate)
    assert (fast.status, fast.status_message) == (slow.status, slow.status_message), k
    assert (fast.t_s, fast.voltage_v, fast.current_a) == (slow.t_s, slow.voltage_v,
                                                          slow.current_a), k
    for name in ('soc', 'soc_std', 'voltage_pred_v', 'innovation_v', 'innovation_std_v'):
        assert getattr(fast, name) == pytest.approx(getattr(slow, name), rel=RTOL, abs=1e-12), \
            (k, name)
    np.testing.assert_allclose(fast.state, slow.state, rtol=RTOL, atol=1e-12, err_msg=str(k))
    np.testing.assert_allclose(fast.covariance, slow.covariance, rtol=RTOL, atol=1e-15,
                               err_msg=str(k))


def _run_both(battery: Battery, config: TrackerConfig,
              samples: list[Sample]) -> tuple[SocTracker, SocTracker]:
    fast, slow = SocTracker(battery, config), SocTracker(battery, config, fast=False)
    assert fast.core is not None and slow.core is None
    for k, sample in enumerate(samples):
        _assert_same(fast.update(sample), slow.update(sample), k)
    return fast, slow


@pytest.mark.parametrize('estimator', ['ekf', 'cc'])
@pytest.mark.parametrize('case', list(_batteries()))
def test_the_c_step_is_the_python_path(case: str, estimator: str) -> None:
    battery = _batteries()[case]
    samples = _stream(battery, 3000, seed=len(case))
    fast, slow = _run_both(battery, TrackerConfig(estimator=estimator, initial_soc=0.8), samples)
    assert fast.core is not None and fast.core.n_steps == len(samples) - 1
    np.testing.assert_allclose(fast.estimator.p, slow.estimator.p, rtol=RTOL, atol=1e-15)


@pytest.mark.parametrize('estimator', ['ekf', 'cc'])
def test_events_take_the_python_path_and_the_state_comes_back(estimator: str) -> None:
    battery = _batteries()['rc2_pack']
    samples = _events(_stream(battery, 4000, seed=3), battery)
    # No initial SOC and a first sample under load: the two start hypotheses run in Python.
    config = TrackerConfig(estimator=estimator, hypothesis_window_s=30.0)
    fast, slow = _run_both(battery, config, samples)
    assert fast.reinitializations == slow.reinitializations
    if estimator == 'ekf':
        assert slow.reinitializations >= 1
    assert fast.start_hypothesis == slow.start_hypothesis
    # Declined at least: the first sample, the four bad ones and the gap.
    assert fast.core is not None and 0.8 * len(samples) < fast.core.n_steps <= len(samples) - 6


def test_a_declined_sample_changes_nothing() -> None:
    battery = _batteries()['thevenin_tables']
    tracker = SocTracker(battery, TrackerConfig(initial_soc=0.8))
    samples = _stream(battery, 50, seed=1)
    for sample in samples:
        tracker.update(sample)
    core = tracker.core
    assert core is not None and core.active
    last = samples[-1]
    before = core.last()
    for bad in (Sample(last.t_s + 1.0, math.nan, 1.0), Sample(last.t_s, last.voltage_v, 1.0),
                Sample(last.t_s + 1.0, 1e3, 1.0), Sample(last.t_s + 60.0, last.voltage_v, 1.0)):
        assert core.step(bad.t_s, bad.voltage_v, bad.current_a) is None
        assert core.last() == before and core.active
    state = core.dump()
    assert not core.active and core.step(last.t_s + 0.1, last.voltage_v, 1.0) is None
    core.load(*state)
    assert core.step(last.t_s + 0.1, last.voltage_v, last.current_a) is not None


def test_reading_the_estimator_brings_the_state_back() -> None:
    battery = _batteries()['rc2_tables']
    samples = _stream(battery, 400, seed=2)
    config = TrackerConfig(initial_soc=0.8)
    fast, slow = SocTracker(battery, config), SocTracker(battery, config, fast=False)
    for k, sample in enumerate(samples):
        _assert_same(fast.update(sample), slow.update(sample), k)
        if k % 97 == 0:   # a reader mid-flight, then a write through the estimator
            np.testing.assert_allclose(fast.estimator.x, slow.estimator.x, rtol=RTOL)
            assert fast.core is not None and not fast.core.active
            for t in (fast, slow):
                t.estimator.p = t.estimator.p * 1.5
    assert fast.core is not None and fast.core.n_steps > len(samples) // 2


def test_the_c_step_takes_every_ekf_and_coulomb_counter() -> None:
    pack = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    edge = load_battery(CONFIG / 'battery_paper002_edge540t.yaml')
    assert SocTracker(pack, TrackerConfig(estimator='ukf')).core is None
    for battery, estimator in ((pack, 'ekf_joint'), (edge, 'ekf'), (edge, 'cc')):
        assert SocTracker(battery, TrackerConfig(estimator=estimator)).core is not None
    tracker = SocTracker(pack, TrackerConfig())
    assert tracker.core is not None
    tracker.estimator = SocTracker(pack, TrackerConfig()).estimator   # another object: no C
    assert tracker.core is None


def test_without_the_extension_everything_takes_python(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tracker_module, 'FastTracker', None)
    battery = _batteries()['thevenin_constant']
    tracker = SocTracker(battery, TrackerConfig(initial_soc=0.8))
    assert tracker.core is None
    assert isinstance(tracker.update(_stream(battery, 2, seed=0)[0]), SocEstimate)


def test_bad_construction_is_refused() -> None:
    tracker = SocTracker(_batteries()['thevenin_tables'], TrackerConfig(initial_soc=0.5))
    est = tracker.estimator
    params = est.model.params.tolist()
    spec = tracker._spec().tolist()
    address = tracker_module.tracker_kernel.ordinary_address()
    cls = tracker_module.FastTracker
    for bad in ((0, params, spec, 2), (address, params, spec, 0), (address, params, spec, 5),
                (address, ['a'], spec, 2), (address, params, None, 2)):
        with pytest.raises((ValueError, TypeError)):
            cls(*bad)
    core = cls(address, params, spec, 2)
    with pytest.raises(RuntimeError):
        core.__init__(address, params, spec, 2)   # once only
    with pytest.raises(ValueError):
        core.load((0.5,), ((1.0, 0.0), (0.0, 1.0)), 0.0, 12.0, 1.0, 0.0, 0.0)
    with pytest.raises(RuntimeError):
        cls.__new__(cls).step(0.0, 1.0, 1.0)
