"""The ground-station monitor's view model and rendering (ROS-free), with an injected clock."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

from bhm_nodes.core.alerts import Level
from bhm_nodes.ground_station.view import (DiagnosticReading,
                                    EodReading, MonitorState, PublisherQos, SocReading,
                                    StateReading, accepts, battery_from_topic, battery_key,
                                    format_age, format_rul, format_soc, render, subscription_qos)


def soc(value: float = 0.623, std: float = 0.012, *, status: int = 0, message: str = '',
        frame_id: str = 'b1') -> SocReading:
    return SocReading(soc=value, soc_std=std, voltage_v=22.41, current_a=18.25, estimator='ekf',
                      status=status, status_message=message, frame_id=frame_id)


def eod(method: str = 'unscented', stamp_s: float = 100.0, rul: float = 312.0, *,
        lower: float = 280.0, upper: float = 350.0, warning: int = 0, message: str = '',
        reached: bool = True, frame_id: str = 'b1') -> EodReading:
    return EodReading(method=method, stamp_s=stamp_s, rul_mean_s=rul, rul_lower_s=lower,
                      rul_upper_s=upper, horizon_reached=reached, horizon_s=3600.0,
                      warning=warning, warning_message=message, frame_id=frame_id)


def row(block: str, label: str) -> list[str]:
    """The cells of a battery's row (columns are separated by two or more spaces)."""
    for line in block.splitlines():
        cells = [c for c in line.split('  ') if c.strip()]
        if cells and cells[0].strip() == label:
            return [c.strip() for c in cells]
    raise AssertionError(f'no row {label!r} in\n{block}')


def test_soc_and_uncertainty_are_formatted_in_percent() -> None:
    assert format_soc(0.623, 0.012) == '62.3 ± 1.2 %'
    assert format_soc(0.5, 0.0068) == '50.0 ± 0.68 %'
    assert format_soc(1.0, 0.0) == '100.0 ± 0.00 %'
    assert format_soc(math.nan, 0.01) == 'n/a'
    assert format_soc(0.5, math.nan) == '50.0 ± n/a %'
    assert format_soc(math.inf, 0.01) == 'n/a'


def test_rul_with_bounds_unreached_bounds_and_no_eod_within_the_horizon() -> None:
    assert format_rul(eod(rul=312.4, lower=279.6, upper=350.2)) == '312 s [280, 350]'
    assert format_rul(eod(upper=math.inf)) == '312 s [280, inf]'
    assert format_rul(eod(rul=math.inf, reached=False)) == '> 3600 s'
    assert format_rul(eod(lower=math.nan)) == '312 s [n/a, 350]'
    nothing = EodReading('x', 0.0, math.nan, math.nan, math.nan, horizon_reached=True,
                         horizon_s=math.nan)
    assert format_rul(nothing) == 'beyond horizon'


def test_ages_are_short_and_readable() -> None:
    assert format_age(0.04) == '0.0 s'
    assert format_age(3.45) == '3.5 s'
    assert format_age(42.0) == '42 s'
    assert format_age(600.0) == '10 min'
    assert format_age(4 * 3600.0) == '4 h'
    assert format_age(-0.5) == '0.0 s'      # clocks never run backwards on screen
    assert format_age(math.nan) == '-'


def test_a_battery_row_shows_every_value() -> None:
    state = MonitorState()
    state.on_soc('/b1', soc(), now_s=10.0)
    state.on_eod('/b1', eod(), now_s=9.5)
    cells = row(render(state, 10.4), 'b1')
    assert cells == ['b1', 'live', 'OK', '62.3 ± 1.2 %', '22.41 V', '18.2 A', '312 s [280, 350]',
                     'unscented', '0.4 s', '0.9 s']


