"""`bhm-simulate`: a plan flown on a battery file's model or a PyBaMM pack, as a bag or a CSV."""
from __future__ import annotations

import importlib.util
import io
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bhm_nodes.core.battery import load_battery
from bhm_nodes.models import simulate
from bhm_nodes.recordings.recording import BATTERY_STATE, DEFAULT_TOPIC, TRUTH_TOPIC, read_recording, typestore
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.tools.simulate import main

BATTERY = packaged_battery_file()
# Current legs whose changes fall between samples (12.34 s, 30.0 s at 10 Hz), then repeat.
CURRENT_PLAN = """\
name: current_legs
uncertainty: 0.2
after_last_leg: {after}
legs:
  - {{name: climb, duration_s: 12.34, current_a: 16.0}}
  - {{name: cruise, duration_s: 17.66, current_a: 9.0}}
  - {{name: loiter, duration_s: 30.0, current_a: 20.0}}
"""
POWER_PLAN = """\
name: power_legs
after_last_leg: repeat
legs:
  - {name: takeoff, duration_s: 20.0, power_w: 330.0}
  - {name: cruise, duration_s: 40.0, power_w: 400.0}
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding='utf-8')
    return path


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def raw_currents(bag: Path, topic: str) -> np.ndarray:
    """`BatteryState.current` as written in the bag (ROS sign)."""
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return np.array([reader.deserialize(raw, BATTERY_STATE).current
                         for _, _, raw in reader.messages(connections=conns)])


@pytest.fixture(scope='module')
def current_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """Current legs from SOC 0.3 to the cut-off on the packaged battery, no sensor noise."""
    folder = tmp_path_factory.mktemp('sim')
    plan = write(folder / 'plan.yaml', CURRENT_PLAN.format(after='repeat'))
    bag = folder / 'bag'
    code = main(['--flight-plan', str(plan), '--battery', str(BATTERY), '--output', str(bag),
                 '--initial-soc', '0.3'])
    assert code == 0
    return bag, str(plan)


def test_battery_truth_bag_reads_back_with_the_ros_sign(current_flight: tuple[Path, str]) -> None:
    bag, _ = current_flight
    rec = read_recording(bag)
    battery = load_battery(BATTERY)
    assert rec.soc_true is not None and rec.soc_true[0] == pytest.approx(0.3)
    t = rec.time_s - rec.time_s[0]                  # stamps start at output.START_NS
    assert np.allclose(np.diff(t[:-1]), 0.1, atol=1e-6)
    # Discharging: negative in the bag (ROS), positive once read (the core's convention).
    assert np.all(raw_currents(bag, DEFAULT_TOPIC) < 0)
    assert np.all(raw_currents(bag, TRUTH_TOPIC) < 0)
    assert np.all(rec.current_a > 0)
    # Flown until the cut-off and 1 s past it (the default), the crossing being a sample.
    below = np.flatnonzero(rec.voltage_v <= battery.v_eod_v)
    assert below.size and t[-1] - t[below[0]] == pytest.approx(1.0, abs=1e-6)
    assert np.all(rec.voltage_v[below[0]:] <= battery.v_eod_v)
    assert np.all(np.diff(rec.soc_true) < 0)


def test_battery_truth_matches_the_model_and_the_charge(current_flight: tuple[Path, str]) -> None:
    """Oracle: the model run through `simulate` at 1 ms steps, and the exact charge of the legs."""
    bag, _ = current_flight
    rec = read_recording(bag)
    battery = load_battery(BATTERY)
    # Mean current over each sample interval: the charge of the legs, leg changes included.
    t = np.round(rec.time_s - rec.time_s[0], 6)      # float32 fields, float64 stamps
    legs = np.array([[12.34, 16.0], [30.0, 9.0], [60.0, 20.0]])

    def charge_as(t_s: np.ndarray) -> np.ndarray:
        starts = np.concatenate([[0.0], legs[:-1, 0]])
        ends = np.append(legs[:-1, 0], np.inf)
        inside = np.clip(t_s[:, None], starts, ends) - starts
        return inside @ legs[:, 1]

    expected = np.diff(charge_as(t)) / np.diff(t)
    assert rec.current_a[1:] == pytest.approx(expected, rel=1e-6)
    assert rec.current_a[124] == pytest.approx(0.4 * 16.0 + 0.6 * 9.0)   # (12.3, 12.4]
    q_ah = battery.capacity_ah
    assert rec.soc_true == pytest.approx(0.3 - charge_as(t) / 3600.0 / q_ah, abs=1e-6)
    fine_t = np.arange(0, int(round(t[-1] * 100)) + 1) / 100.0   # every leg change is on it
    fine_i = np.diff(charge_as(fine_t)) / 0.01
    result = simulate(battery.model, battery.model.initial_state(0.3), 0.01, current_a=fine_i)
    k = np.round(t[1:] * 100).astype(int)
    v_model = battery.model.voltage(result.states[k], fine_i[k - 1])
    assert rec.voltage_v[1:] == pytest.approx(v_model, abs=2e-4)


def test_power_legs_draw_their_power(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', POWER_PLAN)
    code, out, err = run(capsys, '--flight-plan', plan, '--battery', BATTERY, '--output',
                         tmp_path / 'f.csv', '--format', 'csv', '--initial-soc', '0.4')
    assert code == 0, err
    rec = read_recording(tmp_path / 'f.csv')
    power = rec.voltage_v * rec.current_a
    t = rec.time_s                                  # a CSV: times from 0
    steady = (t > 1.0) & (t < 19.9)
    assert power[steady] == pytest.approx(330.0, rel=2e-3)
    late = rec.time_s > 60.5
    assert power[late][:-1] == pytest.approx(400.0, rel=2e-3)
    eod = float(out.split('true EOD (loaded voltage reaches ')[1].split(' at ')[1].split(' s')[0])
    first = int(np.flatnonzero(rec.voltage_v <= load_battery(BATTERY).v_eod_v)[0])
    assert eod == pytest.approx(t[first], abs=0.05) and t[-1] == pytest.approx(t[first] + 1.0)


def test_a_model_that_empties_above_the_cut_off_ends_at_soc_0(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The packaged battery at 220 W stays above its 18.6 V cut-off down to SOC 0 (its OCV is
    clamped there): the flight ends when the model is empty, and says so."""
    plan = write(tmp_path / 'plan.yaml', 'legs:\n  - {duration_s: 60.0, power_w: 220.0}\n')
    code, out, err = run(capsys, '--flight-plan', plan, '--battery', BATTERY, '--output',
                         tmp_path / 'f.csv', '--format', 'csv', '--initial-soc', '0.1')
    assert code == 0, err
    assert "the model's SOC reached 0" in out
    rec = read_recording(tmp_path / 'f.csv')
    assert rec.soc_true is not None and rec.soc_true[-1] == pytest.approx(0.0, abs=1e-4)
    assert np.all(rec.soc_true[:-1] > 0) and np.all(rec.voltage_v > 18.6)


