"""Latency and load of the estimator through DDS (`make bench`): several batteries at a high rate.

Run as `PYTHONPATH=. .venv/bin/python bench/latency.py [--seconds 20] [--rate-hz 400]
[--batteries 4] [--estimator ekf]`. On a private ROS_DOMAIN_ID and ROS_HOME (localhost-only
discovery) it starts one installed `estimator` process per battery (namespaces /b1, /b2, ...,
the default battery, `initial_soc` 0.9), a driver process (this file with `--driver`) that
publishes `sensor_msgs/BatteryState` on `/bN/battery/state` best effort (as MAVROS does) at the
given rate per battery, and a receiver subscribed to `/bN/bhm/soc` (reliable): by default the C
program bench/rcl_floor/receiver.c (`make bench` builds it), with `--receiver python` an rclpy
node in this process, which costs about as much CPU per message as an estimator (a whole core
at 4 x 400 Hz, which a 2-core machine cannot spare without slowing what is measured).

The driver stamps each message with the system clock just before publishing it. The batteries
are staggered evenly within the period, as independent drivers would be. The voltage and
current come from the default pack's own model (a 10-20 A discharge, ROS sign: negative) with
20 mV of noise, so the filter sees plausible data and stays consistent.

The receiver takes each SocEstimate serialized with its MessageInfo and reads only the header
stamp from the CDR bytes. Latencies:

- `latency_*`: DDS `source_timestamp` of the SocEstimate (set by the estimator's writer when
  it publishes) minus its `header.stamp` (the stamp of the BatteryState it answers): the
  driver's publish, the transport, the estimator's executor and callback, up to its publish.
- `receive_delay_*`: DDS `received_timestamp` in the receiver minus the stamp (adds the
  transport of the estimate and the reliable writer's delivery); `callback_delay_p99_ms` up to
  the receiver's callback.

No other figure's name contains `latency_p99_ms:` or `cpu_per_battery_pct:`, so a search for
either finds the estimators' figure only (the floor's figures end in `_rcl_floor`).

After `--warmup` seconds (discarded), samples stamped within the next `--seconds` count.
`--repeats N` runs it N times and prints the median of each figure (the runs of the key ones
too, `<name>_runs`): this machine is a VM whose host sometimes takes its cores for seconds (the
driver itself then publishes late, `driver_late_p99_ms`), so one run can be an outlier.
`estimates_per_sample` is estimates received with a stamp in that window over samples
published in it. `cpu_per_battery_pct` is the CPU (utime + stime of /proc/<pid>/stat, all
threads) of each estimator process over the window, in % of one core: the mean over the
batteries (`cpu_per_battery_max_pct` the largest). The machine may be shared: the load average
at the start is printed with the figures.

`cpu_us_per_estimate` is their CPU time over the estimates received: when the estimators
cannot keep up (queues full, latency = the 1000-deep input queue), their CPU share is whatever
the machine gives them and this is the figure that compares runs. `--callback` times only the
estimator's callback, in-process (no DDS input), and `--node-command` runs another command
instead of the installed `estimator` (to compare variants).

`--prognosers` also starts each battery's prognoser (default parameters: predictions every 10 s
of stamps) and prints `prognoser_cpu_pct_per_battery` and `graph_cpu_pct_per_battery`
(estimator plus prognoser); `--prognoser-nice N` sets their `nice` parameter (0 to measure them
at the estimators' priority). `--profile DIR` runs the estimators under cProfile (`DIR/bN.prof`, written when they stop);
cProfile slows them, so latencies of such a run mean nothing.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
TARGET_P99_MS = 2.0
TARGET_CPU_PCT = 10.0
MIN_PER_SAMPLE = 0.999   # estimates received per sample published
_CLK_TCK = os.sysconf('SC_CLK_TCK')


# --- the driver (a separate process) -------------------------------------------------------

def _profiles(n_batteries: int, rate_hz: float, n_samples: int) -> list[tuple[Any, Any]]:
    """Voltage and current (ROS sign) of each battery, one value per sample, from the model."""
    from bhm_nodes.core.battery import load_battery
    from bhm_nodes.models import simulate
    from bhm_nodes.config.share import packaged_battery_file

    battery = load_battery(packaged_battery_file())
    model = battery.model
    rng = np.random.default_rng(6)
    t = np.arange(n_samples) / rate_hz
    out = []
    for k in range(n_batteries):
        # A discharge between 10 and 20 A, each battery on its own phase.
        current = 15.0 + 5.0 * np.sin(2.0 * math.pi * t / 7.0 + k)
        sim = simulate(model, model.initial_state(0.9), 1.0 / rate_hz, current_a=current)
        voltage = sim.voltage_v + rng.normal(0.0, 0.02, n_samples)
        out.append((voltage, -current))
    return out


def run_driver(args: argparse.Namespace) -> int:
    """Publish BatteryState on /bN/battery/state, print `start <ns>`, then `done <json>`."""
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import BatteryState

    n, rate = args.batteries, args.rate_hz
    duration_s = args.warmup + args.seconds
    n_samples = int(math.ceil(duration_s * rate))
    profiles = _profiles(n, rate, n_samples)
    rclpy.init()
    node = rclpy.create_node('latency_driver')
    pubs, msgs = [], []
    for k in range(n):
        pubs.append(node.create_publisher(BatteryState, f'/b{k + 1}/battery/state',
                                          qos_profile_sensor_data))
        msg = BatteryState()
        msg.header.frame_id = f'b{k + 1}'
        msg.temperature = 25.0
        msg.charge = msg.capacity = msg.design_capacity = msg.percentage = math.nan
        msg.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        msg.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        msg.present = True
        msgs.append(msg)
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > deadline:
            print('error: estimators not discovered by the driver within 30 s', flush=True)
            return 1
        time.sleep(0.05)
    time.sleep(0.5)
    period_ns = int(round(1e9 / rate))
    t0 = time.time_ns() + 100_000_000
    window = (t0 + int(args.warmup * 1e9), t0 + int(duration_s * 1e9))
    print(f'start {t0} {window[0]} {window[1]}', flush=True)
    counts = [0] * n
    late_ns = []
    for j in range(n_samples):
        for k in range(n):
            due = t0 + j * period_ns + (k * period_ns) // n
            wait = due - time.time_ns()
            if wait > 0:
                time.sleep(wait * 1e-9)
            msg = msgs[k]
            msg.voltage = float(profiles[k][0][j])
            msg.current = float(profiles[k][1][j])
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
            pubs[k].publish(msg)
            if window[0] <= now < window[1]:
                counts[k] += 1
                late_ns.append(now - due)
    late = np.asarray(late_ns, dtype=float) * 1e-6
    print('done ' + json.dumps({
        'counts': counts, 'late_p50_ms': float(np.percentile(late, 50)) if late.size else 0.0,
        'late_p99_ms': float(np.percentile(late, 99)) if late.size else 0.0}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# --- the callback alone (in this process) ----------------------------------------------------

def run_callback(args: argparse.Namespace) -> int:
    """CPU time of the estimator's `battery/state` callback alone, called directly in-process."""
    import rclpy
    from sensor_msgs.msg import BatteryState

    from bhm_nodes.ros.estimator_node import EstimatorNode

    tmp = Path(tempfile.mkdtemp(prefix='bhm-latency-'))
    os.environ.update({'ROS_DOMAIN_ID': str(150 + os.getpid() % 80),
                       'ROS_HOME': str(tmp / 'ros_home'),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    n_samples = int(args.seconds * args.rate_hz)
    voltage, current = _profiles(1, args.rate_hz, n_samples)[0]
    msgs = []
    t0 = time.time_ns()
    for j in range(n_samples):
        msg = BatteryState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
            t0 + int(j * 1e9 / args.rate_hz), 1_000_000_000)
        msg.header.frame_id = 'b1'
        msg.voltage, msg.current, msg.temperature = float(voltage[j]), float(current[j]), 25.0
        msgs.append(msg)
    rclpy.init(args=['latency', '--ros-args', '-r', '__ns:=/b1', '-p',
                     f'estimator:={args.estimator}', '-p', 'initial_soc:=0.9', '-p',
                     f'sample_path:={args.sample_path}'])
    node = EstimatorNode()
    # rcl: the Python part of the C loop's sample (on_sample, no messages); rclpy: the whole
    # rclpy callback (messages in and out, publish included).
    numbers = [(m.header.stamp.sec, m.header.stamp.nanosec, m.voltage, m.current,
                m.temperature, 0, math.nan) for m in msgs]
    try:
        best = math.inf
        for _ in range(3):
            node.tracker = type(node.tracker)(node.battery, node.tracker.config)
            start = time.process_time()
            if args.sample_path == 'rcl':
                for values in numbers:
                    node.on_sample(*values)
            else:
                for msg in msgs:
                    node.on_battery_state(msg)
            best = min(best, (time.process_time() - start) / n_samples)
        print(f'sample_path: {args.sample_path}')
        print(f'callback_us_per_sample: {best * 1e6:.1f}')
        print(f'callback_cpu_pct_at_rate: {best * args.rate_hz * 100:.1f}')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


# --- the receiver (in this process) ---------------------------------------------------------

class Receiver:
    """Subscribes /bN/bhm/soc raw with MessageInfo; keeps (stamp, source, received, callback)."""

    def __init__(self, n_batteries: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from bhm_msgs.msg import SocEstimate

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('latency_receiver', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.topics = [f'/b{k + 1}/bhm/soc' for k in range(n_batteries)]
        self.rows: list[list[tuple[int, int, int, int]]] = [[] for _ in self.topics]
        self.odd = 0   # messages whose CDR header could not be read
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        for k, topic in enumerate(self.topics):
            self.node.create_subscription(SocEstimate, topic, self._callback(self.rows[k]), qos,
                                          raw=True)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _callback(self, rows: list[tuple[int, int, int, int]]) -> Any:
        unpack = struct.Struct('<iI').unpack_from

        def keep(data: bytes, info: dict[str, int]) -> None:
            # Two arguments: rclpy passes the MessageInfo too. CDR: 4 bytes of encapsulation
            # (little endian for 0x0001), then Header.stamp (int32 sec, uint32 nanosec).
            now = time.time_ns()
            if len(data) < 12 or data[1] != 1:
                self.odd += 1
                return
            sec, nanosec = unpack(data, 4)
            rows.append((sec * 1_000_000_000 + nanosec, info['source_timestamp'],
                         info['received_timestamp'], now))
        return keep

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context is shutting down
                return

    def wait_for_publishers(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(self.node.count_publishers(t) >= 1 for t in self.topics):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=2.0)


class CReceiver:
    """The receiver as a C program (bench/rcl_floor/receiver.c): the same rows, a fraction of
    the CPU (the Python receiver takes about a core at 4 x 400 Hz, which a 2-core machine does
    not have to spare)."""

    def __init__(self, n_batteries: int, command: Path, tmp: Path, env: dict[str, str]) -> None:
        self.topics = [f'/b{k + 1}/bhm/soc' for k in range(n_batteries)]
        self.n = n_batteries
        self.out = tmp / 'receiver.tsv'
        self.odd = 0
        self.rows: list[list[tuple[int, int, int, int]]] = [[] for _ in self.topics]
        self.proc = subprocess.Popen([str(command), str(self.out), *self.topics], env=env,
                                     stdout=subprocess.PIPE, text=True)
        self.pid = self.proc.pid

    def wait_for_publishers(self, timeout_s: float) -> bool:
        assert self.proc.stdout is not None
        ready: list[str] = []
        reader = threading.Thread(target=lambda: ready.append(self.proc.stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(timeout_s)
        return bool(ready) and ready[0].strip() == 'matched'

    def collect(self) -> None:
        """Stop the receiver and read its rows."""
        self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=30)
        if self.proc.returncode != 0 or not self.out.exists():
            msg = f'the C receiver failed (exit {self.proc.returncode}): {out!r}'
            raise RuntimeError(msg)
        self.odd = int(out.split()[-1])
        table = np.loadtxt(self.out, dtype=np.int64, ndmin=2)
        for k in range(self.n):
            self.rows[k] = [tuple(r) for r in table[table[:, 0] == k, 1:].tolist()]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


# --- the orchestrator -----------------------------------------------------------------------

def cpu_ticks(pid: int) -> int:
    """utime + stime of a process (all its threads), in clock ticks."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return int(fields[11]) + int(fields[12])   # fields 14 and 15 of proc(5)


def _sleep_until_ns(t_ns: int) -> None:
    wait = (t_ns - time.time_ns()) * 1e-9
    if wait > 0:
        time.sleep(wait)


def _stop(procs: list[subprocess.Popen[Any]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _read_line(stream: TextIO, prefix: str, proc: subprocess.Popen[str]) -> str:
    for line in stream:
        if line.startswith(prefix + ' '):
            return line[len(prefix) + 1:].strip()
        if line.startswith('error'):
            break
    msg = f'driver exited (code {proc.poll()}) before {prefix!r}'
    raise RuntimeError(msg)


def _ms(values: Any, q: float) -> float:
    return float(np.percentile(values, q)) * 1e-6


def _named(line: str, suffix: str) -> str:
    """`name: value` as `<name><suffix>: value`."""
    name, _, value = line.partition(': ')
    return f'{name}{suffix}: {value}'


def run_bench(args: argparse.Namespace, figures: dict[str, str] | None = None,
              suffix: str = '', quiet: bool = False) -> int:
    """Run the bench and print its figures (unless `quiet`), each name followed by `suffix`,
    and keep them (name: value text) in `figures` if given; 0 if it ran."""

    def emit(line: str, file: TextIO | None = None) -> None:
        if file is not None:   # an error
            print(_named(line, suffix), file=file)
            return
        name, _, value = line.partition(': ')
        if figures is not None:
            figures[name] = value
        if not quiet:
            print(f'{name}{suffix}: {value}')
    tmp = Path(tempfile.mkdtemp(prefix='bhm-latency-'))
    domain = 150 + os.getpid() % 80
    os.environ.update({'ROS_DOMAIN_ID': str(domain), 'ROS_HOME': str(tmp / 'ros_home'),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1',
                       'RCUTILS_COLORIZED_OUTPUT': '0'})
    # The installed executables and package, not a source tree on PYTHONPATH.
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    params = tmp / 'estimator.yaml'
    params.write_text(json.dumps({'/**': {'ros__parameters': {
        'estimator': args.estimator, 'initial_soc': 0.9,
        'executor': args.executor, 'sample_path': args.sample_path}}}))   # JSON is YAML
    procs: list[subprocess.Popen[Any]] = []
    receiver: Receiver | CReceiver | None = None
    ok = False
    try:
        if args.receiver == 'c':
            command = REPO / 'build' / 'rcl_floor' / 'receiver.sh'
            if not command.exists():
                emit(f'error: {command} not built: run `make bench`, or use --receiver python',
                      file=sys.stderr)
                return 1
            receiver = CReceiver(args.batteries, command, tmp, env)
        else:
            receiver = Receiver(args.batteries)
        estimators = []
        for k in range(args.batteries):
            cmd = (args.node_command.split() if args.node_command else [str(BIN / 'estimator')])
            cmd += ['--ros-args', '-r', f'__ns:=/b{k + 1}',
                   '--params-file', str(params)]
            if args.profile:
                Path(args.profile).mkdir(parents=True, exist_ok=True)
                out = Path(args.profile).resolve() / f'b{k + 1}.prof'
                cmd = [sys.executable, '-m', 'cProfile', '-o', str(out)] + cmd
            with (tmp / f'estimator_b{k + 1}.log').open('w') as log:
                proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
            procs.append(proc)
            estimators.append(proc)
        # The rest of each battery's graph: its prognoser on bhm/soc (a second reliable reader
        # of the estimates, and the prognoser's own intake and predictions).
        prognosers = []
        for k in range(args.batteries if args.prognosers else 0):
            cmd = [str(BIN / 'prognoser'), '--ros-args', '-r', f'__ns:=/b{k + 1}']
            if args.prognoser_nice is not None:
                cmd += ['-p', f'nice:={args.prognoser_nice}']
            with (tmp / f'prognoser_b{k + 1}.log').open('w') as log:
                proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
            procs.append(proc)
            prognosers.append(proc)
        if not receiver.wait_for_publishers(30.0):
            dead = [f'b{k + 1}' for k, p in enumerate(estimators) if p.poll() is not None]
            emit(f'error: estimators not discovered within 30 s (exited: {dead}); logs in {tmp}',
                  file=sys.stderr)
            return 1
        load_avg = Path('/proc/loadavg').read_text().split()[:3]
        driver = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), '--driver',
             '--batteries', str(args.batteries), '--rate-hz', str(args.rate_hz),
             '--seconds', str(args.seconds), '--warmup', str(args.warmup)],
            env=env, stdout=subprocess.PIPE, text=True)
        procs.append(driver)
        assert driver.stdout is not None
        t0, w0, w1 = (int(v) for v in _read_line(driver.stdout, 'start', driver).split())
        _sleep_until_ns(w0)
        receiver_pid = receiver.pid if isinstance(receiver, CReceiver) else os.getpid()
        watched = {'estimators': [p.pid for p in estimators], 'driver': [driver.pid],
                   'receiver': [receiver_pid], 'prognosers': [p.pid for p in prognosers]}
        start = {pid: cpu_ticks(pid) for pids in watched.values() for pid in pids}
        m0 = time.monotonic()
        _sleep_until_ns(w1)
        end = {pid: cpu_ticks(pid) for pids in watched.values() for pid in pids}
        wall_s = time.monotonic() - m0
        done = json.loads(_read_line(driver.stdout, 'done', driver))
        time.sleep(1.0)   # estimates still in flight
        pct = {pid: 100.0 * (end[pid] - start[pid]) / _CLK_TCK / wall_s for pid in start}
        if isinstance(receiver, CReceiver):
            receiver.collect()

        rows = [np.asarray(r, dtype=np.int64).reshape(-1, 4) for r in receiver.rows]
        rows = [r[(r[:, 0] >= w0) & (r[:, 0] < w1)] for r in rows]
        allrows = np.concatenate(rows)
        samples = int(sum(done['counts']))
        if allrows.shape[0] == 0:
            print(f'error: no estimates received in the window; logs in {tmp}', file=sys.stderr)
            return 1
        lat = allrows[:, 1] - allrows[:, 0]
        recv = allrows[:, 2] - allrows[:, 0]
        cb = allrows[:, 3] - allrows[:, 0]
        cpu = [pct[p] for p in watched['estimators']]
        emit(f'batteries: {args.batteries}')
        emit(f'rate_hz: {args.rate_hz:g}')
        emit(f'estimator: {args.estimator}')
        emit(f'sample_path: {args.sample_path}')
        emit(f'executor: {args.executor}')
        emit(f'seconds: {args.seconds:g}')
        emit(f'load_average_at_start: {" ".join(load_avg)}')
        emit(f'samples: {samples}')
        emit(f'estimates: {allrows.shape[0]}')
        per_sample = allrows.shape[0] / max(samples, 1)
        emit(f'estimates_per_sample: {per_sample:.4f}')
        emit(f'latency_p50_ms: {_ms(lat, 50):.3f}')
        emit(f'latency_p99_ms: {_ms(lat, 99):.3f}')
        emit(f'latency_max_ms: {lat.max() * 1e-6:.3f}')
        emit(f'receive_delay_p50_ms: {_ms(recv, 50):.3f}')
        emit(f'receive_delay_p99_ms: {_ms(recv, 99):.3f}')
        emit(f'receive_delay_max_ms: {recv.max() * 1e-6:.3f}')
        emit(f'callback_delay_p99_ms: {_ms(cb, 99):.3f}')
        emit('latency_p99_ms_per_battery: '
              + ' '.join(f'{_ms(r[:, 1] - r[:, 0], 99):.3f}' if len(r) else 'nan'
                         for r in rows))
        emit(f'cpu_per_battery_pct: {np.mean(cpu):.1f}')
        emit(f'cpu_per_battery_max_pct: {np.max(cpu):.1f}')
        # When the estimators cannot keep up, their CPU share is whatever the machine gives
        # them; the CPU per estimate they produced is then the figure that compares runs.
        ticks = sum(end[p] - start[p] for p in watched['estimators'])
        emit(f'cpu_us_per_estimate: {ticks / _CLK_TCK / allrows.shape[0] * 1e6:.0f}')
        if prognosers:
            prog = [pct[p.pid] for p in prognosers]
            emit(f'prognoser_cpu_pct_per_battery: {np.mean(prog):.1f}')
            emit(f'graph_cpu_pct_per_battery: {np.mean(cpu) + np.mean(prog):.1f}')
        emit(f'driver_cpu_pct: {pct[driver.pid]:.1f}')
        emit(f'receiver: {args.receiver}')
        emit(f'receiver_cpu_pct: {pct[receiver_pid]:.1f}')
        emit(f'driver_late_p99_ms: {done["late_p99_ms"]:.3f}')
        emit(_targets_line(_ms(lat, 99), float(np.mean(cpu)), per_sample))
        ok = True
        return 0
    finally:
        _stop(procs)
        if receiver is not None:
            receiver.close()
        if ok:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            print(f'logs kept in {tmp}', file=sys.stderr)


def _targets_line(p99_ms: float, cpu_pct: float, per_sample: float) -> str:
    """Whether the targets are met; an estimate lost would have no latency in the percentiles,
    so more than one in a thousand lost fails them too."""
    met = p99_ms <= TARGET_P99_MS and cpu_pct <= TARGET_CPU_PCT and per_sample >= MIN_PER_SAMPLE
    return (f'targets_met: {"yes" if met else "no"} '
            f'(p99 <= {TARGET_P99_MS:g} ms, <= {TARGET_CPU_PCT:g} % of a core per battery, '
            f'estimates_per_sample >= {MIN_PER_SAMPLE:g})')


# Figures printed with the values of every run as well (`<name>_runs`) when repeated.
KEY_FIGURES = ('latency_p50_ms', 'latency_p99_ms', 'cpu_per_battery_pct')


def _numbers(text: str) -> list[float] | None:
    try:
        return [float(v) for v in text.split()]
    except ValueError:
        return None


def print_medians(runs: list[dict[str, str]], suffix: str = '') -> dict[str, float]:
    """Print the figures of repeated runs: each number the median of the runs (a line of
    numbers position by position), text as the first run has it; return the single numbers."""
    out: dict[str, float] = {}
    print(f'repeats{suffix}: {len(runs)}')
    for name, first in runs[0].items():
        if name == 'targets_met':
            continue
        values = [_numbers(r.get(name, '')) for r in runs]
        if name == 'load_average_at_start' or any(v is None or not v for v in values) \
                or len({len(v) for v in values if v is not None}) != 1:
            print(f'{name}{suffix}: {first}')
            continue
        medians = np.median(np.array(values, dtype=float), axis=0)
        # As many decimals as the runs print (a median of two may need one more: rounded).
        decimals = [len(t.partition('.')[2]) for t in first.split()]
        text = ' '.join(f'{m:.{d}f}' for m, d in zip(medians, decimals))
        print(f'{name}{suffix}: {text}')
        if len(medians) == 1:
            out[name] = float(medians[0])
        if name in KEY_FIGURES:
            print(f'{name}_runs{suffix}: ' + ' '.join(r[name] for r in runs))
    print(_named(_targets_line(out['latency_p99_ms'], out['cpu_per_battery_pct'],
                               out['estimates_per_sample']), suffix))
    return out


def run_repeated(args: argparse.Namespace) -> int:
    """The bench `--repeats` times, then the median of each figure."""
    if args.repeats <= 1:
        return run_bench(args)
    runs = []
    for _ in range(args.repeats):
        figures: dict[str, str] = {}
        if run_bench(args, figures, quiet=True):
            return 1
        runs.append(figures)
    print_medians(runs)
    return 0


def run_with_floor(args: argparse.Namespace) -> int:
    """The bench with bench/rcl_floor/echo.c in place of the estimator, then as asked, in turns
    `--repeats` times, and the ratio of their CPU: this machine's speed drifts by tens of
    percent within an hour, the ratio of runs side by side much less."""
    floor_command = REPO / 'build' / 'rcl_floor' / 'run.sh'
    if not floor_command.exists():
        print(f'error: {floor_command} not built: run `make bench`', file=sys.stderr)
        return 1
    floor_args = argparse.Namespace(**{**vars(args), 'node_command': str(floor_command)})
    repeated = args.repeats > 1
    floors: list[dict[str, str]] = []
    ours: list[dict[str, str]] = []
    for _ in range(max(args.repeats, 1)):
        floor: dict[str, str] = {}
        mine: dict[str, str] = {}
        if run_bench(floor_args, floor, suffix='_rcl_floor', quiet=repeated) or \
                run_bench(args, mine, quiet=repeated):
            return 1
        floors.append(floor)
        ours.append(mine)
    if repeated:
        print_medians(floors, '_rcl_floor')
        print_medians(ours)
    ratios = [float(o['cpu_per_battery_pct']) / float(f['cpu_per_battery_pct'])
              for f, o in zip(floors, ours)]
    print(f'cpu_per_battery_vs_rcl_floor: {float(np.median(ratios)):.2f}')
    if repeated:
        print('cpu_per_battery_vs_rcl_floor_runs: ' + ' '.join(f'{r:.2f}' for r in ratios))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--seconds', type=float, default=20.0, help='measured window (s)')
    parser.add_argument('--warmup', type=float, default=5.0, help='discarded first (s)')
    parser.add_argument('--rate-hz', type=float, default=400.0, help='samples/s per battery')
    parser.add_argument('--batteries', type=int, default=4)
    parser.add_argument('--estimator', default='ekf')
    parser.add_argument('--executor', default='single_threaded',
                        help="the estimator's executor parameter (single_threaded or events)")
    parser.add_argument('--receiver', choices=('c', 'python'), default='c',
                        help='the receiver of the estimates: c (bench/rcl_floor/receiver.c, '
                        'built by make bench) or python (rclpy, in this process)')
    parser.add_argument('--sample-path', default='rcl',
                        help="the estimator's sample_path parameter (rcl or rclpy)")
    parser.add_argument('--profile', metavar='DIR', default='',
                        help='run the estimators under cProfile, writing DIR/bN.prof')
    parser.add_argument('--node-command', default='',
                        help='run this instead of the installed estimator (to compare variants)')
    parser.add_argument('--callback', action='store_true',
                        help="time only the estimator's callback, in-process, over --seconds of "
                        'samples (no DDS input)')
    parser.add_argument('--compare-floor', action='store_true',
                        help='run the C floor (bench/rcl_floor/echo.c) first and print the '
                        'ratio of the CPU per battery (make bench does)')
    parser.add_argument('--repeats', type=int, default=1,
                        help='run the bench this many times and print the median of each figure '
                        '(make bench runs 3)')
    parser.add_argument('--prognosers', action='store_true',
                        help="also run each battery's prognoser (default parameters) and print "
                        'its CPU and that of the whole graph per battery')
    parser.add_argument('--prognoser-nice', type=int, default=None, metavar='N',
                        help="with --prognosers: the prognosers' `nice` parameter (default: "
                        "the node's, 10; 0 runs them at the estimators' priority)")
    parser.add_argument('--driver', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.driver:
        return run_driver(args)
    if args.callback:
        return run_callback(args)
    try:
        if not args.compare_floor:
            return run_repeated(args)
        return run_with_floor(args)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
