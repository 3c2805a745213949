"""Warning levels with hysteresis."""
from __future__ import annotations

import math

import pytest

from bhm_nodes.core.alerts import (Level, BatteryWarnings,
                                   LevelWithHysteresis, Thresholds, WarningConfig)


def test_levels_rise_at_once_and_fall_only_past_the_margin() -> None:
    level = LevelWithHysteresis(Thresholds(warn=0.25, critical=0.15, hysteresis=0.02))
    seq = [(0.5, Level.OK), (0.249, Level.WARN), (0.26, Level.WARN), (0.269, Level.WARN),
           (0.271, Level.OK), (0.1, Level.CRITICAL), (0.16, Level.CRITICAL),
           (0.171, Level.WARN), (0.16, Level.WARN), (0.149, Level.CRITICAL),
           (math.nan, Level.CRITICAL), (0.9, Level.OK)]
    for value, expected in seq:
        assert level.update(value) == expected, value


def test_noise_around_a_threshold_does_not_flicker() -> None:
    level = LevelWithHysteresis(Thresholds(warn=100.0, critical=50.0, hysteresis=10.0))
    changes, last = 0, level.level
    for k in range(200):
        value = 100.0 + (4.0 if k % 2 else -4.0)
        if level.update(value) != last:
            changes += 1
            last = level.level
    assert changes == 1


@pytest.mark.parametrize('hysteresis', [0.0, 0.02])
def test_the_band_is_where_the_level_holds(hysteresis: float) -> None:
    """`band()` is exactly the values `update` keeps the present level for (the estimator's C
    sample path goes back to Python when the SOC leaves it)."""
    th = Thresholds(warn=0.25, critical=0.15, hysteresis=hysteresis)
    edges = [th.critical, th.warn, th.critical + hysteresis, th.warn + hysteresis]
    values = sorted({v + d for v in edges for d in (-1e-12, 0.0, 1e-12)} | {0.0, 0.2, 0.5, 1.0})
    for start in (0.5, 0.2, 0.1):
        for value in values:
            level = LevelWithHysteresis(th)
            level.update(start)
            before = level.level
            lo, hi = level.band()
            assert (level.update(value) == before) == (lo <= value < hi), (start, value)


def test_threshold_validation() -> None:
    with pytest.raises(ValueError, match='must not exceed warn threshold'):
        Thresholds(warn=0.1, critical=0.2, hysteresis=0.0)
    with pytest.raises(ValueError, match='hysteresis must be >= 0'):
        Thresholds(warn=0.3, critical=0.2, hysteresis=-1.0)


def warnings(**kw: object) -> BatteryWarnings:
    return BatteryWarnings(WarningConfig(
        soc=Thresholds(0.25, 0.15, 0.02), rul=Thresholds(120.0, 60.0, 10.0), **kw))


def test_battery_level_is_the_worse_of_soc_and_rul() -> None:
    w = warnings()
    assert w.update_soc(0.5) == Level.OK and w.message == ''
    assert w.update_rul(200.0, 100.0) == Level.WARN          # the lower bound by default
    assert w.rul_level == Level.WARN and 'RUL lower 100 s low' in w.message
    assert w.update_soc(0.1) == Level.CRITICAL
    assert w.message.startswith('SOC 10.0% critical (threshold 15%)')
    assert w.update_rul(500.0, 400.0) == Level.CRITICAL      # SOC still critical
    assert w.rul_level == Level.OK


def test_rul_reserve_and_statistic() -> None:
    w = warnings(rul_reserve_s=300.0, rul_statistic='mean')
    assert w.update_rul(400.0, 10.0) == Level.WARN            # 100 s left after the reserve
    assert 'after the 300 s reserve' in w.message
    assert w.update_rul(350.0, math.nan) == Level.CRITICAL
    w = warnings()
    assert w.update_rul(100.0, math.nan) == Level.WARN         # no bound: the mean is used
    assert w.update_rul(math.nan, math.nan) == Level.WARN      # NaN keeps the level
    with pytest.raises(ValueError, match='rul_statistic'):
        warnings(rul_statistic='median')
    with pytest.raises(ValueError, match='rul_reserve_s'):
        warnings(rul_reserve_s=-1.0)
