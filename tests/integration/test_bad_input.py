"""Bad input through real processes: clear errors at start-up, skipped samples at run time."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from bhm_msgs.msg import SocEstimate
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.tracker import SKIP_JUMP, SKIP_KINDS
from bhm_nodes.config.share import packaged_battery_file, sample_bag, share_file

from .conftest import BIN, Graph, Probe


def write_flight_csv(path: Path, rows: list[tuple[float, float, float]]) -> Path:
    lines = ['time_s,voltage_v,current_a'] + [f'{t!r},{v!r},{i!r}' for t, v, i in rows]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


def clean_rows(n: int) -> list[tuple[float, float, float]]:
    battery = load_battery(packaged_battery_file())
    model = battery.model
    x = model.initial_state(0.9)
    rows = []
    for k in range(n):
        current = 15.0 + 5.0 * math.sin(k / 10.0)
        x = model.step(x, current, 0.1)
        rows.append((100.0 + 0.1 * k, float(model.voltage(x, current)), current))
    return rows


def test_estimator_skips_bad_samples_and_keeps_running(graph: Graph, probe: Probe,
                                                       tmp_path: Path) -> None:
    rows = clean_rows(300)
    bad = {
        50: (rows[50][0], math.nan, rows[50][2]),           # NaN voltage
        80: (rows[80][0], rows[80][1], math.inf),           # infinite current
        120: (rows[118][0], rows[120][1], rows[120][2]),    # stamp going backwards
        121: (rows[120][0] - 0.1, rows[121][1], rows[121][2]),  # duplicate of the previous good
        150: (rows[150][0], rows[150][1] * 1000.0, rows[150][2]),  # millivolts
        200: (rows[200][0], rows[200][1], 1e9),             # a current no battery gives
    }
    data = [bad.get(k, row) for k, row in enumerate(rows)]
    csv = write_flight_csv(tmp_path / 'bad.csv', data)
    probe.subscribe('/b1/bhm/soc', SocEstimate, latched=True)
    probe.subscribe('/diagnostics', DiagnosticArray)
    graph.start('estimator', 'estimator', {'initial_soc': 0.9, 'diagnostics_period_s': 0.3})
    probe.wait_for_publishers({'/b1/bhm/soc': 1})
    # The replay's writer matching the estimator's reader does not mean the reader has matched
    # it (a best-effort sample before that is lost): the start delay covers the other side.
    graph.start('replay', 'sensor_replay', {'file': str(csv), 'rate': 10.0,
                                            'wait_for_subscribers': 1, 'start_delay_s': 3.0})
    assert graph.wait('replay', timeout_s=60) == 0, graph.log('replay')
    good = len(rows) - len(bad)
    probe.wait_for(lambda: len(probe.get('/b1/bhm/soc')) >= good, timeout_s=10)
    socs = probe.get('/b1/bhm/soc')
    assert len(socs) == good, graph.log('estimator')
    assert graph.procs['estimator'].poll() is None
    log = graph.log('estimator')
    # Each kind of problem is told, however close together they come (a stamp jumping ahead
    # would hold the replay, which keeps the recording's pace: tests/nodes/test_fault_injection).
    for kind in set(SKIP_KINDS) - {SKIP_JUMP}:
        assert f'skipped sample ({kind})' in log, log
    # ... and the diagnostics count them by kind and warn while they come.
    name = 'bhm/b1/estimator'
    probe.wait_for(lambda: probe.last_values(name).get('samples_skipped') == '6', timeout_s=5)
    assert {k: v for k, v in probe.last_values(name).items() if k.startswith('skipped_')} == {
        'skipped_non_finite': '2', 'skipped_implausible_voltage': '1',
        'skipped_duplicate_stamp': '1', 'skipped_stamp_going_backwards': '1',
        'skipped_implausible_current': '1', 'skipped_stamp_jumping_ahead': '0'}
    assert any(s.level == DiagnosticStatus.WARN and 'samples skipped since the last report' in
               s.message for s in probe.statuses(name))
    # The state is sane after the bad samples: the SOC keeps following the discharge.
    assert all(math.isfinite(m.soc) and 0.0 <= m.soc <= 1.0 for m in socs)
    assert abs(socs[-1].soc - (0.9 - 300 * 0.1 * 15.0 / (6.0 * 3600.0))) < 0.01


def run_node(executable: str, env: dict[str, str], *params: str,
             timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    args = [str(BIN / executable), '--ros-args']
    for p in params:
        args += ['-p', p]
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout_s)


def fatal_lines(result: subprocess.CompletedProcess[str]) -> list[str]:
    return [line for line in (result.stdout + result.stderr).splitlines() if 'FATAL' in line]


def test_replay_of_a_csv_with_a_missing_column(ros_env: dict[str, str], tmp_path: Path) -> None:
    csv = tmp_path / 'f.csv'
    csv.write_text('time_s,volts,current_a\n0,24,20\n')
    result = run_node('sensor_replay', ros_env, f'file:={csv}')
    assert result.returncode == 1
    (line,) = fatal_lines(result)
    assert 'missing column(s) voltage_v' in line and 'needs at least time_s, voltage_v' in line


@pytest.mark.parametrize('damage', ['garbage', 'truncated'])
def test_replay_of_a_corrupt_bag(ros_env: dict[str, str], tmp_path: Path, damage: str) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(sample_bag(), bag)
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    if damage == 'garbage':
        mcap.write_bytes(data[:2000] + b'\xff' * 5000 + data[7000:])
    else:
        mcap.write_bytes(data[: len(data) // 2])
    result = run_node('sensor_replay', ros_env, f'file:={mcap}', 'rate:=0.0')
    assert result.returncode == 1, result.stderr
    (line,) = fatal_lines(result)
    # A bag cut inside its only chunk has no complete record left to recover (recordings.bags).
    assert 'cannot read bag' in line or 'no complete record' in line


@pytest.mark.parametrize('executable, param, message', [
    ('estimator', 'estimator:=particle', "parameter 'estimator' must be one of"),
    ('estimator', 'initial_soc:=1.5', 'out of range'),
    ('estimator', 'battery_file:=/no/such/battery.yaml', 'cannot read battery file'),
    ('estimator', 'executor:=fast', "parameter 'executor' must be one of"),
    ('prognoser', 'period_s:=0.0', 'out of range'),
    ('prognoser', 'methods:=[oracle]', 'unknown prognostic methods'),
    ('estimator', 'sample_path:=zero_copy', "parameter 'sample_path' must be one of"),
    ('prognoser', 'sample_path:=zero_copy', "parameter 'sample_path' must be one of"),
    ('prognoser', 'nice:=20', 'out of range'),
    ('sensor_replay', 'rate:=20', 'must be of type float'),
    ('sensor_replay', 'file:=/no/such.bag', 'does not exist'),
    ('estimator', 'estimatr:=ukf', "unknown parameter 'estimatr' (did you mean 'estimator'?)"),
])
def test_a_bad_parameter_stops_the_node_with_one_clear_line(
        ros_env: dict[str, str], executable: str, param: str, message: str) -> None:
    result = run_node(executable, ros_env, param)
    assert result.returncode == 1
    lines = fatal_lines(result)
    assert len(lines) == 1 and message in lines[0], result.stdout + result.stderr
    assert 'Traceback' not in result.stderr


def test_ekf_ffrls_on_a_battery_without_one_rc_branch_is_one_clear_line(
        ros_env: dict[str, str]) -> None:
    rc2 = share_file('config', 'battery_paper001_uav.yaml')
    result = run_node('estimator', ros_env, 'estimator:=ekf_ffrls', f'battery_file:={rc2}')
    assert result.returncode == 1
    (line,) = fatal_lines(result)
    assert 'needs a Thevenin model' in line and 'Traceback' not in result.stderr


def test_a_recorder_with_a_bad_executor_creates_no_bag(ros_env: dict[str, str],
                                                       tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = run_node('recorder', ros_env, f'output:={bag}', 'executor:=fast')
    assert result.returncode == 1
    (line,) = fatal_lines(result)
    assert "parameter 'executor' must be one of" in line
    assert not bag.exists()   # the same output can be used once the parameter is mended


def test_a_battery_file_with_a_missing_key(ros_env: dict[str, str], tmp_path: Path) -> None:
    text = packaged_battery_file().read_text().replace('  r0_ohm: 0.0703\n', '')
    bad = tmp_path / 'battery.yaml'
    bad.write_text(text)
    result = run_node('estimator', ros_env, f'battery_file:={bad}')
    assert result.returncode == 1
    (line,) = fatal_lines(result)
    assert 'missing key model.r0_ohm' in line and str(bad) in line


def test_a_hostile_battery_file_stops_the_node_with_one_line(ros_env: dict[str, str],
                                                             tmp_path: Path) -> None:
    """100 000 nested lists once gave a RecursionError traceback: now one bounded line."""
    bad = tmp_path / 'deep.yaml'
    bad.write_text('name: ' + '[' * 100_000 + ']' * 100_000 + '\n', encoding='utf-8')
    result = run_node('estimator', ros_env, f'battery_file:={bad}')
    assert result.returncode == 1
    (line,) = fatal_lines(result)
    assert f"battery file '{bad}' is refused: nested deeper than 64 levels" in line
    assert 'Traceback' not in result.stderr


def test_nodes_are_console_scripts_beside_the_interpreter() -> None:
    for name in ('sensor_replay', 'estimator', 'prognoser', 'recorder', 'bhm-launch'):
        assert (BIN / name).exists(), name
    assert Path(sys.executable).parent == BIN
