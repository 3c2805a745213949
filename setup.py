"""ament_python package bhm_nodes: colcon builds it, pip installs it into the project venv."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'bhm_nodes'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml'))),
        (f'share/{PACKAGE}/config/missions', sorted(glob('config/missions/*.yaml'))),
        (f'share/{PACKAGE}/bags/sample_flight', sorted(glob('bags/sample_flight/*'))),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'pyyaml', 'rosbags'],
    zip_safe=True,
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
