"""`bhm-identify` end to end: files in a tmp dir, the battery file loaded back, bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.config.yaml_files import parse_yaml
from bhm_nodes.core.battery import load_battery, model_keys
from bhm_nodes.tools.identify import main
from tests.unit.test_identify_inputs import CAPACITY_AH, small_hppc, write_spec_csv
from tests.unit.test_identify_roundtrip import OCV as RC2_OCV, rc2_truth, record


@pytest.fixture(scope='module')
def hppc_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_spec_csv(tmp_path_factory.mktemp('hppc') / 'hppc.csv', small_hppc())


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_rc2_pack_file_with_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = record(rc2_truth(), seed=7, soc_step=0.2, min_soc=0.2)
    csv = write_spec_csv(tmp_path / 'rc2.csv', rec, sign=-1.0)
    out_file = tmp_path / 'out' / 'pack.yaml'
    png = tmp_path / 'out' / 'fit.png'
    code, out, err = run(capsys, csv, '--model', 'rc2', '--capacity-ah', 3.0, '--output',
                         out_file, '--series', 6, '--parallel', 2, '--current-sign',
                         'discharge-negative', '--plot', png, '--v-max', 4.2)
    assert code == 0, err
    assert 'parameters per SOC level' in out and 'whole-test re-simulation' in out
    assert png.stat().st_size > 10000
    battery = load_battery(out_file)
    assert (battery.series, battery.parallel) == (6, 2)
    # The file's cell values are the pack model's, written back at the cell level.
    written = parse_yaml(out_file.read_text(encoding='utf-8'))
    again = model_keys(battery.model, level='cell', series=6, parallel=2)
    assert set(again['model']) == set(written['model'])
    for key, value in written['model'].items():
        assert again['model'][key] == (value if isinstance(value, str)
                                       else pytest.approx(value, rel=1e-12))
    assert again['capacity_ah'] == pytest.approx(written['capacity_ah'], rel=1e-12)
    assert battery.model.name == 'rc2'
    assert battery.v_max_v == pytest.approx(6 * 4.2)
    assert battery.v_eod_v == pytest.approx(6 * 3.0, abs=6 * 0.01)
    measured = float(out.split('capacity: measured ')[1].split(' Ah')[0])
    assert battery.capacity_ah == pytest.approx(2 * measured, rel=1e-4)
    assert len(battery.tuning.initial_std) == battery.model.n_states
    # The pack model is the cell model scaled: 6x the voltage (the identified SOC is
    # counted with the measured capacity, a few % off the truth's).
    x = battery.model.initial_state(0.5)
    assert float(battery.model.voltage(x, 0.0)) == pytest.approx(
        6 * float(RC2_OCV.voltage(0.5)), rel=0.01)
    inside = float(out.split('inside the fit windows ')[1].split(' mV')[0])
    assert inside < 3.0


def test_thevenin_with_ocv_file_and_polynomial(hppc_csv: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.identify.protocol import simulate_slow_discharge
    from tests.unit.test_identify_inputs import cell

    slow = simulate_slow_discharge(cell(), capacity_ah=CAPACITY_AH, v_cut_v=3.1)
    ocv_csv = write_spec_csv(tmp_path / 'slow.csv', slow)
    out_file = tmp_path / 'cell.yaml'
    code, out, err = run(capsys, hppc_csv, '--model', 'thevenin', '--capacity-ah', CAPACITY_AH,
                         '--output', out_file, '--ocv-file', ocv_csv, '--ocv-model',
                         'polynomial')
    assert code == 0, err
    assert 'OCV file: discharge' in out and 'OCV: polynomial' in out
    battery = load_battery(out_file)
    assert battery.model.name == 'thevenin'
    text = out_file.read_text(encoding='utf-8')
    assert 'type: polynomial' in text and 'soc: [' in text and 'r1_ohm: [' in text


@pytest.mark.parametrize(('make', 'expected'), [
    ('no_pulses', 'no HPPC pulses found'),
    ('few_levels', 'too few SOC levels'),
    ('time', 'time is not strictly increasing'),
    ('sign', 'wrong current sign'),
    ('column', 'missing column(s) current_a'),
    ('missing', 'does not exist'),
])
def test_bad_input_exits_2_with_one_line(make: str, expected: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'bad.csv'
    rec = small_hppc()
    if make == 'no_pulses':
        t = np.arange(0.0, 7200.0, 10.0)
        i = np.where((t > 600) & (t < 4200), 1.0, 0.0)
        path.write_text('time_s,voltage_v,current_a\n' + ''.join(
            f'{a},{4.1 - 1e-4 * a * b},{b}\n' for a, b in zip(t, i)), encoding='utf-8')
    elif make == 'few_levels':
        write_spec_csv(path, small_hppc(soc_step=0.45, min_soc=0.5))
    elif make == 'time':
        write_spec_csv(path, rec)
        lines = path.read_text(encoding='utf-8').splitlines()
        lines[40], lines[41] = lines[41], lines[40]
        path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    elif make == 'sign':
        write_spec_csv(path, rec, sign=-1.0)  # discharge-negative, read as positive
    elif make == 'column':
        path.write_text('time_s,voltage_v,amps\n0,4.1,0\n', encoding='utf-8')
    else:
        path = tmp_path / 'nope.csv'
    code, out, err = run(capsys, path, '--model', 'thevenin', '--capacity-ah', CAPACITY_AH,
                         '--output', tmp_path / 'b.yaml')
    assert code == 2
    assert out == ''
    assert err.count('\n') == 1 and err.startswith('bhm-identify: error: ')
    assert expected in err
    assert not (tmp_path / 'b.yaml').exists()
