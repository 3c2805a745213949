"""Whole-recording checks (order, units, swapped columns, current sign) and the tools' exit 2."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.core.input_checks import InputLimits, InputWatch, check_samples
from bhm_nodes.tools.evaluate import main as evaluate_main
from bhm_nodes.tools.identify import main as identify_main
from tests.unit.fault_cases import flight
from tests.unit.test_identify_inputs import CAPACITY_AH, small_hppc

# What each fault does to (time, voltage, current), the kind found and words of the message.
FAULTS = {
    'reversed': (lambda t, v, i: (t[::-1], v[::-1], i[::-1]), 'order', 'reverse order'),
    'time in ms': (lambda t, v, i: (1000.0 * t, v, i), 'time unit', 'ms'),
    'current in mA': (lambda t, v, i: (t, v, 1000.0 * i), 'current unit', 'mA'),
    'voltage in mV': (lambda t, v, i: (t, 1000.0 * v, i), 'voltage unit', 'mV'),
    'columns swapped': (lambda t, v, i: (t, i, v), 'swapped', 'swapped'),
    'sign flipped': (lambda t, v, i: (t, v, -i), 'current sign',
                     '--current-sign discharge-negative'),
}


@pytest.fixture(scope='module')
def battery() -> Battery:
    return load_battery(packaged_battery_file())


@pytest.fixture(scope='module')
def samples(battery: Battery) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = flight(battery, 300.0)
    return f.t, f.v, f.i


def test_a_clean_flight_passes(battery: Battery, samples: tuple) -> None:
    assert check_samples(*samples, InputLimits.of_battery(battery)) is None


@pytest.mark.parametrize('fault', FAULTS)
def test_each_fault_is_named_with_its_fix(battery: Battery, samples: tuple, fault: str) -> None:
    make, kind, words = FAULTS[fault]
    problem = check_samples(*make(*samples), InputLimits.of_battery(battery))
    assert problem is not None and problem.kind == kind
    assert words in problem.message and '\n' not in problem.message


def test_a_constant_current_discharge_read_with_the_wrong_sign(battery: Battery) -> None:
    """No current steps to regress: charging while the voltage falls tells the sign."""
    t = np.arange(0.0, 3000.0, 10.0)
    v = np.linspace(25.0, 20.0, t.size)
    problem = check_samples(t, v, np.full(t.size, -6.0), InputLimits.of_battery(battery),
                            current_sign='discharge-negative')
    assert problem is not None and '--current-sign discharge-positive' in problem.message
    assert check_samples(t, v, np.full(t.size, 6.0), InputLimits.of_battery(battery)) is None


def test_the_watch_judges_windows_and_restarts(battery: Battery) -> None:
    t = np.arange(0.0, 120.0, 0.1)   # a load stepping every second, an ohmic drop of 50 mOhm
    i = 10.0 + 20.0 * (np.floor(t) % 2)
    v = 24.0 - 0.05 * i - 0.001 * t
    watch = InputWatch(InputLimits.of_battery(battery), sign_fix='fix the publisher',
                       max_step_s=5.0, window_s=20.0)
    for a, b, c in zip(t, v, i):   # the current steps of several windows judge the sign
        watch.add(a, b, -c)
    assert watch.sign_judged and watch.problem is not None
    assert watch.problem.kind == 'current sign' and 'fix the publisher' in watch.problem.message
    watch = InputWatch(InputLimits.of_battery(battery), sign_fix='', max_step_s=5.0)
    for a, b, c in zip(t, v, i):
        watch.add(a, b, c)
    assert watch.judged >= 1 and watch.sign_judged and watch.problem is None
    watch.restart()
    judged = watch.judged
    for k in range(60):   # a window broken by restarts is never judged
        watch.add(1000.0 + 0.2 * k, 22.0, 10.0)
        watch.restart()
    assert watch.judged == judged
    # Stamps in ms: every step longer than a gap.
    for k in range(60):
        watch.add(200.0 * k, 22.0, 10.0)
    assert watch.problem is not None and watch.problem.kind == 'time unit'


@pytest.mark.parametrize('fault', FAULTS)
def test_bhm_evaluate_exits_2_with_one_line(samples: tuple, fault: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    t, v, i = FAULTS[fault][0](*samples)
    csv = tmp_path / 'flight.csv'
    csv.write_text('time_s,voltage_v,current_a\n' + ''.join(
        f'{a:.3f},{b:.5f},{c:.5f}\n' for a, b, c in zip(t, v, i)), encoding='utf-8')
    code = evaluate_main([str(csv), '--output', str(tmp_path / 'out'), '--quiet'])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('bhm-evaluate: ')
    assert FAULTS[fault][2] in err
    assert not (tmp_path / 'out').exists()


def test_bhm_identify_refuses_a_current_in_ma(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rec = small_hppc()
    csv = tmp_path / 'hppc.csv'
    csv.write_text('time_s,voltage_v,current_a\n' + ''.join(
        f'{a:.4f},{b:.6f},{1000.0 * c:.6f}\n'
        for a, b, c in zip(rec.time_s, rec.voltage_v, rec.current_a)), encoding='utf-8')
    code = identify_main([str(csv), '--model', 'thevenin', '--capacity-ah', str(CAPACITY_AH),
                          '--output', str(tmp_path / 'cell.yaml')])
    err = capsys.readouterr().err
    assert code == 2 and err.count('\n') == 1 and 'in mA' in err
    assert not (tmp_path / 'cell.yaml').exists()
