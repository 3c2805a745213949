"""launch/bhm.launch.py, for users with a ROS 2 install, describes bhm-launch's sample graph.

`launch` and `launch_ros` are not installable from PyPI: where they are missing, the test runs
the file against recording stand-ins of the few classes it uses, so that what it builds is
checked all the same: the executables are console scripts of setup.py, the nodes those of
config/launch_sample.yaml, every params file exists in the checkout, and every inline parameter
is one the node declares (or rclpy's own `use_sim_time`). Where `launch` is importable, the
real LaunchDescription is built as well (a ROS install; not this machine).
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import runpy
import sys
import types
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / 'launch' / 'bhm.launch.py'
# The node module of each executable (setup.py's console scripts).
MODULES = {'sensor_replay': 'sensor_replay', 'estimator': 'estimator_node',
           'prognoser': 'prognoser_node', 'recorder': 'recorder',
           'ground_relay': 'ground_relay', 'foxglove_server': 'foxglove_server'}


class Recorded:
    """A stand-in that keeps its constructor's arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


def stub_modules() -> dict[str, types.ModuleType]:
    names = {
        'launch': ['LaunchDescription'],
        'launch.actions': ['DeclareLaunchArgument', 'EmitEvent', 'RegisterEventHandler'],
        'launch.conditions': ['IfCondition'],
        'launch.event_handlers': ['OnProcessExit'],
        'launch.events': ['Shutdown'],
        'launch.substitutions': ['LaunchConfiguration', 'PythonExpression'],
        'launch_ros.actions': ['Node'],
        'launch_ros.parameter_descriptions': ['ParameterValue'],
    }
    modules = {'launch_ros': types.ModuleType('launch_ros')}
    for name, classes in names.items():
        module = types.ModuleType(name)
        for cls in classes:
            setattr(module, cls, type(cls, (Recorded,), {}))
        modules[name] = module
    return modules


def console_scripts() -> set[str]:
    tree = ast.parse((REPO / 'setup.py').read_text())
    scripts = [node for node in ast.walk(tree) if isinstance(node, ast.Constant)
               and isinstance(node.value, str) and ' = ' in node.value]
    out = {s.value.split(' = ')[0] for s in scripts}
    for node in ast.walk(tree):   # f'name = {PACKAGE}...' entries
        if isinstance(node, ast.JoinedStr) and isinstance(node.values[0], ast.Constant):
            out.add(str(node.values[0].value).split(' = ')[0])
    return out


@pytest.fixture
def described(monkeypatch: pytest.MonkeyPatch) -> Any:
    """The LaunchDescription stand-in the file returns, the share dir being the checkout."""
    for name, module in stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr('ament_index_python.packages.get_package_share_directory',
                        lambda package: str(REPO))
    namespace = runpy.run_path(str(LAUNCH_FILE))
    return namespace['generate_launch_description']()


def ros_launch_installed() -> bool:
    """True if ROS 2's `launch` is importable (not this checkout's launch/ folder, which
    Python takes for a namespace package when the checkout is on sys.path)."""
    spec = importlib.util.find_spec('launch')
    return spec is not None and spec.origin is not None


def test_the_launch_file_compiles_and_is_installed() -> None:
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), 'exec')
    setup_text = (REPO / 'setup.py').read_text()
    assert "glob('launch/*.launch.py')" in setup_text   # installed to share/bhm_nodes/launch
    if ros_launch_installed():   # a ROS install: the real thing too
        from launch import LaunchDescription

        namespace = runpy.run_path(str(LAUNCH_FILE))
        assert isinstance(namespace['generate_launch_description'](), LaunchDescription)


def test_it_describes_the_sample_graph_with_real_executables_files_and_parameters(
        described: Any) -> None:
    entities = described.args[0]
    nodes = [e for e in entities if type(e).__name__ == 'Node']
    arguments = {e.args[0]: e.kwargs['default_value'] for e in entities
                 if type(e).__name__ == 'DeclareLaunchArgument'}
    assert set(arguments) == {'bag', 'rate', 'namespace', 'record', 'use_sim_time',
                              'ground_station', 'foxglove_port'}
    assert Path(arguments['bag']) == REPO / 'bags' / 'sample_flight'
    scripts = console_scripts()
    sample = yaml.safe_load((REPO / 'config' / 'launch_sample.yaml').read_text())['nodes']
    by_name = {n.kwargs['name']: n for n in nodes}
    # The sample's nodes, each with the same executable; the ground station optional.
    for spec in sample:
        assert by_name[spec['name']].kwargs['executable'] == spec['executable']
        assert 'condition' not in by_name[spec['name']].kwargs or spec['name'] == 'recorder'
    assert set(by_name) - {s['name'] for s in sample} == {'ground_relay', 'foxglove_server'}
    for node in nodes:
        kw = node.kwargs
        assert kw['package'] == 'bhm_nodes' and kw['executable'] in scripts, kw
        module = importlib.import_module(f'bhm_nodes.ros.{MODULES[kw["executable"]]}')
        declared = {p.name for p in module.PARAMS} | {'use_sim_time'}
        for entry in kw['parameters']:
            if isinstance(entry, str):
                path = Path(entry)
                assert path.is_file(), f'{kw["name"]}: {path} missing'
                params = yaml.safe_load(path.read_text())['/**']['ros__parameters']
                assert set(params) <= declared, (kw['name'], set(params) - declared)
            else:
                assert set(entry) <= declared, (kw['name'], set(entry) - declared)
                for key, value in entry.items():
                    if isinstance(value, str) and value.endswith('.yaml'):
                        assert Path(value).is_file(), f'{kw["name"]}.{key}: {value} missing'
    # The replay publishes the clock the others run on when use_sim_time is set.
    replay_params = by_name['replay'].kwargs['parameters'][1]
    assert replay_params['publish_clock'].args[0].args[0] == 'use_sim_time'
    for name in ('estimator', 'prognoser', 'recorder', 'ground_relay', 'foxglove_server'):
        assert by_name[name].kwargs['parameters'][-1]['use_sim_time'].args[0].args[0] == \
            'use_sim_time'
    # The graph ends with the replay, as `on_exit: shutdown` does.
    handler = next(e for e in entities if type(e).__name__ == 'RegisterEventHandler')
    assert handler.args[0].kwargs['target_action'] is by_name['replay']
