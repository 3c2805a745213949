"""`bhm-launch`: start a graph of bhm nodes as separate processes from a YAML description.

    bhm-launch graph.yaml [--set replay.rate=20.0 ...]

The description (see config/launch_sample.yaml):

    environment: {ROS_DOMAIN_ID: '42'}      # optional, added to every node's environment
    nodes:
      - name: replay                         # node name (remapped with __node) and log prefix
        executable: sensor_replay            # a console script of the venv, or a path
        namespace: /b1                       # optional
        parameters:                          # params files and/or inline mappings, in order
          - ${share}/config/sensor_replay.yaml
          - {file: ${share}/bags/sample_flight, rate: 20.0}
        remappings: {battery/state: battery/raw}   # optional
        on_exit: shutdown                    # fail (default) | shutdown | restart | ignore
        max_restarts: 3                      # with on_exit: restart (restarted on a non-zero exit)
        stop_last: false                     # stopped after the others (e.g. a recorder)

`${share}` is the installed share/bhm_nodes directory; relative paths are taken from the
current directory, as the nodes themselves would take them. Every node's output is forwarded,
each line prefixed with its name. Ctrl-C (SIGINT) or SIGTERM, or the exit of a node marked
`on_exit: shutdown`, stops the graph: SIGINT to every node (the `stop_last` ones after the others), SIGTERM and then SIGKILL for
those that do not stop. The exit status is 0 when the graph ended as described, 1 when a node
died unexpectedly (or a `shutdown` node failed), 2 for a bad description or a node that cannot
be started (its executable missing or not executable: one line, nothing started or all stopped).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from bhm_nodes.config.schema import reject_unknown, SchemaError
from bhm_nodes.config.share import share_file
from bhm_nodes.config.yaml_files import parse_yaml, read_yaml_file, YamlFileError
from bhm_nodes.tools.cli import make_parser, summary_of

ON_EXIT = ('fail', 'shutdown', 'restart', 'ignore')
STOP_TIMEOUT_S = 5.0


class DescriptionError(ValueError):
    """The launch description is malformed."""


@dataclass
class NodeSpec:
    """One node of the description."""

    name: str
    executable: str
    namespace: str = ''
    parameters: list[Any] = field(default_factory=list)
    remappings: dict[str, str] = field(default_factory=dict)
    arguments: list[str] = field(default_factory=list)
    on_exit: str = 'fail'
    stop_last: bool = False
    max_restarts: int = 3


@dataclass
class Description:
    """The whole graph."""

    nodes: list[NodeSpec]
    environment: dict[str, str]


def _share_dir() -> str:
    return str(share_file('package.xml').parent)


def _substitute(value: Any) -> Any:
    if isinstance(value, str):
        return value.replace('${share}', _share_dir()) if '${share}' in value else value
    if isinstance(value, dict):
        return {k: _substitute(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(v) for v in value]
    return value


def _resolve_path(text: str) -> str:
    return str(Path(text).resolve())


def parse_description(data: Any) -> Description:
    """Validate a parsed description; paths and `${share}` are resolved here."""
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or not data['nodes']:
        raise DescriptionError("the description needs a non-empty list 'nodes'")
    try:
        reject_unknown(data, ('environment', 'nodes'), '')
    except SchemaError as err:
        raise DescriptionError(str(err)) from None
    env = data.get('environment', {}) or {}
    if not isinstance(env, dict):
        raise DescriptionError("'environment' must be a mapping of names to values")
    nodes = []
    for k, raw in enumerate(data['nodes']):
        where = f'nodes[{k}]'
        if not isinstance(raw, dict):
            raise DescriptionError(f'{where} must be a mapping')
        try:
            reject_unknown(raw, tuple(NodeSpec.__dataclass_fields__), where)
        except SchemaError as err:
            raise DescriptionError(str(err)) from None
        for key in ('name', 'executable'):
            if not isinstance(raw.get(key), str) or not raw[key]:
                raise DescriptionError(f'{where}: {key!r} is required (a string)')
        spec = NodeSpec(**_substitute(raw))
        if spec.on_exit not in ON_EXIT:
            raise DescriptionError(f'{where}: on_exit must be one of {ON_EXIT}, got {spec.on_exit!r}')
        params = []
        for p in spec.parameters:
            if isinstance(p, str):
                params.append(_resolve_path(p))
            elif isinstance(p, dict):
                params.append({name: (_resolve_path(v)
                                      if name in ('file', 'battery_file', 'output') and v else v)
                               for name, v in p.items()})
            else:
                raise DescriptionError(f'{where}: parameters must be file paths or mappings')
        spec.parameters = params
        nodes.append(spec)
    names = [n.name for n in nodes]
    if len(set(zip(names, [n.namespace for n in nodes]))) != len(nodes):
        raise DescriptionError(f'node names must be unique within a namespace: {names}')
    return Description(nodes=nodes, environment={k: str(v) for k, v in env.items()})


def load_description(path: Path, overrides: list[str]) -> Description:
    """Read a description file and apply `--set node.param=value` overrides."""
    try:
        data = read_yaml_file(path, what='launch description')
    except YamlFileError as err:
        raise DescriptionError(str(err)) from None
    desc = parse_description(data)
    for item in overrides:
        target, sep, value = item.partition('=')
        node_name, dot, param = target.partition('.')
        if not sep or not dot:
            raise DescriptionError(f'--set takes node.param=value, got {item!r}')
        matches = [n for n in desc.nodes if n.name == node_name]
        if not matches:
            raise DescriptionError(f'--set {item!r}: no node named {node_name!r}')
        for node in matches:
            try:
                node.parameters.append({param: parse_yaml(value, origin=f'--set {item!r}')})
            except YamlFileError as err:
                raise DescriptionError(str(err)) from None
    return desc


def _executable(name: str) -> str:
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise DescriptionError(f'executable {name!r} not found beside {sys.executable} or on PATH')
    return found


def command_for(spec: NodeSpec, tmpdir: Path) -> list[str]:
    """The command line of one node: its executable and --ros-args."""
    args = [_executable(spec.executable), *spec.arguments, '--ros-args',
            '-r', f'__node:={spec.name}']
    if spec.namespace:
        args += ['-r', f'__ns:={spec.namespace}']
    for k, p in enumerate(spec.parameters):
        if isinstance(p, str):
            args += ['--params-file', p]
        else:
            ns = spec.namespace.strip('/').replace('/', '_')
            file = tmpdir / f'{ns}__{spec.name}_{k}.yaml'
            file.write_text(yaml.safe_dump({'/**': {'ros__parameters': p}}), encoding='utf-8')
            args += ['--params-file', str(file)]
    for src, dst in spec.remappings.items():
        args += ['-r', f'{src}:={dst}']
    return args


class Process:
    """One running node with its output forwarded line by line."""

    def __init__(self, spec: NodeSpec, command: list[str], env: dict[str, str],
                 out: TextIO, lock: threading.Lock) -> None:
        self.spec = spec
        self.command = command
        self.env = env
        self.out = out
        self.lock = lock
        self.restarts = 0
        self.ignored_exit = False
        self.proc: subprocess.Popen[str] | None = None
        self.forwarders: list[threading.Thread] = []
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(self.command, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     start_new_session=True)
        forwarder = threading.Thread(target=self._forward, args=(self.proc,), daemon=True)
        forwarder.start()
        self.forwarders.append(forwarder)

    def _forward(self, proc: subprocess.Popen[str]) -> None:
        if proc.stdout is None:
            return
        with proc.stdout:
            for line in proc.stdout:
                with self.lock:
                    self.out.write(f'[{self.spec.name}] {line}')
                    self.out.flush()

    def join_output(self, timeout_s: float = 2.0) -> None:
        """Wait until everything the process printed has been forwarded."""
        for forwarder in self.forwarders:
            forwarder.join(timeout_s)

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass


def exit_text(code: int) -> str:
    """How a process ended, from its return code (negative: killed by that signal)."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f'signal {-code}'
        return f'was killed by {name} (exit code {code})'
    return f'exited with code {code}'


