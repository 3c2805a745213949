"""package.xml declares every import of bhm_nodes/ with a rosdep key that resolves, as far as
can be checked without rosdep (not installed here, and its rules index is on the network).

A key is good if it is (1) a package of the workspace (crawled from the README's
`rosdep install --from-paths` as rosdep crawls, with catkin_pkg), (2) a ROS 2 Jazzy package
installed here (the wheels are Jazzy's packages; rosdep resolves package names from the
distribution), (3) a key read in rosdep's own rules, ros/rosdistro rosdep/python.yaml (the list
below, each with an `ubuntu` rule there), or (4) a key of this repository's rosdep source,
rosdep/bhm_nodes.yaml, whose pip package is one of requirements/base.in.
"""
from __future__ import annotations

import ast
import re
import shlex
import sys
from pathlib import Path

import yaml
from catkin_pkg.package import parse_package
from catkin_pkg.packages import find_packages

REPO = Path(__file__).resolve().parents[2]
VENV_INDEX = Path(sys.prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
# Keys of rosdep/python.yaml in ros/rosdistro, read there (each has debian and ubuntu rules).
# Not there: rosbags, mcap, pymavlink, pyulog, foxglove-sdk; python3-numba only for Debian and Ubuntu
# bionic/focal (no noble): those are in rosdep/bhm_nodes.yaml.
ROSDEP_PYTHON_KEYS = {'python3-numpy', 'python3-scipy', 'python3-yaml', 'python3-matplotlib',
                      'python3-tqdm', 'python3-pytest', 'python3-pytest-timeout'}
# Top-level module -> the package.xml key that installs it.
IMPORT_KEYS = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces', 'sensor_msgs': 'sensor_msgs',
    'std_msgs': 'std_msgs', 'builtin_interfaces': 'builtin_interfaces',
    'diagnostic_msgs': 'diagnostic_msgs', 'rosgraph_msgs': 'rosgraph_msgs',
    'bhm_msgs': 'bhm_msgs', 'numpy': 'python3-numpy', 'scipy': 'python3-scipy',
    'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm',
    'numba': 'python3-numba-pip', 'rosbags': 'python3-rosbags-pip', 'mcap': 'python3-mcap-pip',
    'pymavlink': 'python3-pymavlink-pip', 'pyulog': 'python3-pyulog-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
}
# Imported on use by one optional feature, with a clear error when missing.
OPTIONAL = {'pybamm': 'bhm-simulate --truth pybamm'}


def imported_modules() -> set[str]:
    """Top-level names of every module the package imports (function-level imports included)."""
    names: set[str] = set()
    for path in (REPO / 'bhm_nodes').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                names.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names - set(sys.stdlib_module_names) - {'bhm_nodes', '__future__'}


def keys(package_xml: Path) -> set[str]:
    pkg = parse_package(str(package_xml))
    return {d.name for kind in ('build_depends', 'buildtool_depends', 'build_export_depends',
                                'exec_depends', 'test_depends', 'doc_depends')
            for d in getattr(pkg, kind)}


def readme_command(command: str) -> list[str]:
    """The README's `<command> ...` line as words (an environment assignment before it
    dropped)."""
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    lines = [line for line in readme.splitlines()
             if re.match(rf'^(\w+=\S+ )*{re.escape(command)} ', line)]
    assert len(lines) == 1, f'the README should have one {command!r} line, has {lines}'
    return [w for w in shlex.split(lines[0]) if not re.match(r'^\w+=', w)]


def from_paths(words: list[str], option: str) -> list[str]:
    """The paths after `option`, up to the next option."""
    rest = words[words.index(option) + 1:]
    return rest[:next((i for i, w in enumerate(rest) if w.startswith('-')), len(rest))]


def own_rosdep_rules() -> dict[str, dict[str, dict[str, dict[str, list[str]]]]]:
    return yaml.safe_load((REPO / 'rosdep' / 'bhm_nodes.yaml').read_text())


def base_in_packages() -> set[str]:
    lines = (REPO / 'requirements' / 'base.in').read_text().splitlines()
    return {re.split(r'[=<>\[ ]', line)[0].lower() for line in lines
            if line.strip() and not line.startswith('#')}


def test_every_import_has_its_key_in_package_xml() -> None:
    declared = keys(REPO / 'package.xml')
    imports = imported_modules()
    unknown = imports - set(IMPORT_KEYS) - set(OPTIONAL)
    assert not unknown, f'imports without a rosdep key in this test (and package.xml): {unknown}'
    missing = {m: IMPORT_KEYS[m] for m in imports if m in IMPORT_KEYS
               and IMPORT_KEYS[m] not in declared}
    assert not missing, f'package.xml lacks the keys of these imports: {missing}'


def test_every_key_of_both_packages_resolves() -> None:
    # The workspace has this checkout as src/bhm_nodes.
    workspace: dict[str, Path] = {}
    for path in from_paths(readme_command('rosdep install'), '--from-paths'):
        assert path.startswith('src/bhm_nodes'), path
        base = REPO / path.removeprefix('src/bhm_nodes').lstrip('/')
        workspace.update({pkg.name: base / rel for rel, pkg in find_packages(str(base)).items()})
    assert set(workspace) == {'bhm_nodes', 'bhm_msgs'}
    # From src alone the crawler stops at the root package.xml: bhm_msgs is never found.
    assert {p.name for p in find_packages(str(REPO)).values()} == {'bhm_nodes'}
    own = own_rosdep_rules()
    for name, folder in workspace.items():
        for key in keys(folder / 'package.xml'):
            ros_package = key in workspace or (VENV_INDEX / key).is_file()
            assert ros_package or key in ROSDEP_PYTHON_KEYS or key in own, (
                f'{name}: rosdep key {key!r} is no ROS package, no key of rosdep/python.yaml '
                'and none of rosdep/bhm_nodes.yaml')


def test_the_own_rosdep_rules_are_pip_packages_of_base_in_and_all_used() -> None:
    own = own_rosdep_rules()
    assert set(own) <= keys(REPO / 'package.xml')
    assert not set(own) & ROSDEP_PYTHON_KEYS     # never shadow an upstream key
    pinned = base_in_packages()
    for key, rules in own.items():
        assert key.endswith('-pip') and {'debian', 'ubuntu'} <= set(rules), key
        for platform, rule in rules.items():
            packages = rule['pip']['packages']
            assert packages and {p.lower() for p in packages} <= pinned, (key, platform)


def test_readme_builds_the_packages_rosdep_installs() -> None:
    rosdep = readme_command('rosdep install')
    colcon = readme_command('colcon build')
    assert from_paths(colcon, '--base-paths') == from_paths(rosdep, '--from-paths') == [
        'src/bhm_nodes', 'src/bhm_nodes/msg_schemas']
    assert '--ignore-src' in rosdep and rosdep[rosdep.index('--rosdistro') + 1] == 'jazzy'
    # The rosdep source it relies on is registered by the README's lines before it.
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    assert readme.index('src/bhm_nodes/rosdep/bhm_nodes.yaml') < readme.index('rosdep update') \
        < readme.index('rosdep install')
