"""`colcon build` of this checkout gives the install layout `ros2 run bhm_nodes <node>` relies on.

The checkout's files (tracked or new, not ignored; their working-tree contents) are exported to a
temporary workspace as src/bhm_nodes and built there by the README's `colcon build` line, read
from the README, with the venv's colcon (colcon-core + colcon-ros, requirements/base.in), the venv
being the ROS underlay as /opt/ros/jazzy is on a ROS install.
Nothing is written to the repository's build/, install/ or log/, nor to the venv. The build runs
once per module: about 30 s of CPU, most of it CMake compiling bhm_msgs' type supports (42 s of
wall time measured on the 2-core machine at load 3, two to four minutes at load 6 and more).
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)
NODES = ('sensor_replay', 'estimator', 'prognoser', 'recorder', 'aircraft_summary',
         'mavlink_bridge', 'ground_relay', 'foxglove_server')
MESSAGES = ('SocEstimate', 'EodPrediction')

# The build takes most of this module's time; the first test's timeout includes it.
pytestmark = pytest.mark.timeout(900)


class Workspace(NamedTuple):
    """A built colcon workspace and the environment of a shell that sourced its setup.sh."""

    src: Path
    install: Path
    sourced_env: dict[str, str]


def checkout_files(repo: Path) -> list[Path]:
    """The checkout's files as a clone plus its uncommitted work has them (relative paths).

    Tracked files, and new ones git does not ignore (so work in progress that imports a new
    module builds as it runs); not build/, install/, .venv or runs/.
    """
    if shutil.which('git') is None or not (repo / '.git').exists():
        pytest.skip(f'{repo} is not a git checkout (or git is missing): nothing to export')
    out = subprocess.run(['git', '-C', str(repo), 'ls-files', '-z', '--cached', '--others',
                          '--exclude-standard'], check=True, capture_output=True).stdout.decode()
    return [Path(name) for name in out.split('\0') if name and (repo / name).is_file()]


def underlay_env(tmp: Path) -> dict[str, str]:
    """This environment without the test's own ROS/Python set-up, with the venv as the underlay."""
    env = {key: value for key, value in os.environ.items()
           if not key.startswith(('COLCON_', 'AMENT_', 'ROS_', '_ROS_WHEELS'))
           and key not in ('CMAKE_PREFIX_PATH', 'PYTHONPATH', 'LD_LIBRARY_PATH')}
    env.update({'AMENT_PREFIX_PATH': str(VENV), 'CMAKE_PREFIX_PATH': str(VENV),
                'PATH': f'{VENV / "bin"}{os.pathsep}{env.get("PATH", "")}',
                'COLCON_HOME': str(tmp / 'colcon_home'), 'ROS_HOME': str(tmp / 'ros_home'),
                'PYTHONDONTWRITEBYTECODE': '1'})
    return env


def readme_colcon_line() -> list[str]:
    """The README's one `colcon build ...` line, as words."""
    lines = [line for line in (REPO / 'README.md').read_text(encoding='utf-8').splitlines()
             if re.match(r'^colcon build ', line)]
    assert len(lines) == 1, f'the README should have one colcon build line, has {lines}'
    return shlex.split(lines[0])


def build_failure(log_base: Path, result: subprocess.CompletedProcess[str]) -> str:
    """The colcon output and the tail of every package's build log, for a failed build."""
    parts = [f'colcon exited {result.returncode}', result.stdout[-3000:], result.stderr[-3000:]]
    for log in sorted(log_base.glob('latest_build/*/stdout_stderr.log')):
        parts.append(f'--- {log.parent.name}\n{log.read_text(errors="replace")[-3000:]}')
    return '\n'.join(parts)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    tmp = tmp_path_factory.mktemp('colcon_ws')
    src = tmp / 'src' / 'bhm_nodes'
    for rel in checkout_files(REPO):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, src / rel)
    # The venv's own colcon: the installed executables' shebang is the interpreter colcon runs
    # in, and it must be the one that has rclpy.
    colcon = VENV / 'bin' / 'colcon'
    if not colcon.exists():
        pytest.fail(f'{colcon} not found: colcon-core and colcon-ros are in requirements/base.in, '
                    'run make setup')
    env = underlay_env(tmp)
    install = tmp / 'install'
    # The README's line, run in the workspace as a user runs it (build/, install/, log/ there),
    # with what this machine needs appended: the venv's interpreter for CMake (a ROS install's
    # CMake finds the system Python), no CMake tests, the console quieter.
    words = readme_colcon_line()
    cmd = [str(colcon), *words[1:], '--event-handlers', 'console_direct-',
           '--cmake-args', '-DBUILD_TESTING=OFF', f'-DPython3_EXECUTABLE={sys.executable}']
    result = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=840)
    if result.returncode != 0:
        pytest.fail(build_failure(tmp / 'log', result))
    assert (tmp / 'build').is_dir() and (tmp / 'log').is_dir()   # the defaults: in the workspace
    # What a user's shell has after `source install/setup.sh` over the underlay.
    sourced = subprocess.run(['sh', '-c', '. "$1" && env -0', 'sh', str(install / 'setup.sh')],
                             env=env, check=True, capture_output=True, text=True).stdout
    sourced_env = dict(line.split('=', 1) for line in sourced.split('\0') if '=' in line)
    return Workspace(src, install, sourced_env)


