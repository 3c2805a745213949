"""Battery files: the presets, cell-to-pack scaling (docs/equations.md) and parsing errors."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from bhm_nodes.core.battery import BatteryFileError, battery_from_dict, load_battery
from bhm_nodes.models import NasaCircuitModel, RcModel, simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'
PAPER000_OCV = [3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319]

RC2_CELL = {
    'name': 'rc2_cell',
    'pack': {'series': 1, 'parallel': 1},
    'capacity_ah': 3.0,
    'ocv': {'type': 'polynomial', 'level': 'cell', 'coefficients': PAPER000_OCV},
    'model': {'type': 'rc2', 'level': 'cell', 'soc': [0.0, 0.5, 1.0],
              'r0_ohm': [0.03, 0.02, 0.025], 'r1_ohm': 0.01, 'c1_f': [20000.0, 30000.0, 25000.0],
              'r2_ohm': [0.02, 0.015, 0.02], 'c2_f': 5000.0},
    'limits': {'v_eod_v': 3.0, 'v_max_v': 4.2, 'soc_floor': 0.1},
    'filter': {'initial_std': [0.05, 0.01, 0.01], 'process_noise_density': [1e-8, 1e-5, 1e-5],
               'voltage_noise_std_v': 0.01},
}
THEVENIN_CELL = {
    **RC2_CELL,
    'name': 'thevenin_cell',
    'model': {'type': 'thevenin', 'level': 'cell', 'soc': [0.0, 0.5, 1.0],
              'r0_ohm': [0.03, 0.02, 0.025], 'r1_ohm': 0.015, 'c1_f': [1500.0, 2500.0, 2000.0]},
    'filter': {'initial_std': [0.05, 0.01], 'process_noise_density': [1e-8, 1e-5],
               'voltage_noise_std_v': 0.01},
}
NASA_PACK = {
    'name': 'edge',
    'pack': {'series': 5, 'parallel': 2},
    'model': {'type': 'nasa_circuit', 'level': 'pack', 'qmax_c': 2.88e4, 'cmax_c': 2.85e4,
              'ccb0_f': 19.4, 'ccb1_f': 1576.0, 'ccb2_f': 41.7, 'ccb3_f': -203.0,
              'rs_ohm': 2.77e-2, 'cs_f': 89.3, 'rcp0_ohm': 1.6e-3, 'rcp1_ohm': 8.45,
              'rcp2': -61.9, 'ccp0_f': 2689.0, 'ccp1_f': -2285.0, 'ccp2': -0.73,
              'rp_ohm': 1.0e4},
    'limits': {'v_eod_v': 17.0, 'v_max_v': 21.0},
    'filter': {'initial_std': [1425.0, 80.0, 4.5], 'process_noise_density': [16.2, 250.0, 0.8],
               'voltage_noise_std_v': 0.05},
}


def write(tmp_path: Path, data: dict, name: str = 'battery.yaml') -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def test_paper000_preset_is_unchanged() -> None:
    b = load_battery(CONFIG / 'battery_paper000_6s.yaml')
    m = b.model
    assert isinstance(m, RcModel) and m.name == 'thevenin'
    assert (m.r0_ohm, m.r_ohm, m.c_f, m.capacity_ah) == ((0.0703,), ((0.0481,),),
                                                         ((750.6747,),), 6.0)
    assert m.soc_breakpoints == ()
    assert float(m.ocv.voltage(1.0)) == pytest.approx(6 * 4.169, abs=1e-3)


def test_paper001_preset_is_table1_scaled_to_7s8p() -> None:
    b = load_battery(CONFIG / 'battery_paper001_uav.yaml')
    m = b.model
    assert isinstance(m, RcModel) and m.name == 'rc2'
    assert (b.series, b.parallel) == (7, 8)
    assert m.capacity_ah == pytest.approx(4.18 * 8)
    assert m.r0_ohm == pytest.approx((0.044 * 7 / 8,))
    tau1, tau2 = m.time_constants_s(0.5)
    assert (float(tau1), float(tau2)) == pytest.approx((668.0, 270.0), rel=1e-6)
    soc = np.linspace(0.0, 1.0, 100001)
    nominal_v = float(np.trapezoid(m.ocv.voltage(soc), soc))
    assert nominal_v == pytest.approx(23.1, abs=0.01)                # Table 1: 23.10 V
    assert nominal_v * m.capacity_ah == pytest.approx(771.54, rel=2e-3)  # Table 1: 771.54 Wh
    assert len(b.tuning.initial_std) == 3
    assert b.soc_floor == 0.2
    raw = yaml.safe_load((CONFIG / 'battery_paper001_uav.yaml').read_text(encoding='utf-8'))
    assert all(isinstance(a, str) and len(a) > 40 for a in raw['assumptions'])
    # Under the delivery mission's mean current the SOC floor, not the voltage, ends the flight.
    n = int(0.75 * m.capacity_ah * 3600 / 86.61)
    res = simulate(m, m.initial_state(0.95), 1.0, current_a=np.full(n, 86.61))
    assert res.states[-1, 0] == pytest.approx(0.2, abs=2e-3)
    assert res.voltage_v.min() > b.v_eod_v


def test_paper002_preset_is_table1_per_pack() -> None:
    b = load_battery(CONFIG / 'battery_paper002_edge540t.yaml')
    m = b.model
    assert isinstance(m, NasaCircuitModel)
    table1 = {k: v for k, v in NASA_PACK['model'].items() if k not in ('type', 'level')}
    assert m == NasaCircuitModel(**table1)
    assert (b.series, b.parallel, b.v_eod_v, b.v_max_v) == (5, 2, 17.0, 21.0)
    assert m.capacity_ah == pytest.approx(7.917, abs=1e-3)
    assert float(m.voltage(m.initial_state(1.0), 0.0)) < b.v_max_v
    raw = yaml.safe_load((CONFIG / 'battery_paper002_edge540t.yaml').read_text(encoding='utf-8'))
    assert all(isinstance(a, str) for a in raw['assumptions'])
    assert any('1e4 Ohm' in a and 'ProgPy' in a for a in raw['assumptions'])


@pytest.mark.parametrize('cell', [RC2_CELL, THEVENIN_CELL])
def test_cell_to_pack_scaling_of_rc_models(cell: dict) -> None:
    """A pack of Ns x Np identical cells carries Np times the cell current at Ns times its
    voltage, with the same SOC."""
    ns, np_ = 6, 4
    cell_b = battery_from_dict(cell)
    pack_b = battery_from_dict({**cell, 'pack': {'series': ns, 'parallel': np_}})
    assert pack_b.capacity_ah == pytest.approx(np_ * cell_b.capacity_ah)
    rng = np.random.default_rng(4)
    i_cell = rng.uniform(0.0, 9.0, 1500)
    c = simulate(cell_b.model, cell_b.model.initial_state(1.0), 1.0, current_a=i_cell)
    p = simulate(pack_b.model, pack_b.model.initial_state(1.0), 1.0, current_a=np_ * i_cell)
    np.testing.assert_allclose(p.voltage_v, ns * c.voltage_v, rtol=1e-12)
    np.testing.assert_allclose(p.states[:, 0], c.states[:, 0], rtol=0, atol=1e-13)
    # The same pack described at pack level gives the same model.
    scaled = copy.deepcopy(cell)
    scaled['pack'] = {'series': ns, 'parallel': np_}
    scaled['model']['level'] = 'pack'
    scaled['capacity_ah'] = cell['capacity_ah'] * np_
    for key, value in cell['model'].items():
        if key.endswith('_ohm') or key.endswith('_f'):
            f = ns / np_ if key.endswith('_ohm') else np_ / ns
            scaled['model'][key] = [v * f for v in value] if isinstance(value, list) else value * f
    q = simulate(battery_from_dict(scaled).model, pack_b.model.initial_state(1.0), 1.0,
                 current_a=np_ * i_cell)
    np.testing.assert_allclose(q.voltage_v, p.voltage_v, rtol=1e-12)


def test_capacity_level_may_differ_from_the_model_level() -> None:
    b = battery_from_dict({**RC2_CELL, 'pack': {'series': 2, 'parallel': 3},
                           'capacity_level': 'pack', 'capacity_ah': 9.5})
    assert b.capacity_ah == 9.5


def test_cell_to_pack_scaling_of_the_nasa_circuit() -> None:
    ns, np_ = 5, 2
    cell = copy.deepcopy(NASA_PACK)
    cell['pack'] = {'series': 1, 'parallel': 1}
    cell['model']['level'] = 'cell'
    cell_b = battery_from_dict(cell)
    pack_b = battery_from_dict({**cell, 'pack': {'series': ns, 'parallel': np_}})
    assert pack_b.capacity_ah == pytest.approx(np_ * cell_b.capacity_ah)
    mp = pack_b.model
    assert isinstance(mp, NasaCircuitModel)
    assert (mp.rs_ohm * mp.cs_f, mp.rcp2, mp.ccp2) == pytest.approx((2.77e-2 * 89.3, -61.9, -0.73))
    rng = np.random.default_rng(6)
    i_cell = rng.uniform(0.0, 20.0, 1000)
    c = simulate(cell_b.model, cell_b.model.initial_state(0.95), 1.0, current_a=i_cell)
    p = simulate(mp, mp.initial_state(0.95), 1.0, current_a=np_ * i_cell)
    np.testing.assert_allclose(p.voltage_v, ns * c.voltage_v, rtol=1e-11)
    np.testing.assert_allclose(mp.soc(p.states), cell_b.model.soc(c.states), atol=1e-12)
    np.testing.assert_allclose(p.states, np_ * c.states, rtol=1e-11, atol=1e-9)


def test_thevenin_tables_and_scalars_mix() -> None:
    b = battery_from_dict(THEVENIN_CELL)
    m = b.model
    assert isinstance(m, RcModel) and m.name == 'thevenin'
    assert m.soc_breakpoints == (0.0, 0.5, 1.0)
    np.testing.assert_allclose(m.resistance_ohm([0.0, 0.25, 1.0]), [0.03, 0.025, 0.025])
    np.testing.assert_allclose(m.time_constants_s(0.5), [0.015 * 2500.0])


def _set(data: dict, path: str, value: object) -> dict:
    out = copy.deepcopy(data)
    keys = path.split('.')
    node = out
    for key in keys[:-1]:
        node = node[key]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return out


@pytest.mark.parametrize(('base', 'path', 'value', 'message'), [
    (RC2_CELL, 'model.r1_ohm', KeyError, 'missing key model.r1_ohm'),
    (RC2_CELL, 'model.c1_f', [1.0, 2.0],
     'model.c1_f has 2 values but model.soc has 3 breakpoints'),
    (RC2_CELL, 'model.r2_ohm', [0.02, -0.01, 0.02], r'model.r2_ohm\[1\] must be a positive'),
    (RC2_CELL, 'model.r0_ohm', 0.0, 'model.r0_ohm must be a positive number, got 0.0'),
    (RC2_CELL, 'model.c2_f', 'big', 'model.c2_f must be a number or a list of numbers'),
    (RC2_CELL, 'model.soc', [0.0, 0.7, 0.5], 'model.soc must be SOC fractions in'),
    (RC2_CELL, 'model.soc', KeyError, 'model.r0_ohm has 3 values but model.soc is not given'),
    (RC2_CELL, 'model.type', 'rc3', "model.type 'rc3' is not supported"),
    (RC2_CELL, 'model.level', 'module', "model.level must be 'cell' or 'pack'"),
    (RC2_CELL, 'capacity_level', 'string', "battery.capacity_level must be 'cell' or 'pack'"),
    (RC2_CELL, 'capacity_ah', -3.0, 'battery.capacity_ah must be a positive number'),
    (RC2_CELL, 'ocv.coefficients', KeyError, 'missing key ocv.coefficients'),
    (RC2_CELL, 'ocv', {'type': 'table', 'soc': [0.0, 1.0], 'voltage_v': [4.0, 3.0]},
     'ocv: OCV table must be strictly increasing'),
    (RC2_CELL, 'filter', {'initial_std': [0.05, 0.01], 'process_noise_density': [1e-8, 1e-5],
                          'voltage_noise_std_v': 0.01},
     "filter tuning has 2 values per state, model 'rc2' has 3 states"),
    (RC2_CELL, 'pack.series', 2.5, 'pack.series and pack.parallel must be whole numbers'),
    (RC2_CELL, 'limits', KeyError, 'missing key battery.limits'),
    (THEVENIN_CELL, 'model.r1_ohm', [0.01, 0.02],
     'model.r1_ohm has 2 values but model.soc has 3 breakpoints'),
    (THEVENIN_CELL, 'model.c1_f', KeyError, 'missing key model.c1_f'),
    (NASA_PACK, 'model.rcp2', KeyError, 'missing key model.rcp2'),
    (NASA_PACK, 'model.rs_ohm', -0.1, 'model.rs_ohm must be a positive number'),
    (NASA_PACK, 'model.ccp2', 'x', 'model.ccp2 must be a finite number'),
    (NASA_PACK, 'model.ccb0_f', -40.0, r'model: Cb = .* must be > 0 for SOC in \[0, 1\]'),
    (NASA_PACK, 'model.cmax_c', 3.0e4, 'model: cmax_c must not exceed qmax_c'),
    (NASA_PACK, 'ocv', RC2_CELL['ocv'], 'battery.ocv is not used by model.type nasa_circuit'),
    (NASA_PACK, 'capacity_ah', 7.8, 'battery.capacity_ah is not used by model.type nasa'),
    (NASA_PACK, 'filter.process_noise_density', [1.0, 1.0],
     'initial_std has 3 values but process_noise_density has 2'),
])
def test_bad_files_name_the_file_and_the_key(tmp_path: Path, base: dict, path: str,
                                             value: object, message: str) -> None:
    file = write(tmp_path, _set(base, path, value), 'bad_battery.yaml')
    with pytest.raises(BatteryFileError, match=message) as info:
        load_battery(file)
    assert str(file) in str(info.value)


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(BatteryFileError, match='cannot read battery file'):
        load_battery(tmp_path / 'missing.yaml')
    bad = tmp_path / 'colon.yaml'
    bad.write_text('assumptions:\n  - a: b: c\n', encoding='utf-8')
    with pytest.raises(BatteryFileError, match='is not valid YAML'):
        load_battery(bad)