def test_csv_has_the_spec_columns_and_the_truth(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', CURRENT_PLAN.format(after='repeat'))
    code, _, err = run(capsys, '--flight-plan', plan, '--battery', BATTERY, '--output',
                       tmp_path / 'f.csv', '--format', 'csv', '--initial-soc', '0.3')
    assert code == 0, err
    header = (tmp_path / 'f.csv').read_text(encoding='utf-8').splitlines()[0].split(',')
    assert header[:5] == ['time_s', 'voltage_v', 'current_a', 'temperature_c', 'soc_true']
    rec = read_recording(tmp_path / 'f.csv')
    assert np.all(rec.current_a > 0) and rec.soc_true is not None
    assert rec.soc_true[0] == pytest.approx(0.3)


def test_noise_and_bias_are_applied_with_the_seed(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', CURRENT_PLAN.format(after='repeat'))
    noisy = ('--voltage-noise-std', 0.02, '--current-noise-std', 0.5, '--current-bias', 0.8)
    outputs = {}
    for name, seed in (('a', 3), ('b', 3), ('c', 4)):
        out = tmp_path / name
        code, _, err = run(capsys, '--flight-plan', plan, '--battery', BATTERY, '--output',
                           out, '--initial-soc', '0.3', '--seed', seed, *noisy)
        assert code == 0, err
        outputs[name] = read_recording(out)
    a, b, c = outputs['a'], outputs['b'], outputs['c']
    assert np.array_equal(a.voltage_v, b.voltage_v) and np.array_equal(a.current_a, b.current_a)
    assert not np.array_equal(a.voltage_v, c.voltage_v)
    # The truth does not depend on the sensor; the measurement is truth + bias + noise.
    with AnyReader([tmp_path / 'a'], default_typestore=typestore()) as reader:
        conns = [x for x in reader.connections if x.topic == TRUTH_TOPIC]
        truth = [reader.deserialize(raw, BATTERY_STATE)
                 for _, _, raw in reader.messages(connections=conns)]
    v_true = np.array([m.voltage for m in truth])
    i_true = -np.array([m.current for m in truth])
    n = len(v_true)
    dv, di = a.voltage_v - v_true, a.current_a - i_true
    assert abs(dv.mean()) < 4 * 0.02 / np.sqrt(n) and dv.std() == pytest.approx(0.02, rel=0.1)
    assert di.mean() == pytest.approx(0.8, abs=4 * 0.5 / np.sqrt(n))
    assert di.std() == pytest.approx(0.5, rel=0.1)


def test_a_rest_plan_ends_with_the_plan(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', CURRENT_PLAN.format(after='rest'))
    code, out, err = run(capsys, '--flight-plan', plan, '--battery', BATTERY, '--output',
                         tmp_path / 'bag', '--rate-hz', 5)
    assert code == 0, err
    assert 'true EOD: not reached' in out
    rec = read_recording(tmp_path / 'bag')
    assert rec.time_s[-1] - rec.time_s[0] == pytest.approx(60.0) and len(rec) == 301


@pytest.mark.parametrize(('case', 'expected'), [
    ('missing_plan', 'cannot read flight plan'),
    ('bad_plan', 'legs[0] needs exactly one of'),
    ('missing_battery', 'cannot read battery file'),
    ('no_battery', '--truth battery needs --battery'),
    ('too_much_power', 'cannot deliver'),
    ('initial_soc', 'initial SOC must be in (0, 1]'),
    ('exists', 'exists (use --overwrite'),
    ('series', '--series/--parallel apply to --truth pybamm'),
])
def test_bad_input_is_one_line_and_status_2(case: str, expected: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', CURRENT_PLAN.format(after='repeat'))
    args: dict[str, object] = {'--flight-plan': plan, '--battery': BATTERY,
                               '--output': tmp_path / 'out'}
    extra: list[object] = []
    if case == 'missing_plan':
        args['--flight-plan'] = tmp_path / 'nope.yaml'
    elif case == 'bad_plan':
        args['--flight-plan'] = write(tmp_path / 'bad.yaml', 'legs:\n  - {duration_s: 5.0}\n')
    elif case == 'missing_battery':
        args['--battery'] = tmp_path / 'nope.yaml'
    elif case == 'no_battery':
        del args['--battery']
    elif case == 'too_much_power':
        args['--flight-plan'] = write(tmp_path / 'p.yaml',
                                      'legs:\n  - {duration_s: 5.0, power_w: 1000000.0}\n')
    elif case == 'initial_soc':
        extra = ['--initial-soc', 1.5]
    elif case == 'exists':
        (tmp_path / 'out').mkdir()
    elif case == 'series':
        extra = ['--series', 3]
    argv = [x for kv in args.items() for x in kv] + extra
    code, out, err = run(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('bhm-simulate: error: '), err
    assert expected in lines[0] and 'Traceback' not in err
    assert case == 'exists' or not (tmp_path / 'out').exists()


# --- PyBaMM ----------------------------------------------------------------------------------

os.environ.setdefault('PYBAMM_DISABLE_TELEMETRY', '1')
needs_pybamm = pytest.mark.skipif(importlib.util.find_spec('pybamm') is None,
                                  reason='PyBaMM is not installed')

# 3C and 2C of the Ecker2015 cell (0.15625 Ah nominal, about 3.7 V) for 6 cells (2S3P).
PYBAMM_PLAN = """\
name: pybamm_short
after_last_leg: repeat
legs:
  - {name: climb, duration_s: 20.0, power_w: 10.4}
  - {name: cruise, duration_s: 15.0, power_w: 6.9}
"""


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal (progress bars are drawn only on one)."""

    def isatty(self) -> bool:
        return True


@needs_pybamm
def test_pybamm_pack_to_the_cut_off(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """One short run (a few seconds): scaling to 2S3P, the cut at the first crossing, the SOC;
    the PyBaMM solve's progress per leg on (a terminal's) stderr, never on stdout."""
    from bhm_nodes.tools import cli, simulate as tool

    terminal = _Terminal()
    monkeypatch.setattr(tool, 'progress_bar',
                        lambda **kw: cli.progress_bar(**kw, stream=terminal))
    plan = write(tmp_path / 'plan.yaml', PYBAMM_PLAN)
    code, out, err = run(capsys, '--flight-plan', plan, '--truth', 'pybamm', '--series', 2,
                         '--parallel', 3, '--initial-soc', 0.12, '--rate-hz', 2, '--output',
                         tmp_path / 'bag', '--thermal-h', 10.0, '--max-duration-s', 400,
                         '--v-eod', 5.2, '--after-eod-s', 1.0)
    assert code == 0, err
    drawn = terminal.getvalue()
    assert 'PyBaMM' in drawn and '3/3' in drawn and 'leg/s' not in out and '\r' not in out
    rec = read_recording(tmp_path / 'bag')
    assert rec.soc_true is not None
    assert 'PyBaMM Ecker2015' in out and 'peak' in out and '2S3P' in out
    # The first crossing of 5.2 V (2.6 V per cell) is a sample (off the 0.5 s grid), and the
    # flight goes on 1 s past it, above the set's own lower limit, 2 x 2.5 V.
    t = rec.time_s - rec.time_s[0]
    first = int(np.flatnonzero(rec.voltage_v <= 5.2)[0])
    assert rec.voltage_v[first] == pytest.approx(5.2, abs=1e-3)
    assert t[-1] - t[first] == pytest.approx(1.0, abs=1e-6)
    assert np.all(rec.voltage_v[first:] <= 5.2) and np.all(rec.voltage_v > 5.0)
    assert np.all(rec.voltage_v < 2 * 4.2)
    eod = float(out.split('true EOD (loaded voltage reaches 5.2 V) at ')[1].split(' s')[0])
    assert eod == pytest.approx(t[first], abs=0.05)
    # Each cell draws pack power / 6: 3C then 2C of its nominal capacity, so the pack current
    # is 3 cells' worth; power = voltage x current within the averaging of one interval.
    c_rate = rec.current_a / (3 * 0.15625)
    climb = (t > 1.0) & (t < 19.5)
    assert np.all((c_rate[climb] > 2.7) & (c_rate[climb] < 3.6))
    power = rec.voltage_v * rec.current_a
    planned = np.where(t <= 20.0 + 1e-9, 10.4, 6.9)   # then the last leg repeated
    assert power[1:first] == pytest.approx(planned[1:first], rel=0.01)
    # True SOC: from 0.12, minus the charge over 3 x the cell's equilibrium capacity.
    q_ah = np.concatenate([[0.0], np.cumsum(np.diff(t) * rec.current_a[1:])]) / 3600
    cap = float(out.split(' of ')[1].split(' Ah cells')[0])
    assert 0.16 < cap < 0.18
    assert rec.soc_true == pytest.approx(0.12 - q_ah / (3 * cap), abs=2e-4)
    assert 0.0 < rec.soc_true[-1] < 0.05
    assert rec.temperature_c is not None and rec.temperature_c.max() > rec.temperature_c[0]


@needs_pybamm
@pytest.mark.parametrize(('argv', 'expected'), [
    (['--pybamm-set', 'NoSuchSet2099'], 'unknown PyBaMM parameter set'),
    (['--series', 2, '--parallel', 1, '--initial-soc', 0.5, '--v-eod', 4.0],
     'below the lower voltage limit'),
    (['--series', 1, '--parallel', 1], '(more than 20C): put more cells in parallel'),
])
def test_pybamm_bad_input(argv: list[object], expected: str, tmp_path: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    plan = write(tmp_path / 'plan.yaml', PYBAMM_PLAN)
    code, _, err = run(capsys, '--flight-plan', plan, '--truth', 'pybamm', '--output',
                       tmp_path / 'bag', *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], err


def test_the_simulator_imports_no_ros() -> None:
    code = ('import sys\n'
            'import bhm_nodes.sim.mission, bhm_nodes.sim.output, bhm_nodes.sim.pybamm_cell\n'
            'import bhm_nodes.tools.simulate, bhm_nodes.tools.make_sample_bag\n'
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'\n"
            "             or m.split('.')[0].endswith('_msgs') or m == 'pybamm')\n"
            'print(",".join(bad))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ''     # and PyBaMM only when a PyBaMM truth is asked for
