"""ament_python package bhm_nodes: colcon builds it, pip installs it into the project venv.

One C extension, `bhm_nodes.ros._sample_loop` (the estimator's per-sample path through rcl), is
compiled against the ROS prefixes: every entry of AMENT_PREFIX_PATH (a colcon workspace's
install of bhm_msgs, the underlay) and this Python's prefix (the project venv, where the ROS
wheels and `make setup`'s bhm_msgs put include/ and lib/).
"""
import os
import sys
from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup

PACKAGE = 'bhm_nodes'


def ros_prefixes() -> list[Path]:
    """The ROS install prefixes to compile against, in order, each once: those of
    AMENT_PREFIX_PATH, and this Python's prefix when it is one (it has an ament index: the
    project venv, where the wheels and `make setup`'s bhm_msgs install)."""
    names = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    candidates = [Path(n) for n in names]
    if (Path(sys.prefix) / 'share' / 'ament_index').is_dir():
        candidates.append(Path(sys.prefix))
    out: list[Path] = []
    for prefix in candidates:
        if (prefix / 'include').is_dir() and prefix.resolve() not in out:
            out.append(prefix.resolve())
    return out


def ros_include_dirs(prefix: Path) -> list[str]:
    """The header directories of a ROS prefix: include/<package> holding <package>/ (ROS 2's
    layout), never the prefix's other directories (under /usr, those of the kernel and libc)."""
    return [str(d) for d in sorted((prefix / 'include').iterdir())
            if d.is_dir() and (d / d.name).is_dir()]


def sample_loop_extension() -> Extension:
    prefixes = ros_prefixes()
    includes = [d for p in prefixes for d in ros_include_dirs(p)]
    libs = [str(p / 'lib') for p in prefixes if (p / 'lib').is_dir()]
    # Optional: a machine that cannot build it still gets the package; the nodes then say so
    # and use their rclpy sample path (`make setup` checks that it was built).
    return Extension(
        f'{PACKAGE}.ros._sample_loop', sources=[f'{PACKAGE}/ros/_sample_loop.c'],
        depends=[f'{PACKAGE}/core/fast_tracker_api.h'],
        include_dirs=includes + [f'{PACKAGE}/core'], library_dirs=libs,
        runtime_library_dirs=libs,
        libraries=['rcl', 'rcutils', 'rmw', 'rosidl_runtime_c',
                   'sensor_msgs__rosidl_typesupport_c', 'sensor_msgs__rosidl_generator_c',
                   'bhm_msgs__rosidl_typesupport_c', 'bhm_msgs__rosidl_generator_c'],
        # Its fast path computes the sample's time and SOC bounds as conversions.py does: no
        # fused multiply-adds.
        extra_compile_args=['-O2', '-Wall', '-Wno-missing-field-initializers',
                            '-ffp-contract=off'], optional=True)


def fast_tracker_extension() -> Extension:
    # No ROS: a thread-safe holder of one tracker's state (bhm_nodes/core/_fast_tracker.c) for
    # the compiled tracker step it calls by address, shared with the estimator's C sample loop.
    # Optional: without it, SocTracker calls the compiled step from Python.
    return Extension(
        f'{PACKAGE}.core._fast_tracker', sources=[f'{PACKAGE}/core/_fast_tracker.c'],
        depends=[f'{PACKAGE}/core/fast_tracker_api.h'],
        extra_compile_args=['-O2', '-Wall'], optional=True)


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    ext_modules=[sample_loop_extension(), fast_tracker_extension()],
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        # Params files, battery presets and launch descriptions; the Foxglove (.json) and
        # PlotJuggler (.xml) layouts.
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml') + glob('config/*.json')
                                           + glob('config/*.xml'))),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.launch.py'))),
        (f'share/{PACKAGE}/config/missions', sorted(glob('config/missions/*.yaml'))),
        (f'share/{PACKAGE}/bags/sample_flight', sorted(glob('bags/sample_flight/*'))),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'pyyaml', 'rosbags'],
    zip_safe=False,
    maintainer='bhm_nodes developers',
    maintainer_email='bhm-nodes@users.noreply.github.com',
    description='Onboard battery health management for drones (SOC estimation, EOD prediction).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            f'sensor_replay = {PACKAGE}.ros.sensor_replay:main',
            f'estimator = {PACKAGE}.ros.estimator_node:main',
            f'prognoser = {PACKAGE}.ros.prognoser_node:main',
            f'recorder = {PACKAGE}.ros.recorder:main',
            f'aircraft_summary = {PACKAGE}.ros.aircraft_summary:main',
            f'mavlink_bridge = {PACKAGE}.ros.mavlink_bridge:main',
            f'ground_relay = {PACKAGE}.ros.ground_relay:main',
            f'foxglove_server = {PACKAGE}.ros.foxglove_server:main',
            f'bhm-launch = {PACKAGE}.tools.launch:main',
            f'bhm-record = {PACKAGE}.ros.recorder:main',
            f'bhm-demo = {PACKAGE}.tools.demo:main',
            f'bhm-identify = {PACKAGE}.tools.identify:main',
            f'bhm-evaluate = {PACKAGE}.tools.evaluate:main',
            f'bhm-simulate = {PACKAGE}.tools.simulate:main',
            f'bhm-monitor = {PACKAGE}.tools.monitor:main',
        ],
    },
)