def _stop(group: list[Process], log: Any) -> None:
    for sig, wait in ((signal.SIGINT, STOP_TIMEOUT_S), (signal.SIGTERM, 3.0),
                      (signal.SIGKILL, 2.0)):
        alive = [p for p in group if p.poll() is None]
        if not alive:
            return
        if sig != signal.SIGINT:
            log(f'{", ".join(p.spec.name for p in alive)} still running: sending '
                f'{signal.Signals(sig).name}')
        for p in alive:
            p.signal(sig)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)


def run(desc: Description, *, out: TextIO = sys.stdout) -> int:
    """Run the graph until it ends; return the exit status (see the module docstring)."""
    lock = threading.Lock()

    def log(text: str) -> None:
        with lock:
            out.write(f'[bhm-launch] {text}\n')
            out.flush()

    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    env.update(desc.environment)
    stop_requested = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop_requested.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    procs: list[Process] = []
    with tempfile.TemporaryDirectory(prefix='bhm-launch-') as tmp:
        try:
            for spec in desc.nodes:
                try:
                    procs.append(Process(spec, command_for(spec, Path(tmp)), env, out, lock))
                except (OSError, DescriptionError) as err:   # not executable, gone since
                    log(f'cannot start {spec.name}: {err}')
                    status = 2
                    stop_requested.set()
                    break
            else:
                log('started ' + ', '.join(f'{p.spec.name} (pid {p.proc.pid})'
                                           for p in procs if p.proc))
            while not stop_requested.is_set():
                for p in procs:
                    code = p.poll()
                    if code is None or p.ignored_exit:
                        continue
                    action = p.spec.on_exit
                    if action == 'restart' and code == 0:
                        action = 'ignore'   # a clean exit is not a crash
                    if action == 'restart' and p.restarts < p.spec.max_restarts:
                        p.restarts += 1
                        try:
                            p.start()
                        except OSError as err:
                            log(f'{p.spec.name} {exit_text(code)}: cannot restart it: {err}')
                            status = 1
                            stop_requested.set()
                            break
                        log(f'{p.spec.name} {exit_text(code)}: restarted as pid '
                            f'{p.proc.pid if p.proc else "?"} '
                            f'({p.restarts}/{p.spec.max_restarts})')
                        continue
                    if action == 'shutdown':
                        log(f'{p.spec.name} {exit_text(code)}: shutting down')
                        status = 0 if code == 0 else 1
                        stop_requested.set()
                        break
                    if action == 'ignore':
                        log(f'{p.spec.name} {exit_text(code)} (ignored)')
                        p.ignored_exit = True
                        continue
                    log(f'{p.spec.name} died unexpectedly: {exit_text(code)}')
                    status = 1
                    stop_requested.set()
                    break
                time.sleep(0.05)
        finally:
            _stop([p for p in procs if not p.spec.stop_last], log)
            _stop([p for p in procs if p.spec.stop_last], log)
            for p in procs:
                p.join_output()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    log(f'done (exit status {status})')
    return status


def main(argv: list[str] | None = None) -> int:
    """Console script `bhm-launch`."""
    parser = make_parser('bhm-launch', summary_of(__doc__),
                         epilog='\n\n'.join(__doc__.split('\n\n')[2:]).strip())
    parser.add_argument('description', type=Path, help='YAML launch description')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='override a parameter of a node (YAML value)')
    args = parser.parse_args(argv)
    try:
        desc = load_description(args.description, args.set)
        for spec in desc.nodes:   # every executable found before any node starts
            _executable(spec.executable)
    except DescriptionError as err:
        print(f'bhm-launch: {err}', file=sys.stderr)
        return 2
    return run(desc)


if __name__ == '__main__':
    raise SystemExit(main())