def test_silent_after_the_silence_time_and_back_to_live() -> None:
    state = MonitorState(silence_s=3.0)
    for k in range(6):
        state.on_soc('b1', soc(0.9 - 0.01 * k), now_s=100.0 + k)
    assert row(render(state, 107.9), 'b1')[1] == 'live'          # 2.9 s after the last
    block = render(state, 108.1)
    cells = row(block, 'b1')
    assert cells[1] == 'SILENT' and cells[3] == '85.0 ± 1.2 %'   # last values stay visible
    assert 'b1: SILENT, no message for 3.1 s' in block
    state.on_soc('b1', soc(0.84), now_s=109.0)
    assert row(render(state, 109.5), 'b1')[1] == 'live'


def test_a_requested_battery_that_never_published_is_shown_as_no_data_yet() -> None:
    state = MonitorState(batteries=['b1', '/b2/'])
    state.on_soc('/b1', soc(), now_s=1.0)
    block = render(state, 1.5)
    assert row(block, 'b2')[1:3] == ['no data yet', '-']
    assert row(block, 'b1')[1] == 'live'
    assert not state.all_have_data() and state.any_has_data()


def test_a_battery_appearing_later_gets_its_row() -> None:
    state = MonitorState()
    assert 'no battery seen yet (looking on domain 7)' in render(state, 0.0,
                                                                 empty_hint='looking on domain 7')
    state.on_soc('/b1', soc(), now_s=1.0)
    assert 'b2' not in render(state, 1.0)
    state.add_battery('/b2')
    assert row(render(state, 2.0), 'b2')[1] == 'no data yet'
    state.on_soc('/b2', soc(0.4, frame_id='b2'), now_s=2.5)
    assert row(render(state, 3.0), 'b2')[3] == '40.0 ± 1.2 %'


def test_battery_namespaces_from_topic_names() -> None:
    assert battery_from_topic('/b1/bhm/soc') == '/b1'
    assert battery_from_topic('/b1/bhm/eod') == '/b1'
    assert battery_from_topic('/drone/b2/bhm/eod') == '/drone/b2'
    assert battery_from_topic('/bhm/soc') == '/'
    assert battery_from_topic('/bhm/aircraft/eod') is None
    assert battery_from_topic('/b1/bhm/battery_state') is None
    assert battery_from_topic('/b1/bhm/soc_raw') is None
    assert battery_key('b1') == battery_key('/b1/') == '/b1'


def test_level_is_the_worst_of_prediction_estimate_diagnostics_and_health() -> None:
    state = MonitorState(silence_s=3.0)
    state.on_soc('/b1', soc(), now_s=10.0)
    assert state.level(state.batteries['/b1'], 10.0).level == Level.OK
    state.on_eod('/b1', eod(warning=1, message='RUL 100 s below the low threshold'), 10.0)
    level = state.level(state.batteries['/b1'], 10.0)
    assert (level.level, level.notes) == (Level.WARN, ('rul: RUL 100 s below the low threshold',))
    state.on_diagnostics([DiagnosticReading('bhm/b1/estimator', 2, 'SOC critical: 12.0%')], 10.0)
    level = state.level(state.batteries['/b1'], 10.5)
    assert level.level == Level.CRITICAL and 'estimator: SOC critical: 12.0%' in level.notes
    block = render(state, 10.5)
    assert row(block, 'b1')[2] == 'CRITICAL' and '  b1: estimator: SOC critical: 12.0%' in block
    # A status older than the silence time no longer counts; the prediction's warning still does.
    assert state.level(state.batteries['/b1'], 13.6).level == Level.WARN
    state.on_state('/b1', StateReading(22.4, 18.0, health=2), 14.0)     # OVERHEAT
    level = state.level(state.batteries['/b1'], 14.0)
    assert level.level == Level.CRITICAL and 'health: OVERHEAT' in level.notes


