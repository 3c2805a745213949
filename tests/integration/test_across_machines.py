"""The ground station is another computer: SOC estimates crossing a network link over DDS.

Two (or three) Linux network namespaces stand for the aircraft, the ground station (and a router),
joined by veth pairs: each has its own interfaces, addresses and ports, so the only way between
them is the link, as between two machines. The aircraft runs `sensor_replay` and `estimator` (the
installed console scripts); the ground station runs tests/integration/soc_client.py. Shown here:

- on one link (one subnet), the defaults work: same ROS_DOMAIN_ID on both, discovery range SUBNET
  (the default): Fast DDS' multicast discovery (SPDP to 239.255.0.1) crosses the link, even with
  no default route and no multicast route in either namespace, and the data follows over UDP;
- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps everything on the aircraft (a local client gets the
  estimates, the ground station nothing);
- across a router, multicast does not pass and nothing is discovered; ROS_STATIC_PEERS naming the
  other side's address, on both sides, makes discovery (and the data) cross by unicast.

Needs root and iproute2 (`ip netns`); skipped otherwise, unless BHM_REQUIRE_NETNS=1 (set it in
CI) turns the skip into a failure.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

from bhm_nodes.config.share import sample_bag

from . import conftest
from .conftest import BIN

CLIENT = Path(__file__).with_name('soc_client.py')
WANTED = 800            # estimates the ground station must receive (of 7180 in the sample bag)
REPLAY_RATE = 20.0      # the 718 s sample flight in 36 s: 200 estimates/s
NEGATIVE_WAIT_S = 3.0   # how much longer a client that must get nothing keeps listening
DISCOVERY_VARIABLES = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS')


def ip(*args: str) -> None:
    """Run `ip ARGS`; raise with its message if it fails."""
    result = subprocess.run(['ip', *args], capture_output=True, text=True)
    if result.returncode != 0:
        msg = f'ip {" ".join(args)} failed: {result.stderr.strip()}'
        raise RuntimeError(msg)


class Network:
    """Network namespaces and veth links made for one test; `close` deletes them all."""

    def __init__(self) -> None:
        self.namespaces: list[str] = []
        self._links = 0

    def namespace(self, role: str) -> str:
        """A new namespace with its loopback up (DDS uses it within a machine)."""
        name = f'bhm{os.getpid()}{role}'
        # One left by a killed run of a process with the same pid would make `add` fail.
        subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
        ip('netns', 'add', name)
        self.namespaces.append(name)
        ip('-n', name, 'link', 'set', 'lo', 'up')
        return name

    def link(self, ns_a: str, addr_a: str, ns_b: str, addr_b: str) -> tuple[str, str]:
        """A veth pair between two namespaces, addressed (CIDR) and up; the interface names."""
        self._links += 1
        dev_a, dev_b = f'bv{os.getpid()}a{self._links}', f'bv{os.getpid()}b{self._links}'
        ip('link', 'add', dev_a, 'type', 'veth', 'peer', 'name', dev_b)
        try:
            ip('link', 'set', dev_a, 'netns', ns_a)
            ip('link', 'set', dev_b, 'netns', ns_b)
        except RuntimeError:
            # An end still in this namespace: deleting one end deletes the pair.
            for dev in (dev_a, dev_b):
                subprocess.run(['ip', 'link', 'del', dev], capture_output=True)
            raise
        # Inside the namespaces now, the pair goes away with them.
        for ns, dev, addr in ((ns_a, dev_a, addr_a), (ns_b, dev_b, addr_b)):
            ip('-n', ns, 'addr', 'add', addr, 'dev', dev)
            ip('-n', ns, 'link', 'set', dev, 'up')
        return dev_a, dev_b

    def rx_bytes(self, ns: str, dev: str) -> int:
        """Bytes received so far by an interface of a namespace."""
        out = subprocess.run(['ip', '-n', ns, '-s', '-j', 'link', 'show', 'dev', dev],
                             check=True, capture_output=True, text=True).stdout
        return int(json.loads(out)[0]['stats64']['rx']['bytes'])

    def close(self) -> None:
        for name in reversed(self.namespaces):
            subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
        self.namespaces.clear()


def skip_or_fail(reason: str) -> None:
    if os.environ.get('BHM_REQUIRE_NETNS') == '1':
        pytest.fail(f'{reason} (and BHM_REQUIRE_NETNS=1)')
    pytest.skip(reason)


@pytest.fixture
def network() -> Iterator[Network]:
    if os.geteuid() != 0:
        skip_or_fail('network namespaces need root (CI runs this as root)')
    if shutil.which('ip') is None:
        skip_or_fail('iproute2 (`ip`) is not installed')
    net = Network()
    try:
        net.namespace('probe')
    except RuntimeError as err:
        net.close()
        skip_or_fail(f'network namespaces unavailable: {err}')
    net.close()
    try:
        yield net
    finally:
        net.close()


class Hosts:
    """Processes started inside namespaces; whatever is left is stopped at the end."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen[str]] = {}
        # A private copy: a concurrent `make setup` reinstalls the venv's share/bhm_nodes.
        self.bag = shutil.copytree(sample_bag(), tmp_path / 'sample_flight')

    def run(self, name: str, ns: str, cmd: list[str], env: dict[str, str]) -> None:
        log = (self.tmp_path / f'{name}.log').open('w')
        # `ip netns exec` execs the command itself: the pid is the process's, signals reach it.
        self.procs[name] = subprocess.Popen(['ip', 'netns', 'exec', ns, *cmd], env=env,
                                            stdout=log, stderr=subprocess.STDOUT, text=True)
        log.close()

    def aircraft(self, tag: str, ns: str, env: dict[str, str]) -> None:
        """The aircraft's graph in /b1, as in test_graph.py: estimator, then the replay."""
        ros = ['--ros-args', '-r', '__ns:=/b1']
        self.run(f'estimator_{tag}', ns,
                 [str(BIN / 'estimator'), *ros, '-p', 'estimator:=ekf'], env)
        self.run(f'replay_{tag}', ns,
                 [str(BIN / 'sensor_replay'), *ros, '-p', f'file:={self.bag}',
                  '-p', f'rate:={REPLAY_RATE}', '-p', 'wait_for_subscribers:=1',
                  '-p', 'start_delay_s:=1.0'], env)

    def client(self, tag: str, ns: str, env: dict[str, str], *, timeout_s: float) -> Path:
        """A soc_client.py in a namespace; the JSON-lines file it writes."""
        output = self.tmp_path / f'client_{tag}.jsonl'
        self.run(f'client_{tag}', ns,
                 [sys.executable, str(CLIENT), '--topic', '/b1/bhm/soc', '--output', str(output),
                  '--count', str(WANTED), '--timeout-s', str(timeout_s)], env)
        return output

    def wait(self, name: str, timeout_s: float) -> int:
        try:
            return self.procs[name].wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f'{name} still running after {timeout_s} s\n{self.logs()}')

    def stop(self, *names: str) -> None:
        """SIGINT to each process, then SIGKILL to those still running 10 s later."""
        procs = [self.procs[name] for name in names]
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def stop_all(self) -> None:
        self.stop(*self.procs)

    def logs(self) -> str:
        return '\n'.join(f'--- {name}\n{(self.tmp_path / f"{name}.log").read_text()[-2000:]}'
                         for name in self.procs)


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    h = Hosts(tmp_path)
    try:
        yield h
    finally:
        h.stop_all()


