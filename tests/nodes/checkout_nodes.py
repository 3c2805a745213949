"""Node processes run from this checkout (`python -m bhm_nodes.ros.<module>`, not the installed
console scripts), a probe node in the test process, and MAVLink over plain UDP sockets."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import yaml
from pymavlink.dialects.v20 import common as mavlink2

REPO = Path(__file__).resolve().parents[2]


class Processes:
    """Starts node modules of the checkout with parameters; stops whatever is left."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen[str]] = {}

    def start(self, name: str, module: str, params: dict[str, Any], *, namespace: str = '/b1',
              remap: tuple[str, ...] = ()) -> subprocess.Popen[str]:
        params_file = self.tmp_path / f'{name}.yaml'
        params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        cmd = [sys.executable, '-m', f'bhm_nodes.ros.{module}', '--ros-args',
               '-r', f'__node:={name}', '-r', f'__ns:={namespace}',
               *[a for r in remap for a in ('-r', r)], '--params-file', str(params_file)]
        with (self.tmp_path / f'{name}.log').open('w') as log:
            proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                    text=True)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp_path / f'{name}.log').read_text()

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


def wait_for(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


class MavlinkSocket:
    """A UDP socket on 127.0.0.1 that parses what it receives as MAVLink 2 (an independent
    pymavlink parser: not the bridge's link) and sends packed messages as `system/component`."""

    def __init__(self, system: int = 1, component: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.sender = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self.received: list[Any] = []

    def pump(self, duration_s: float) -> list[Any]:
        """Receive for `duration_s`; the messages that came (also kept in `received`)."""
        new: list[Any] = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            new.extend(m for m in self.parser.parse_buffer(data) or []
                       if m.get_type() != 'BAD_DATA')
        self.received.extend(new)
        return new

    def wait_for(self, condition: Callable[[Any], bool], timeout_s: float) -> Any:
        """The first message (from now on) for which `condition` holds, else AssertionError."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.pump(0.1):
                if condition(msg):
                    return msg
        raise AssertionError(f'no such MAVLink message within {timeout_s} s')

    def send(self, message: Any, port: int) -> None:
        self.send_bytes(message.pack(self.sender), port)

    def send_bytes(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, ('127.0.0.1', port))

    def close(self) -> None:
        self.sock.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])