def test_a_warning_passed_on_by_several_nodes_is_one_note() -> None:
    state = MonitorState()
    text = 'RUL lower 0 s critical (threshold 60 s)'
    state.on_soc('/b1', soc(), now_s=0.0)
    state.on_eod('/b1', eod(warning=2, message=text), now_s=0.0)
    state.on_diagnostics([DiagnosticReading('bhm/b1/estimator', 2, f'prognoser: {text}'),
                          DiagnosticReading('bhm/b1/prognoser', 2, text)], now_s=0.0)
    # DEAD is how the estimator writes a critical warning into BatteryState: no extra note.
    state.on_state('/b1', StateReading(20.0, 20.0, health=3), now_s=0.0)
    level = state.level(state.batteries['/b1'], 0.0)
    assert level.notes == (f'rul, estimator, prognoser: {text}',)
    state.on_state('/b1', StateReading(20.0, 20.0, health=2), now_s=0.0)     # a driver's fault
    level = state.level(state.batteries['/b1'], 0.0)
    assert level.notes == (f'rul, estimator, prognoser: {text}', 'health: OVERHEAT')
    alone = MonitorState()
    alone.on_state('/b2', StateReading(20.0, 20.0, health=3), now_s=0.0)
    level = alone.level(alone.batteries['/b2'], 0.0)
    assert (level.level, level.notes) == (Level.CRITICAL, ('health: DEAD',))
    state.on_diagnostics([DiagnosticReading('bhm/b1/estimator', 1, 'SOC low: 20.0%'),
                          DiagnosticReading('bhm/b1/prognoser', 2, 'SOC critical: 20.0%')], 0.0)
    notes = state.level(state.batteries['/b1'], 0.0).notes
    assert 'estimator: SOC low: 20.0%' in notes and 'prognoser: SOC critical: 20.0%' in notes


def test_the_estimate_status_counts_and_unknown_codes_are_warnings() -> None:
    state = MonitorState()
    state.on_soc('/b1', soc(status=1, message='gap of 7.0 s'), now_s=0.0)
    assert state.level(state.batteries['/b1'], 0.0).notes == ('estimate: gap of 7.0 s',)
    state.on_soc('/b1', soc(), now_s=0.0)
    state.on_state('/b1', StateReading(22.0, 10.0, health=42), now_s=0.0)
    state.on_eod('/b1', eod(warning=7), now_s=0.0)
    level = state.level(state.batteries['/b1'], 0.0)
    assert level.level == Level.WARN and 'health: unknown code 42' in level.notes


def test_diagnostics_of_unrelated_nodes_and_batteries_are_ignored() -> None:
    state = MonitorState()
    state.on_soc('/b1', soc(), now_s=0.0)
    state.on_diagnostics([
        DiagnosticReading('motor_driver: temperature', 2, 'hot'),
        DiagnosticReading('bhm/aircraft', 2, 'limited by b2'),
        DiagnosticReading('bhm/b2/estimator', 2, 'SOC critical'),
        DiagnosticReading('bhm//estimator', 2, 'empty id'),
        DiagnosticReading('', 2, 'no name'),
    ], now_s=0.0)
    assert state.level(state.batteries['/b1'], 0.0).level == Level.OK


def test_diagnostics_match_the_battery_id_when_it_differs_from_the_namespace() -> None:
    state = MonitorState()
    state.on_soc('/drone1/front', soc(frame_id='pack_a'), now_s=0.0)
    state.on_diagnostics([DiagnosticReading('bhm/pack_a/prognoser', 1, 'RUL low: 100 s'),
                          DiagnosticReading('bhm/drone1/front/estimator', 3, 'old')], 0.0)
    level = state.level(state.batteries['/drone1/front'], 0.0)
    assert level.level == Level.WARN
    assert set(level.notes) == {'prognoser: RUL low: 100 s', 'estimator: old (stale)'}


