"""What the executables share (bhm_nodes.tools.cli): defaults in --help, the version, progress
bars only on a terminal's stderr."""
from __future__ import annotations

import importlib.metadata
import io
from dataclasses import dataclass
from typing import Any

import pytest

from bhm_nodes.tools import cli


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize('enabled, stream, drawn', [
    (True, _Terminal(), True), (False, _Terminal(), False), (True, io.StringIO(), False)])
def test_progress_only_on_a_terminal_and_not_quiet(enabled: bool, stream: io.StringIO,
                                                   drawn: bool) -> None:
    with cli.progress_bar(enabled=enabled, total=4, desc='fit', unit='round',
                          stream=stream) as bar:
        bar.update(4)
    assert ('fit:' in stream.getvalue()) is drawn


def test_quiet_and_no_progress_are_one_switch() -> None:
    parser = cli.make_parser('tool', 'A tool.')
    cli.add_progress_option(parser)
    assert parser.parse_args([]).progress
    assert not parser.parse_args(['--quiet']).progress
    assert not parser.parse_args(['--no-progress']).progress


def test_help_shows_defaults_once(capsys: pytest.CaptureFixture[str]) -> None:
    parser = cli.make_parser('tool', 'A tool.')
    parser.add_argument('--rate', type=float, default=20.0, help='speed factor')
    parser.add_argument('--name', default=None, help='a name (default: the file stem)')
    parser.add_argument('--flag', action='store_true', help='a switch')
    with pytest.raises(SystemExit):
        parser.parse_args(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert 'speed factor (default: 20.0)' in text
    assert 'a name (default: the file stem)' in text and 'None' not in text
    assert 'a switch' in text and 'False' not in text


def test_version_falls_back_to_package_xml(monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, 'version', missing)
    assert cli.package_version() == '0.1.0'


@dataclass(frozen=True)
class _Param:
    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None


def test_parameters_help_lines() -> None:
    text = cli.parameters_help([_Param('rate', 1.0, 'speed factor', 0.0, 10.0),
                                _Param('loop', False, 'start again', 0.0, 1.0),
                                _Param('topics', ['a', 'b'], 'what to record'),
                                _Param('file', '', 'the recording')])
    assert '  rate (double, default 1.0, 0.0 to 10.0): speed factor' in text
    assert '  loop (bool, default false): start again' in text
    assert '  topics (string array, default [a, b]): what to record' in text
    assert "  file (string, default ''): the recording" in text
