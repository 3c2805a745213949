"""The launch script's description parsing and process lifecycle (with stand-in processes)."""
from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from bhm_nodes.tools.launch import (DescriptionError, command_for, load_description,
                                    parse_description, run)


def script(tmp_path: Path, name: str, body: str) -> str:
    path = tmp_path / name
    path.write_text(f'#!{sys.executable}\nimport sys, time, signal\n{body}\n', encoding='utf-8')
    path.chmod(0o755)
    return str(path)


@pytest.mark.parametrize('data, match', [
    ({}, "non-empty list 'nodes'"),
    ({'nodes': [{'executable': 'estimator'}]}, "'name' is required"),
    ({'nodes': [{'name': 'a', 'executable': 'x', 'on_exit': 'explode'}]}, 'on_exit must be one of'),
    ({'nodes': [{'name': 'a', 'executable': 'x', 'colour': 'red'}]},
     r"unknown key 'nodes\[0\]\.colour'"),
    ({'nodes': [{'name': 'a', 'executable': 'x', 'remapings': {}}]},
     r"unknown key 'nodes\[0\]\.remapings' \(did you mean 'nodes\[0\]\.remappings'\?\)"),
    ({'nodes': [{'name': 'a', 'executable': 'x'}], 'enviroment': {}},
     r"unknown key 'enviroment' \(did you mean 'environment'\?\)"),
    ({'nodes': [{'name': 'a', 'executable': 'x'}, {'name': 'a', 'executable': 'y'}]},
     'must be unique'),
    ({'nodes': [{'name': 'a', 'executable': 'x', 'parameters': [3]}]}, 'file paths or mappings'),
])
def test_bad_descriptions(data: dict, match: str) -> None:
    with pytest.raises(DescriptionError, match=match):
        parse_description(data)


def test_command_line_of_a_node(tmp_path: Path) -> None:
    desc = parse_description({'nodes': [{
        'name': 'est', 'executable': sys.executable, 'namespace': '/b1',
        'parameters': ['${share}/config/estimator.yaml', {'estimator': 'cc', 'initial_soc': 0.5}],
        'remappings': {'battery/state': 'mavros/battery'}}]})
    cmd = command_for(desc.nodes[0], tmp_path)
    assert cmd[0] == sys.executable
    assert cmd[1:6] == ['--ros-args', '-r', '__node:=est', '-r', '__ns:=/b1']
    files = [cmd[k + 1] for k, a in enumerate(cmd) if a == '--params-file']
    assert files[0].endswith('config/estimator.yaml') and Path(files[0]).is_file()
    assert yaml.safe_load(Path(files[1]).read_text()) == {
        '/**': {'ros__parameters': {'estimator': 'cc', 'initial_soc': 0.5}}}
    assert cmd[-2:] == ['-r', 'battery/state:=mavros/battery']


def test_overrides_from_the_command_line(tmp_path: Path) -> None:
    f = tmp_path / 'g.yaml'
    f.write_text(yaml.safe_dump({'nodes': [{'name': 'replay', 'executable': 'x'}]}))
    desc = load_description(f, ['replay.rate=20.0', 'replay.loop=true'])
    assert desc.nodes[0].parameters == [{'rate': 20.0}, {'loop': True}]
    with pytest.raises(DescriptionError, match="no node named 'nobody'"):
        load_description(f, ['nobody.rate=1.0'])
    with pytest.raises(DescriptionError, match='node.param=value'):
        load_description(f, ['rate=1.0'])


def test_graph_ends_with_the_shutdown_node_and_logs_are_prefixed(tmp_path: Path) -> None:
    stopped = tmp_path / 'stopped'
    long = script(tmp_path, 'long', (
        f"signal.signal(signal.SIGINT, lambda *a: (open({str(stopped)!r}, 'w').write('ok'),"
        " sys.exit(0)))\nprint('waiting', flush=True)\nwhile True: time.sleep(0.05)"))
    short = script(tmp_path, 'short', "print('hello', flush=True); time.sleep(0.5)")
    desc = parse_description({'nodes': [
        {'name': 'long', 'executable': long},
        {'name': 'short', 'executable': short, 'on_exit': 'shutdown'}]})
    out = io.StringIO()
    assert run(desc, out=out) == 0
    text = out.getvalue()
    assert '[short] hello' in text and '[long] waiting' in text
    assert 'short exited with code 0: shutting down' in text
    assert stopped.read_text() == 'ok'   # the other node got SIGINT and stopped cleanly