def test_the_method_shown_is_the_one_that_leads_each_prediction() -> None:
    state = MonitorState()
    # A latched history can start in the middle of a prediction: the oldest stamp's first
    # method is missing. The leader of the latest stamp is the prognoser's first method.
    for method, stamp in (('voltage_sim_mean_power', 10.0), ('soc_slope_ema', 10.0),
                          ('unscented', 20.0), ('voltage_sim_mean_power', 20.0),
                          ('soc_slope_ema', 20.0)):
        state.on_eod('/b1', eod(method, stamp, rul=500.0 - stamp), now_s=1.0)
    cells = row(render(state, 1.0), 'b1')
    assert cells[6:8] == ['480 s [280, 350]', 'unscented']
    chosen = MonitorState(method='soc_slope_ema')
    chosen.on_eod('/b1', eod('unscented', 20.0, rul=400.0), now_s=1.0)
    assert row(render(chosen, 1.0), 'b1')[6] == '-'
    chosen.on_eod('/b1', eod('soc_slope_ema', 20.0, rul=410.0), now_s=1.0)
    assert row(render(chosen, 1.0), 'b1')[6:8] == ['410 s [280, 350]', 'soc_slope_ema']


def test_bad_values_are_shown_not_fatal() -> None:
    state = MonitorState()
    nan = math.nan
    state.on_soc('/b1', SocReading(nan, nan, nan, nan, status=9), now_s=0.0)
    state.on_eod('/b1', EodReading('', 0.0, nan, nan, nan, horizon_reached=True,
                                   horizon_s=nan), now_s=0.0)
    state.on_state('/b1', StateReading(math.inf, -math.inf, health=255), now_s=0.0)
    state.on_bad_message('/b1/bhm/soc: ValueError: boom')
    block = render(state, 0.5)
    cells = row(block, 'b1')
    assert cells[2:7] == ['WARN', 'n/a', 'n/a', 'n/a', 'beyond horizon']
    assert 'unreadable messages: 1 (last: /b1/bhm/soc: ValueError: boom)' in block


def test_battery_state_gives_voltage_and_current_without_an_estimate() -> None:
    state = MonitorState()
    state.on_state('/b1', StateReading(21.987, 12.34, health=1), now_s=0.0)
    assert row(render(state, 0.0), 'b1')[1:6] == ['live', 'OK', '-', '21.99 V', '12.3 A']


def test_aircraft_summary_line() -> None:
    state = MonitorState()
    state.on_aircraft('/', eod('aircraft_min(unscented)', rul=95.0, lower=70.0, upper=130.0,
                               warning=1, message='stale: b1', frame_id='b2'), now_s=5.0)
    block = render(state, 5.5)
    assert ('aircraft: limited by b2, RUL 95 s [70, 130], WARN, age 0.5 s; stale: b1'
            in block.splitlines())


def test_colour_only_when_asked() -> None:
    state = MonitorState()
    state.on_soc('/b1', soc(), now_s=0.0)
    state.on_soc('/b2', soc(frame_id='b2'), now_s=9.0)
    assert '\x1b' not in render(state, 10.0)
    coloured = render(state, 10.0, color=True)
    silent = next(line for line in coloured.splitlines() if 'SILENT' in line and 'b1' in line)
    assert silent.startswith('\x1b[1;31m') and silent.endswith('\x1b[0m')
    live = next(line for line in coloured.splitlines() if line.startswith('b2'))
    assert '\x1b' not in live


def test_subscription_qos_follows_the_publishers() -> None:
    latched = PublisherQos(reliable=True, transient_local=True)
    reliable = PublisherQos(reliable=True, transient_local=False)
    best_effort = PublisherQos(reliable=False, transient_local=False)
    assert subscription_qos([]) == latched                       # what the bhm outputs offer
    assert subscription_qos([latched]) == latched
    assert subscription_qos([latched, reliable]) == reliable
    assert subscription_qos([latched, best_effort]) == best_effort
    assert accepts(latched, [latched]) and not accepts(latched, [latched, reliable])
    assert not accepts(reliable, [best_effort]) and accepts(best_effort, [latched, best_effort])


def test_invalid_silence_time_is_refused() -> None:
    with pytest.raises(ValueError, match='silence_s must be a positive number of seconds'):
        MonitorState(silence_s=0.0)
    with pytest.raises(ValueError, match='got nan'):
        MonitorState(silence_s=math.nan)


def test_the_view_imports_no_ros() -> None:
    code = ('import sys, bhm_nodes.ground_station.view\n'
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'"
            " or m.split('.')[0].endswith('_msgs'))))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ''
