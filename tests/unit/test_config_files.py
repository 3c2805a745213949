"""Configuration files are read safely: bounded YAML, unknown keys refused, models' schemas.

Each hostile file must fail fast with one line; `signal.alarm` turns a hang into a failure
instead of a stuck run (these are not timings: the limits bound the work by construction).
"""
from __future__ import annotations

from collections.abc import Iterator
import contextlib
import copy
import logging
from pathlib import Path
import signal
from typing import Any

import pytest
import yaml

from bhm_nodes.config import yaml_files
from bhm_nodes.config.yaml_files import dump_yaml, parse_yaml, read_yaml_file, YamlFileError
from bhm_nodes.core.battery import (BatteryFileError, battery_from_dict, battery_to_dict,
                                    load_battery)
from bhm_nodes.core.flight_plan import FlightPlanError, load_flight_plan
from bhm_nodes.models import MODEL_SCHEMAS, RcModel
from tests.unit.test_battery_files import NASA_PACK, RC2_CELL, THEVENIN_CELL

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@contextlib.contextmanager
def at_most(seconds: int) -> Iterator[None]:
    def hang(signum: int, frame: Any) -> None:
        raise AssertionError(f'still running after {seconds} s')
    previous = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def billion_laughs() -> str:
    text = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n'
    for prev, name in zip('abcdefgh', 'bcdefghi'):
        text += f'{name}: &{name} [' + ', '.join([f'*{prev}'] * 9) + ']\n'
    return text


@pytest.mark.parametrize(('text', 'message'), [
    (billion_laughs(), 'once its aliases are expanded'),
    ('x: ' + '*a ' * 1, 'found undefined alias'),
    ('a: &a 1\n' + ''.join(f'k{k}: *a\n' for k in range(200)), 'more than 100 aliases'),
    ('[' * 100_000 + ']' * 100_000, 'nested deeper than 64 levels'),
    ('{a: ' * 100_000, 'nested deeper than 64 levels'),
    (''.join(' ' * k + f'k{k}:\n' for k in range(1000)) + ' ' * 1000 + 'x: 1\n',
     'nested deeper than 64 levels'),
    ('- ' * 20_000 + '1', 'nested deeper than 64 levels'),
    ('a: b: c', r'is not valid YAML: mapping values are not allowed here \(line 1, column 5\)'),
    ('!!python/object:os.system {}', 'is not valid YAML: could not determine a constructor'),
])
def test_hostile_or_broken_yaml_fails_fast_with_one_line(text: str, message: str) -> None:
    with at_most(5), pytest.raises(YamlFileError, match=message) as info:
        parse_yaml(text, origin='f.yaml')
    assert str(info.value).startswith('f.yaml ') and '\n' not in str(info.value)


