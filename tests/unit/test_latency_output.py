"""The figures `make bench` prints from bench/latency.py: the two targets (latency, CPU) can be
found by name alone, whatever else is printed, and the medians of repeated runs are what they
say."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def latency() -> ModuleType:
    spec = importlib.util.spec_from_file_location('bench_latency', ROOT / 'bench' / 'latency.py')
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules['bench_latency'] = module
    spec.loader.exec_module(module)
    return module


def run(p99: str, cpu: str, per_sample: str = '1.0000') -> dict[str, str]:
    return {'batteries': '4', 'estimates_per_sample': per_sample, 'latency_p50_ms': '0.120',
            'latency_p99_ms': p99, 'receive_delay_p99_ms': '0.400',
            'callback_delay_p99_ms': '0.500', 'latency_p99_ms_per_battery': '0.1 0.2 0.3 0.4',
            'cpu_per_battery_pct': cpu, 'prognoser_cpu_pct_per_battery': '9.0',
            'graph_cpu_pct_per_battery': '15.0', 'targets_met': 'yes'}


def test_the_key_figures_are_found_by_name_alone(latency: ModuleType,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """As `make bench` prints them: the C floor's runs first, then the estimators'."""
    floors = [run('0.150', '4.0'), run('0.190', '5.0'), run('0.170', '4.5')]
    ours = [run('0.210', '6.0'), run('0.250', '7.0'), run('0.190', '5.5')]
    latency.print_medians(floors, '_rcl_floor')
    latency.print_medians(ours)
    lines = capsys.readouterr().out.splitlines()
    p99 = [line for line in lines if 'latency_p99_ms:' in line]
    cpu = [line for line in lines if 'cpu_per_battery_pct:' in line]
    assert p99 == ['latency_p99_ms: 0.210'] and cpu == ['cpu_per_battery_pct: 6.0']
    assert 'latency_p99_ms_rcl_floor: 0.170' in lines
    assert 'latency_p99_ms_runs: 0.210 0.250 0.190' in lines
    assert 'latency_p99_ms_per_battery: 0.100 0.200 0.300 0.400' not in lines   # one decimal
    assert 'latency_p99_ms_per_battery: 0.1 0.2 0.3 0.4' in lines
    assert lines[-1].startswith('targets_met: yes')


@pytest.mark.parametrize('p99, cpu, per_sample, met', [
    (1.9, 9.9, 1.0, 'yes'),
    (2.1, 5.0, 1.0, 'no'),
    (0.2, 10.5, 1.0, 'no'),
    (0.2, 5.0, 0.99, 'no'),   # estimates lost: they are in no percentile
])
def test_targets(latency: ModuleType, p99: float, cpu: float, per_sample: float,
                 met: str) -> None:
    assert latency._targets_line(p99, cpu, per_sample).startswith(f'targets_met: {met} ')
