"""`raise_niceness`: every thread of the process, raised only, in a child process (niceness
cannot be lowered again without privileges, so this test process keeps its own)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bhm_nodes.ros.common import ConfigError, raise_niceness

ROOT = Path(__file__).resolve().parents[2]

CHILD = r'''
import json, os, threading
from bhm_nodes.ros.common import raise_niceness

start = os.getpriority(os.PRIO_PROCESS, 0)
ready, done = threading.Event(), threading.Event()
tids = []
def wait():
    tids.append(threading.get_native_id())
    ready.set()
    done.wait()
worker = threading.Thread(target=wait)
worker.start()
ready.wait()
first = raise_niceness(start + 5)
second = raise_niceness(start + 2)    # lower than now: left as it is
late = []
later = threading.Thread(target=lambda: late.append(os.getpriority(os.PRIO_PROCESS, 0)))
later.start(); later.join()
both = {str(t): os.getpriority(os.PRIO_PROCESS, t) for t in (threading.get_native_id(), tids[0])}
done.set(); worker.join()
print(json.dumps({'start': start, 'first': first, 'second': second, 'threads': both,
                  'late': late[0]}))
'''


def test_every_thread_is_raised_and_never_lowered() -> None:
    start = os.getpriority(os.PRIO_PROCESS, 0)
    if start + 5 > 19:
        pytest.skip(f'this test runs at niceness {start}: no room to raise it by 5')
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    out = subprocess.run([sys.executable, '-c', CHILD], env=env, capture_output=True, text=True,
                         check=True, timeout=60)
    result = json.loads(out.stdout)
    assert result['first'] == [start + 5, '']
    assert result['second'] == [start + 5, '']
    assert set(result['threads'].values()) == {start + 5}   # the main thread and the worker
    assert result['late'] == start + 5                       # a thread made afterwards inherits


@pytest.mark.parametrize('nice', [-1, 20])
def test_a_niceness_out_of_range_is_a_config_error(nice: int) -> None:
    with pytest.raises(ConfigError, match='niceness must be within 0..19'):
        raise_niceness(nice)