def test_a_node_dying_fails_the_graph(tmp_path: Path) -> None:
    crash = script(tmp_path, 'crash', 'time.sleep(0.3); sys.exit(3)')
    forever = script(tmp_path, 'forever', 'while True: time.sleep(0.05)')
    desc = parse_description({'nodes': [{'name': 'crash', 'executable': crash},
                                         {'name': 'forever', 'executable': forever}]})
    out = io.StringIO()
    assert run(desc, out=out) == 1
    assert 'crash died unexpectedly: exited with code 3' in out.getvalue()


def test_a_node_killed_is_reported_and_restarted_when_asked(tmp_path: Path) -> None:
    counter = tmp_path / 'starts'
    flaky = script(tmp_path, 'flaky', (
        f"p = {str(counter)!r}\nimport os\nn = int(open(p).read()) if os.path.exists(p) else 0\n"
        "open(p, 'w').write(str(n + 1))\n"
        "if n < 2: os.kill(os.getpid(), signal.SIGKILL)\ntime.sleep(0.3)"))
    desc = parse_description({'nodes': [
        {'name': 'flaky', 'executable': flaky, 'on_exit': 'restart', 'max_restarts': 3},
        {'name': 'end', 'executable': script(tmp_path, 'end', 'time.sleep(3.0)'),
         'on_exit': 'shutdown'}]})
    out = io.StringIO()
    assert run(desc, out=out) == 0
    text = out.getvalue()
    assert text.count('flaky was killed by SIGKILL (exit code -9): restarted as pid') == 2
    assert counter.read_text() == '3'


def test_sigint_to_the_launcher_stops_everything(tmp_path: Path) -> None:
    f = tmp_path / 'g.yaml'
    forever = script(tmp_path, 'forever', 'print("up", flush=True)\nwhile True: time.sleep(0.05)')
    f.write_text(yaml.safe_dump({'nodes': [{'name': 'a', 'executable': forever},
                                           {'name': 'b', 'executable': forever}]}))
    proc = subprocess.Popen([sys.executable, '-m', 'bhm_nodes.tools.launch', str(f)],
                            stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    deadline = time.monotonic() + 20
    lines = []
    while time.monotonic() < deadline and sum('] up' in line for line in lines) < 2:
        lines.append(proc.stdout.readline())
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0
    assert 'done (exit status 0)' in rest


def test_same_node_name_in_two_namespaces_keeps_its_own_parameters(tmp_path: Path) -> None:
    desc = parse_description({'nodes': [
        {'name': 'prognoser', 'executable': sys.executable, 'namespace': '/b1',
         'parameters': [{'v_eod_v': 18.6}]},
        {'name': 'prognoser', 'executable': sys.executable, 'namespace': '/b2',
         'parameters': [{'v_eod_v': 19.5}]}]})
    values = []
    for spec in desc.nodes:
        cmd = command_for(spec, tmp_path)
        file = cmd[cmd.index('--params-file') + 1]
        values.append(yaml.safe_load(Path(file).read_text())['/**']['ros__parameters']['v_eod_v'])
    assert values == [18.6, 19.5]


def test_a_missing_or_unrunnable_executable_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bhm_nodes.tools.launch import main

    f = tmp_path / 'g.yaml'
    f.write_text(yaml.safe_dump({'nodes': [{'name': 'est', 'executable': 'no_such_node_xyz'}]}))
    assert main([str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bhm-launch: executable 'no_such_node_xyz' not found")
    assert len(err.splitlines()) == 1
    # Found but not runnable (no execute permission): nothing left running, exit 2.
    forever = script(tmp_path, 'forever', 'while True: time.sleep(0.05)')
    blocked = tmp_path / 'blocked'
    blocked.write_text('#!/bin/sh\n')
    desc = parse_description({'nodes': [{'name': 'forever', 'executable': forever},
                                         {'name': 'blocked', 'executable': str(blocked)}]})
    out = io.StringIO()
    assert run(desc, out=out) == 2
    assert 'cannot start blocked: [Errno 13] Permission denied' in out.getvalue()
    assert 'Traceback' not in out.getvalue()
