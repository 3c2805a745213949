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
    """The ROS install prefixes to compile against, in order, each once."""
    names = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    out: list[Path] = []
    for prefix in [*map(Path, names), Path(sys.prefix)]:
        if (prefix / 'include').is_dir() and prefix.resolve() not in out:
            out.append(prefix.resolve())
    return out


def sample_loop_extension() -> Extension:
    prefixes = ros_prefixes()
    # ROS 2 installs each package's headers in include/<package>/<package>/...
    includes = [str(d) for p in prefixes for d in sorted((p / 'include').iterdir()) if d.is_dir()]
    libs = [str(p / 'lib') for p in prefixes if (p / 'lib').is_dir()]
    return Extension(
        f'{PACKAGE}.ros._sample_loop', sources=[f'{PACKAGE}/ros/_sample_loop.c'],
        include_dirs=includes, library_dirs=libs, runtime_library_dirs=libs,
        libraries=['rcl', 'rcutils', 'rmw', 'rosidl_runtime_c',
                   'sensor_msgs__rosidl_typesupport_c', 'sensor_msgs__rosidl_generator_c',
                   'bhm_msgs__rosidl_typesupport_c', 'bhm_msgs__rosidl_generator_c'],
        extra_compile_args=['-O2', '-Wall', '-Wno-missing-field-initializers'])


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    ext_modules=[sample_loop_extension()],
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml'))),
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
            f'bhm-launch = {PACKAGE}.tools.launch:main',
            f'bhm-record = {PACKAGE}.ros.recorder:main',
            f'bhm-demo = {PACKAGE}.tools.demo:main',
            'bhm-identify = bhm_nodes.tools.identify:main',
            f'bhm-evaluate = {PACKAGE}.tools.evaluate:main',
            f'bhm-simulate = {PACKAGE}.tools.simulate:main',
            f'bhm-monitor = {PACKAGE}.tools.monitor:main',
        ],
    },
)
