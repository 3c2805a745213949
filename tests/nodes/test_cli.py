"""Every executable of setup.py answers --help and --version (exit 0) without starting ROS;
a node's help lists its parameters with their defaults; unknown arguments are refused."""
from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any, Callable

import pytest
import rclpy

from bhm_nodes.tools.cli import package_version

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = dict(re.findall(r"f?'([\w-]+) = (?:\{PACKAGE\}|bhm_nodes)\.([\w.]+:\w+)'",
                          (ROOT / 'setup.py').read_text(encoding='utf-8')))


def entry(name: str) -> tuple[Callable[..., Any], list[str]]:
    """The console script's function, and the command line before its own arguments (a node's
    main takes the whole command line, as rclpy does)."""
    module, func = SCRIPTS[name].split(':')
    main = getattr(importlib.import_module(f'bhm_nodes.{module}'), func)
    return main, [name] if module.startswith('ros.') else []


def test_setup_py_scripts_found() -> None:
    assert {'estimator', 'prognoser', 'sensor_replay', 'recorder', 'bhm-record',
            'mavlink_bridge', 'aircraft_summary', 'bhm-evaluate', 'bhm-identify',
            'bhm-simulate', 'bhm-monitor', 'bhm-launch', 'bhm-demo'} <= set(SCRIPTS)


@pytest.mark.parametrize('name', sorted(SCRIPTS))
def test_help_and_version(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    main, head = entry(name)
    for flag in ('--help', '--version'):
        with pytest.raises(SystemExit) as stop:
            main([*head, flag])
        assert stop.value.code == 0, (name, flag)
    out = capsys.readouterr().out
    assert out.startswith(f'usage: {name} '), out[:200]
    assert f'{name} {package_version()} (bhm_nodes)' in out
    assert not rclpy.ok(), f'{name} --help started ROS'
    # Nothing outside the repository: no papers, no design documents.
    assert not re.search(r'\bpapers? \d|\bSPEC\b|\bissue \d', out), name


@pytest.mark.parametrize('name', ['estimator', 'prognoser', 'sensor_replay', 'recorder',
                                  'mavlink_bridge', 'aircraft_summary'])
def test_node_help_lists_its_parameters(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    main, head = entry(name)
    module = importlib.import_module(main.__module__)
    with pytest.raises(SystemExit):
        main([*head, '--help', '--ros-args', '-r', '__ns:=/b1'])
    text = ' '.join(capsys.readouterr().out.split())
    for p in module.PARAMS:
        assert f' {p.name} (' in text, p.name
    first = module.PARAMS[1]
    assert f'{first.name} (' in text and 'default ' in text
    with pytest.raises(SystemExit) as stop:
        main([*head, '--no-such-option'])
    assert stop.value.code == 2
    assert 'unrecognized arguments: --no-such-option' in capsys.readouterr().err


def test_node_parameter_lines(capsys: pytest.CaptureFixture[str]) -> None:
    main, head = entry('estimator')
    with pytest.raises(SystemExit):
        main([*head, '-h'])
    text = ' '.join(capsys.readouterr().out.split())
    assert "initial_soc (double, default -1.0, -1.0 to 1.0): SOC at the first sample" in text
    assert "estimator (string, default ekf)" in text
    assert "battery_file (string, default '')" in text


@pytest.mark.parametrize('name', ['bhm-evaluate', 'bhm-simulate', 'bhm-identify', 'bhm-monitor',
                                  'bhm-demo'])
def test_tool_help_shows_defaults(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    main, head = entry(name)
    with pytest.raises(SystemExit):
        main([*head, '--help'])
    assert '(default: ' in capsys.readouterr().out