def package_prefix(env: dict[str, str], package: str) -> Path:
    """The prefix of `package` in the ament index, as `ros2 run` finds it (first one wins)."""
    for prefix in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        marker = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if prefix and marker.is_file():
            return Path(prefix)
    msg = f'package {package!r} not in the ament index of {env.get("AMENT_PREFIX_PATH")!r}'
    raise LookupError(msg)


def test_the_install_space_has_the_ament_python_layout(workspace: Workspace) -> None:
    nodes = workspace.install / 'bhm_nodes'
    for exe in NODES:
        path = nodes / 'lib' / 'bhm_nodes' / exe
        assert path.is_file() and os.access(path, os.X_OK), f'{path} missing or not executable'
    share = nodes / 'share' / 'bhm_nodes'
    assert (share / 'package.xml').read_bytes() == (workspace.src / 'package.xml').read_bytes()
    index = 'share/ament_index/resource_index'
    assert (nodes / index / 'packages' / 'bhm_nodes').is_file()
    msgs = workspace.install / 'bhm_msgs'
    assert (msgs / index / 'packages' / 'bhm_msgs').is_file()
    interfaces = (msgs / index / 'rosidl_interfaces' / 'bhm_msgs').read_text().split()
    assert {f'msg/{name}.msg' for name in MESSAGES} <= set(interfaces), interfaces
    # Every config file, layout, launch file and the sample bag of the checkout, byte for byte.
    shipped = [p for pattern in ('config/*.yaml', 'config/*.json', 'config/*.xml',
                                 'config/missions/*.yaml', 'launch/*.launch.py',
                                 'bags/sample_flight/*')
               for p in sorted(workspace.src.glob(pattern))]
    assert len(shipped) >= 11
    assert {'foxglove_layout.json', 'plotjuggler_layout.xml', 'bhm.launch.py'} <= {
        p.name for p in shipped}
    for source in shipped:
        installed = share / source.relative_to(workspace.src)
        assert installed.is_file(), f'{installed} not installed'
        assert installed.read_bytes() == source.read_bytes(), f'{installed} differs from {source}'


def test_the_sourced_install_imports_both_packages_from_itself(workspace: Workspace) -> None:
    code = ('import bhm_msgs.msg, bhm_nodes.ros.estimator_node as node, bhm_nodes.config.share as paths\n'
            'from bhm_msgs.msg import EodPrediction, SocEstimate\n'
            'assert SocEstimate(soc=0.5).soc == 0.5 and EodPrediction().method == ""\n'
            'print(bhm_msgs.msg.__file__, node.__file__, paths.packaged_battery_file(),'
            ' paths.sample_bag(), sep="\\n")\n')
    # Run outside the checkout: `python -c` puts the working directory first on sys.path.
    result = subprocess.run([sys.executable, '-c', code], env=workspace.sourced_env,
                            cwd=workspace.install, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    msgs_file, node_file, battery, bag = map(Path, result.stdout.split())
    # The venv also holds both packages (make setup): the install space must come first.
    assert msgs_file.is_relative_to(workspace.install / 'bhm_msgs'), msgs_file
    assert node_file.is_relative_to(workspace.install / 'bhm_nodes'), node_file
    share = workspace.install / 'bhm_nodes' / 'share' / 'bhm_nodes'
    assert battery.is_relative_to(share) and bag.is_relative_to(share), (battery, bag)


def test_an_installed_node_runs_as_ros2_run_would_start_it(
        workspace: Workspace, ros_env: dict[str, str], tmp_path: Path) -> None:
    # The node is a DDS participant until it reads its parameters: keep it on a private graph.
    env = dict(workspace.sourced_env, **{key: ros_env[key] for key in (
        'ROS_DOMAIN_ID', 'ROS_HOME', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'RCUTILS_COLORIZED_OUTPUT')})
    prefix = package_prefix(env, 'bhm_nodes')
    assert prefix == workspace.install / 'bhm_nodes'
    exe = prefix / 'lib' / 'bhm_nodes' / 'estimator'
    result = subprocess.run([str(exe), '--ros-args', '-p', 'estimator:=bad'], env=env,
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    output = result.stdout + result.stderr
    fatal = [line for line in output.splitlines() if 'FATAL' in line]
    assert result.returncode == 1, output
    assert len(fatal) == 1 and "parameter 'estimator' must be one of" in fatal[0], output
    assert 'Traceback' not in output
