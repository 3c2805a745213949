"""Real node processes on a private ROS domain, and a probe subscriber in the test process.

Every test gets its own ROS_DOMAIN_ID, ROS_HOME and localhost-only discovery, so parallel runs
and other graphs on the machine never meet. Node processes are the installed console scripts.
"""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest
import rclpy
import yaml
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

BIN = Path(sys.executable).parent
_domains = itertools.count()


@pytest.fixture
def ros_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of a private ROS graph (also applied to this process, for the probe)."""
    domain = 20 + (os.getpid() * 13 + next(_domains)) % 80
    values = {'ROS_DOMAIN_ID': str(domain), 'ROS_HOME': str(tmp_path / 'ros_home'),
              'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1',
              'RCUTILS_COLORIZED_OUTPUT': '0'}
    for key, value in values.items():
        monkeypatch.setenv(key, value)
    return dict(os.environ)


class Graph:
    """Starts node processes with parameters; stops whatever is left at the end."""

    def __init__(self, env: dict[str, str], tmp_path: Path) -> None:
        self.env = env
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, executable: str, params: dict[str, Any] | None = None,
              namespace: str = '/b1') -> subprocess.Popen[str]:
        params_file = self.tmp_path / f'{name}.yaml'
        params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params or {}}}))
        log = self.tmp_path / f'{name}.log'
        cmd = [str(BIN / executable), '--ros-args', '-r', f'__node:={name}',
               '-r', f'__ns:={namespace}', '--params-file', str(params_file)]
        handle = log.open('w')
        proc = subprocess.Popen(cmd, env=self.env, stdout=handle, stderr=subprocess.STDOUT,
                                text=True)
        handle.close()
        self.procs[name], self.logs[name] = proc, log
        return proc

    def log(self, name: str) -> str:
        return self.logs[name].read_text()

    def wait(self, name: str, timeout_s: float) -> int:
        return self.procs[name].wait(timeout=timeout_s)

    def stop_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def graph(ros_env: dict[str, str], tmp_path: Path) -> Iterator[Graph]:
    g = Graph(ros_env, tmp_path)
    yield g
    g.stop_all()


class Probe:
    """A subscriber node in the test process that keeps every message it receives."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = {}
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context is shutting down
                return

    def subscribe(self, topic: str, msg_type: Any, *, reliable: bool = True,
                  latched: bool = False) -> None:
        """Keep every message on `topic`. `latched` (transient local) for the nodes' outputs
        (OUTPUT_QOS): what a writer published before it matched this reader still comes, from
        the writer's history. Not for volatile writers (/diagnostics, the replay's topics),
        which a transient-local reader cannot match."""
        qos = QoSProfile(depth=5000,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.messages[topic] = []

        def keep(msg: Any) -> None:
            with self.lock:
                self.messages[topic].append(msg)
        self.node.create_subscription(msg_type, topic, keep, qos)

    def wait_for_publishers(self, topics: dict[str, int], timeout_s: float = 20.0) -> None:
        """Block until each topic has the given number of publishers matched (discovery done)."""
        ok = self.wait_for(lambda: all(self.node.count_publishers(t) >= n
                                       for t, n in topics.items()), timeout_s)
        if not ok:
            have = {t: self.node.count_publishers(t) for t in topics}
            msg = f'publishers not discovered within {timeout_s} s: wanted {topics}, have {have}'
            raise TimeoutError(msg)

    def get(self, topic: str) -> list[Any]:
        with self.lock:
            return list(self.messages[topic])

    def statuses(self, name: str) -> list[Any]:
        """The DiagnosticStatus entries named `name` received on /diagnostics so far."""
        return [s for a in self.get('/diagnostics') for s in a.status if s.name == name]

    def values(self, name: str) -> list[dict[str, str]]:
        """The key-values of each status named `name` received so far, oldest first."""
        return [{kv.key: kv.value for kv in s.values} for s in self.statuses(name)]

    def last_values(self, name: str) -> dict[str, str]:
        """The key-values of the latest status named `name` ({} before the first)."""
        return (self.values(name) or [{}])[-1]

    def estimator_counts(self, battery: str) -> str:
        """'used N, skipped M' from battery `battery`'s last estimator diagnostics (for
        failure messages)."""
        last = self.last_values(f'bhm/{battery}/estimator')
        return f"used {last.get('samples_used')}, skipped {last.get('samples_skipped')}"

    def wait_for(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.05)
        return condition()

    def publish_until(self, publish: Callable[[], None], answered: Callable[[], bool], *,
                      tries: int = 40, wait_s: float = 0.5) -> None:
        """Call `publish` until `answered()` holds, waiting `wait_s` after each call.

        For a best-effort subscription, which resends nothing: the writer in this process can
        match a node's reader before that reader has matched it, so the first samples after
        `wait_for_publishers` can be lost to discovery (the first was lost in about half the
        runs here; answers otherwise come within 50 ms). A resend of the same stamp is skipped
        as a duplicate by the estimator, so it adds nothing. The answer's topic should be
        subscribed `latched`: the node's writer may match this probe after the answer went.
        """
        for _ in range(tries):
            publish()
            if self.wait_for(answered, wait_s):
                return
        raise AssertionError(f'no answer to {tries} publishes in {tries * wait_s:.0f} s')

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=2.0)


@pytest.fixture
def probe(ros_env: dict[str, str]) -> Iterator[Probe]:
    p = Probe()
    yield p
    p.close()