def test_size_limit_and_ordinary_aliases(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert parse_yaml('a: &x [1, 2]\nb: *x\nc: {<<: {d: 1}}\n') == {
        'a': [1, 2], 'b': [1, 2], 'c': {'d': 1}}
    monkeypatch.setattr(yaml_files, 'MAX_BYTES', 100)
    big = tmp_path / 'big.yaml'
    big.write_text('a: ' + 'x' * 200 + '\n', encoding='utf-8')
    with pytest.raises(YamlFileError, match=r"flight plan '.*big\.yaml' is too large: 204 bytes"):
        read_yaml_file(big, what='flight plan')
    bad = tmp_path / 'latin1.yaml'
    bad.write_bytes(b'name: \xe9\n')
    with pytest.raises(YamlFileError, match='is not UTF-8 text'):
        read_yaml_file(bad)


def test_every_file_reader_refuses_the_bomb_in_one_line(tmp_path: Path) -> None:
    bomb = tmp_path / 'bomb.yaml'
    bomb.write_text(billion_laughs() + 'name: x\n', encoding='utf-8')
    with at_most(5):
        with pytest.raises(BatteryFileError, match=r"^battery file '.*bomb\.yaml' is refused"):
            load_battery(bomb)
        with pytest.raises(FlightPlanError, match=r"^flight plan '.*bomb\.yaml' is refused"):
            load_flight_plan(bomb)


def _with(data: dict[str, Any], path: str, key: str, value: Any) -> dict[str, Any]:
    out = copy.deepcopy(data)
    node = out
    for part in [p for p in path.split('.') if p]:
        node = node[part]
    node[key] = value
    return out


@pytest.mark.parametrize(('base', 'path', 'key', 'message'), [
    (RC2_CELL, '', 'coulombic_eficiency',
     r"unknown key 'coulombic_eficiency' \(did you mean 'coulombic_efficiency'\?\)"),
    (RC2_CELL, 'model', 'r2_ohms',
     r"unknown key 'model.r2_ohms' \(did you mean 'model.r2_ohm'\?\)"),
    (RC2_CELL, 'model', 'rp_ohm',     # a former name of the thevenin model only
     r"unknown key 'model.rp_ohm' \(did you mean 'model.r2_ohm'\?\)"),
    (RC2_CELL, 'limits', 'v_eod',
     r"unknown key 'limits.v_eod' \(did you mean 'limits.v_eod_v'\?\)"),
    (RC2_CELL, 'filter', 'current_noise_std',
     r"unknown key 'filter.current_noise_std' \(did you mean 'filter.current_noise_std_a'\?\)"),
    (RC2_CELL, 'ocv', 'coeficients',
     r"unknown key 'ocv.coeficients' \(did you mean 'ocv.coefficients'\?\)"),
    (RC2_CELL, 'pack', 'paralel',
     r"unknown key 'pack.paralel' \(did you mean 'pack.parallel'\?\)"),
    (NASA_PACK, 'model', 'rcp3', r"unknown key 'model.rcp3' \(did you mean 'model.rcp2'\?\)"),
])
def test_unknown_keys_are_refused_with_the_nearest_one(base: dict[str, Any], path: str,
                                                       key: str, message: str) -> None:
    with pytest.raises(BatteryFileError, match=message) as info:
        battery_from_dict(_with(base, path, key, 1.0), origin="'b.yaml'")
    assert str(info.value).startswith("battery file 'b.yaml': unknown key")


def test_former_thevenin_names_are_read_with_one_warning(caplog: pytest.LogCaptureFixture) -> None:
    old = copy.deepcopy(THEVENIN_CELL)
    old['model']['rp_ohm'] = old['model'].pop('r1_ohm')
    old['model']['cp_f'] = old['model'].pop('c1_f')
    with caplog.at_level(logging.WARNING):
        battery = battery_from_dict(old, origin="'old.yaml'")
    assert battery.model == battery_from_dict(THEVENIN_CELL).model
    assert [r.getMessage() for r in caplog.records] == [
        "battery file 'old.yaml': model.rp_ohm, model.cp_f: former name(s), read as "
        'model.r1_ohm, model.c1_f; rename them']
    both = _with(THEVENIN_CELL, 'model', 'rp_ohm', 0.01)
    with pytest.raises(BatteryFileError, match='model.r1_ohm and its former name model.rp_ohm'):
        battery_from_dict(both)


@pytest.mark.parametrize('name', sorted(p.name for p in CONFIG.glob('battery_*.yaml')))
@pytest.mark.parametrize('level', ['pack', 'cell'])
def test_shipped_files_load_without_warnings_and_write_back(
        name: str, level: str, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        battery = load_battery(CONFIG / name)
    assert caplog.records == []
    again = battery_from_dict(parse_yaml(dump_yaml(battery_to_dict(battery, level=level))))
    if level == 'pack' or (battery.series, battery.parallel) == (1, 1):
        assert again == battery      # written as they are: the very same numbers
    else:                            # divided for the cell, multiplied back: rounding only
        x = battery.model.initial_state(0.6)
        assert again.model.voltage(x, 3.0) == pytest.approx(battery.model.voltage(x, 3.0),
                                                            rel=1e-13)
        assert again.capacity_ah == pytest.approx(battery.capacity_ah, rel=1e-13)


def test_every_model_type_writes_what_it_reads() -> None:
    for data in (RC2_CELL, THEVENIN_CELL, NASA_PACK):
        battery = battery_from_dict(data)
        assert battery_from_dict(battery_to_dict(battery)) == battery
    assert sorted(MODEL_SCHEMAS) == ['nasa_circuit', 'rc2', 'thevenin']
    model = battery_from_dict(RC2_CELL).model
    assert isinstance(model, RcModel) and model.n_branches == 2
    assert model.state_names == ('soc', 'v1_v', 'v2_v')
