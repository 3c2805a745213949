"""The numerical core and the file I/O must import no ROS (STYLE: a pure core, thin nodes)."""
from __future__ import annotations

import subprocess
import sys

CORE_MODULES = [
    'bhm_nodes.core.adaptive', 'bhm_nodes.core.aircraft', 'bhm_nodes.core.alerts',
    'bhm_nodes.core.battery', 'bhm_nodes.core.estimators', 'bhm_nodes.core.ffrls',
    'bhm_nodes.core.flight_plan', 'bhm_nodes.prognosis',
    'bhm_nodes.evaluation.offline', 'bhm_nodes.evaluation.metrics',
    'bhm_nodes.evaluation.bag_summary',
    'bhm_nodes.models', 'bhm_nodes.models.ocv',
    'bhm_nodes.core.tracker', 'bhm_nodes.recordings.recording',
    'bhm_nodes.sim.flight', 'bhm_nodes.sim.truth',
    'bhm_nodes.ground_station.view', 'bhm_nodes.ground_station.decimation',
    'bhm_nodes.sim.mission', 'bhm_nodes.sim.output',
    'bhm_nodes.sim.pybamm_cell',
]


def test_core_imports_no_rclpy_and_no_message_packages() -> None:
    code = (
        'import sys\n'
        f'for name in {CORE_MODULES!r}:\n'
        '    __import__(name)\n'
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')\n"
        "             or m.split('.')[0].endswith('_msgs'))\n"
        'print(",".join(bad))\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '', f'the core imported ROS modules: {out.stdout.strip()}'
