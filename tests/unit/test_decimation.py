"""The ground link's decimation: one message per period of stamp time and key, warnings at once."""
from __future__ import annotations

import math

import pytest

from bhm_nodes.ground_station.decimation import Decimator


def passed(decimator: Decimator, stamps: list[float], levels: list[int] | None = None,
           key: str = 'soc') -> list[int]:
    levels = levels or [0] * len(stamps)
    return [i for i, (t, lv) in enumerate(zip(stamps, levels)) if decimator.offer(key, t, lv)]


def test_ten_hertz_stamps_give_one_message_a_second_on_the_second() -> None:
    # Stamps summed in steps of 0.1 s fall just short of each whole second: still on time.
    stamps, t = [], 50.0
    for _ in range(31):
        stamps.append(t)
        t += 0.1
    assert passed(Decimator(1.0), stamps) == [0, 10, 20, 30]


def test_a_change_of_warning_level_passes_at_once_both_ways() -> None:
    stamps = [0.1 * i for i in range(31)]
    levels = [1 if 14 <= i < 17 else 0 for i in range(31)]
    # The period restarts at every message passed.
    assert passed(Decimator(1.0), stamps, levels) == [0, 10, 14, 17, 27]


def test_keys_are_decimated_apart() -> None:
    d = Decimator(1.0)
    out = [(key, t) for t in (0.0, 0.5, 1.0) for key in ('unscented', 'soc_slope_ema')
           if d.offer(key, t)]
    assert out == [('unscented', 0.0), ('soc_slope_ema', 0.0), ('unscented', 1.0),
                   ('soc_slope_ema', 1.0)]


def test_a_stream_that_starts_again_is_not_held_back() -> None:
    # A replay that loops: its stamps go back to the start; the first of the new pass goes out.
    assert passed(Decimator(1.0), [10.0, 10.5, 11.0, 0.0, 0.5, 1.0]) == [0, 2, 3, 5]


def test_period_zero_passes_everything_and_a_non_finite_stamp_changes_nothing() -> None:
    assert passed(Decimator(0.0), [0.0, 0.0, 0.1]) == [0, 1, 2]
    d = Decimator(1.0)
    assert passed(d, [0.0, math.nan, 0.5, 1.0]) == [0, 1, 3]


@pytest.mark.parametrize('period', [-1.0, math.inf, math.nan])
def test_a_bad_period_is_refused(period: float) -> None:
    with pytest.raises(ValueError, match='period_s must be finite and >= 0'):
        Decimator(period)