def new_domain() -> int:
    """A ROS domain id from the integration conftest's scheme (unique within this process)."""
    return 20 + (os.getpid() * 13 + next(conftest._domains)) % 80


def env_for(base: dict[str, str], domain: int, **discovery: str) -> dict[str, str]:
    """`base` on `domain`, with only the given discovery settings (none = the ROS defaults)."""
    env = {k: v for k, v in base.items() if k not in DISCOVERY_VARIABLES}
    env.update(ROS_DOMAIN_ID=str(domain), **discovery)
    return env


def received(path: Path) -> tuple[list[dict[str, Any]], int]:
    """The estimates a client wrote, and the most publishers it ever saw matched."""
    records = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    estimates = [r for r in records if r['event'] == 'soc']
    matched = max((r['count'] for r in records if r['event'] == 'publishers'), default=-1)
    return estimates, matched


def assert_estimates(estimates: list[dict[str, Any]], where: str) -> None:
    assert len(estimates) >= WANTED, f'{where}: {len(estimates)} estimates of {WANTED}'
    stamps = [e['stamp_s'] for e in estimates]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), f'{where}: stamps not increasing'
    assert all(0.0 <= e['soc'] <= 1.0 and e['soc_std'] > 0.0 for e in estimates)
    assert {(e['frame_id'], e['estimator']) for e in estimates} == {('b1', 'ekf')}


def test_one_link_defaults_cross_and_localhost_range_does_not(
        network: Network, hosts: Hosts, ros_env: dict[str, str]) -> None:
    aircraft, ground = network.namespace('air'), network.namespace('gnd')
    _, ground_dev = network.link(aircraft, '10.211.1.1/24', ground, '10.211.1.2/24')
    rx_before = network.rx_bytes(ground, ground_dev)
    subnet = env_for(ros_env, new_domain())                  # nothing set: range SUBNET
    local = env_for(ros_env, new_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    remote_out = hosts.client('remote', ground, subnet, timeout_s=60.0)
    witness_out = hosts.client('local_witness', aircraft, local, timeout_s=60.0)
    blocked_out = hosts.client('localhost_blocked', ground, local, timeout_s=120.0)
    hosts.aircraft('subnet', aircraft, subnet)
    hosts.aircraft('local', aircraft, local)

    assert hosts.wait('client_remote', 90.0) == 0, hosts.logs()
    assert hosts.wait('client_local_witness', 90.0) == 0, hosts.logs()
    time.sleep(NEGATIVE_WAIT_S)
    hosts.stop('client_localhost_blocked')
    rx_bytes = network.rx_bytes(ground, ground_dev) - rx_before

    remote, matched = received(remote_out)
    assert matched == 1, f'ground station matched {matched} publishers\n{hosts.logs()}'
    assert_estimates(remote, 'ground station, defaults')
    # Not by shared memory (same kernel, same /dev/shm): the link carried at least every
    # estimate's serialization (measured: about twice; discovery alone, 60 kB in 25 s).
    payload = sum(e['bytes'] for e in remote)
    assert rx_bytes >= payload, f'{rx_bytes} bytes received on the link, estimates {payload}'
    witness, _ = received(witness_out)
    assert_estimates(witness, 'aircraft, LOCALHOST')
    blocked, matched = received(blocked_out)
    assert (blocked, matched) == ([], 0), 'LOCALHOST range: nothing may reach the ground station'


def test_through_a_router_only_static_peers_are_discovered(
        network: Network, hosts: Hosts, ros_env: dict[str, str]) -> None:
    aircraft, router, ground = (network.namespace(r) for r in ('air', 'rtr', 'gnd'))
    network.link(aircraft, '10.211.1.1/24', router, '10.211.1.254/24')
    network.link(router, '10.211.2.254/24', ground, '10.211.2.2/24')
    ip('netns', 'exec', router, 'sh', '-c', 'echo 1 > /proc/sys/net/ipv4/ip_forward')
    ip('-n', aircraft, 'route', 'add', '10.211.2.0/24', 'via', '10.211.1.254')
    ip('-n', ground, 'route', 'add', '10.211.1.0/24', 'via', '10.211.2.254')
    no_peers_domain, peers_domain = new_domain(), new_domain()
    no_peers_out = hosts.client('no_peers', ground, env_for(ros_env, no_peers_domain),
                                timeout_s=120.0)
    # Each side names the other. From one side only, discovery reaches just the first four
    # participants (processes) of the other host (Fast DDS' initial-peer range; measured by hand:
    # an estimator started after five other aircraft processes was never discovered).
    peers_out = hosts.client('static_peers', ground,
                             env_for(ros_env, peers_domain, ROS_STATIC_PEERS='10.211.1.1'),
                             timeout_s=60.0)
    hosts.aircraft('no_peers', aircraft, env_for(ros_env, no_peers_domain))
    hosts.aircraft('static_peers', aircraft,
                   env_for(ros_env, peers_domain, ROS_STATIC_PEERS='10.211.2.2'))

    assert hosts.wait('client_static_peers', 90.0) == 0, hosts.logs()
    time.sleep(NEGATIVE_WAIT_S)
    hosts.stop('client_no_peers')

    with_peers, matched = received(peers_out)
    assert matched == 1, f'ground station matched {matched} publishers\n{hosts.logs()}'
    assert_estimates(with_peers, 'ground station behind a router, ROS_STATIC_PEERS')
    without, matched = received(no_peers_out)
    assert (without, matched) == ([], 0), 'multicast discovery must not cross the router'
