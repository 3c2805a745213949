"""`bhm-monitor` as a real process watching real nodes: live, SILENT, late join, bad input."""
from __future__ import annotations

import math
import os
import pty
import re
import signal
import subprocess
import threading
import time

from bhm_msgs.msg import EodPrediction, SocEstimate
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState
from std_msgs.msg import String

from bhm_nodes.ground_station.view import format_soc
from bhm_nodes.config.share import sample_bag

from .conftest import BIN, Graph, Probe

LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Monitor:
    """`bhm-monitor --plain` in the background; its output split into blocks as they come."""

    def __init__(self, env: dict[str, str], *args: str) -> None:
        self.proc = subprocess.Popen([str(BIN / 'bhm-monitor'), '--plain', *args], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.text = ''
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.lock:
                self.text += line

    def blocks(self) -> list[str]:
        with self.lock:
            return [b for b in self.text.split('\n\n') if b.strip()]

    def wait_for_block(self, condition: object, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = [b for b in self.blocks() if condition(b)]  # type: ignore[operator]
            if found:
                return found[0]
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        tail = '\n\n'.join(self.blocks()[-2:])
        raise AssertionError(f'no such block within {timeout_s} s; last blocks:\n{tail}')

    def stop(self) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.thread.join(timeout=5)
        assert self.proc.stdout is not None and self.proc.stderr is not None
        stderr = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return code, stderr


def row(block: str, label: str) -> list[str]:
    """The cells of a battery's row (columns are separated by two or more spaces)."""
    for line in block.splitlines():
        cells = [c.strip() for c in line.split('  ') if c.strip()]
        if cells and cells[0] == label:
            return cells
    return []


def shows_soc_and_rul(block: str) -> bool:
    cells = row(block, 'b1')
    return (len(cells) == 10 and cells[1] == 'live' and cells[3].endswith('%')
            and cells[3] != 'n/a' and ' s [' in cells[6])


def test_monitor_live_then_silent_and_a_late_monitor(graph: Graph, probe: Probe,
                                                     ros_env: dict[str, str]) -> None:
    probe.subscribe('/b1/bhm/soc', SocEstimate)
    graph.start('estimator', 'estimator', {'estimator': 'ekf'})
    graph.start('prognoser', 'prognoser', {'period_s': 10.0})
    monitor = Monitor(ros_env, '--battery', 'b1', '--battery', 'b2', '--period-s', '0.5',
                      '--silence-s', '2.0', '--duration-s', '90')
    try:
        probe.wait_for_publishers({'/b1/bhm/soc': 1, '/b1/bhm/eod': 1})
        graph.start('replay', 'sensor_replay', {'file': str(sample_bag()), 'rate': 20.0,
                                                'wait_for_subscribers': 1,
                                                'start_delay_s': 0.5})
        live = monitor.wait_for_block(shows_soc_and_rul, timeout_s=40)
        cells = row(live, 'b1')
        assert 0.0 < float(cells[3].split(' ± ')[0]) <= 100.0, live
        assert cells[4].endswith(' V') and cells[5].endswith(' A'), live
        assert cells[7] == 'unscented', live           # the prognoser's first method
        assert row(live, 'b2')[1] == 'no data yet', live
        # The replay stops: the estimator and the prognoser have nothing more to send.
        graph.procs['replay'].send_signal(signal.SIGINT)
        silent = monitor.wait_for_block(lambda b: row(b, 'b1')[1:2] == ['SILENT'],
                                        timeout_s=20)
        assert 'b1: SILENT, no message for' in silent
        assert row(silent, 'b1')[3].endswith('%')      # the last values stay visible
    finally:
        code, stderr = monitor.stop()
    assert code == 0 and 'Traceback' not in stderr, stderr

    # A monitor started now gets the last samples the nodes keep (transient local).
    assert graph.wait('replay', timeout_s=15) == 0, graph.log('replay')
    last = probe.get('/b1/bhm/soc')[-1]
    result = subprocess.run([str(BIN / 'bhm-monitor'), '--once', '--plain', '--wait-s', '20'],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    cells = row(result.stdout, 'b1')
    assert cells[3] == format_soc(last.soc, last.soc_std), result.stdout
    assert ' s [' in cells[6] and cells[7] == 'unscented', result.stdout
    assert '\x1b' not in result.stdout


def soc_msg(value: float, frame_id: str) -> SocEstimate:
    msg = SocEstimate(soc=value, soc_std=0.01)
    msg.header.frame_id = frame_id
    return msg


def test_once_waits_for_topics_discovered_a_scan_apart(probe: Probe,
                                                      ros_env: dict[str, str]) -> None:
    """`--once` prints when a scan has found nothing new: a battery's eod publisher found one
    scan after its soc publisher is still in the one block it prints."""
    monitor = Monitor(ros_env, '--once', '--battery', 'b7', '--wait-s', '30')
    try:
        name = f'bhm_monitor_{monitor.proc.pid}'
        assert probe.wait_for(lambda: name in probe.node.get_node_names(), 30.0)
        time.sleep(1.2)   # past the first scan and the settling second
        soc = probe.node.create_publisher(SocEstimate, '/b7/bhm/soc', LATCHED)
        soc.publish(soc_msg(0.62, 'b7'))
        assert probe.wait_for(lambda: soc.get_subscription_count() >= 1, 30.0)
        eod = probe.node.create_publisher(EodPrediction, '/b7/bhm/eod', LATCHED)
        prediction = EodPrediction(method='unscented', rul_mean_s=300.0, rul_lower_s=250.0,
                                   rul_upper_s=350.0, horizon_reached=True)
        prediction.header.frame_id = 'b7'
        eod.publish(prediction)
        monitor.proc.wait(timeout=60)
    finally:
        code, stderr = monitor.stop()
    assert code == 0, monitor.text + stderr
    cells = row(monitor.text, 'b7')
    assert cells[3] == '62.0 ± 1.0 %' and ' s [' in cells[6], monitor.text


def test_bad_messages_never_stop_the_monitor(probe: Probe, ros_env: dict[str, str]) -> None:
    node = probe.node
    nan = math.nan
    soc = SocEstimate(soc=nan, soc_std=nan, voltage_v=nan, current_a=-math.inf,
                      status=9)                        # no stamp, no frame_id
    eod = EodPrediction(method='unscented', rul_mean_s=nan, rul_lower_s=-math.inf,
                        rul_upper_s=math.inf, horizon_reached=True, horizon_s=nan, warning=200)
    state = BatteryState(voltage=nan, current=nan, power_supply_health=200)
    diagnostics = DiagnosticArray(status=[
        DiagnosticStatus(level=DiagnosticStatus.ERROR, name='camera_driver', message='hot'),
        DiagnosticStatus(level=bytes([7]), name='bhm/b3/estimator', message='odd level'),
        DiagnosticStatus(level=DiagnosticStatus.WARN, name='bhm/', message='no id')])
    latched = [(node.create_publisher(type(msg), topic, LATCHED), msg) for topic, msg in (
        ('/b3/bhm/soc', soc), ('/b3/bhm/eod', eod), ('/b3/bhm/battery_state', state),
        ('/diagnostics', diagnostics), ('/b4/bhm/soc', soc_msg(0.4, 'b4')))]
    for publisher, msg in latched:
        publisher.publish(msg)
    # Not a battery: the name fits, the type does not.
    node.create_publisher(String, '/b5/bhm/soc', LATCHED).publish(String(data='50 %'))
    monitor = Monitor(ros_env, '--period-s', '0.5', '--duration-s', '60')
    try:
        block = monitor.wait_for_block(lambda b: row(b, 'b4')[3:4] == ['40.0 ± 1.0 %'],
                                       timeout_s=30)
        cells = row(block, 'b3')
        assert cells[1:7] == ['live', 'WARN', 'n/a', 'n/a', 'n/a', 'beyond horizon'], block
        assert 'b3: estimator: odd level' in block and 'camera' not in block
        # A best-effort publisher joins b4's topic: the latched subscription cannot match it,
        # so the monitor subscribes again with best effort and shows its samples.
        best_effort = node.create_publisher(SocEstimate, '/b4/bhm/soc', QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(
                row(b, 'b4')[3:4] == ['50.0 ± 1.0 %'] for b in monitor.blocks()):
            best_effort.publish(soc_msg(0.5, 'b4'))
            time.sleep(0.2)
        final = monitor.blocks()[-1]
        assert row(final, 'b4')[3] == '50.0 ± 1.0 %', final
        assert not row(final, 'b5'), final
        assert monitor.proc.poll() is None
    finally:
        code, stderr = monitor.stop()
    assert code == 0 and 'Traceback' not in stderr, stderr


def emulate_terminal(data: str) -> list[str]:
    """The screen the control codes `Screen` writes leave on a terminal: cursor home, erase to
    the end of the line and of the screen, the whole screen; colours and the cursor's visibility
    change no text (a pty turns each line feed into a carriage return and a line feed)."""
    lines, row, col, i = [''], 0, 0, 0
    while i < len(data):
        if data[i] == '\x1b':
            code = re.match(r'\x1b\[(\??)([0-9;]*)([A-Za-z])', data[i:])
            assert code is not None, f'unknown control code {data[i:i + 8]!r}'
            private, params, command = code.groups()
            i += code.end()
            if private or command == 'm':
                continue
            if command == 'H':
                row = col = 0
            elif command == 'K':
                lines[row] = lines[row][:col]
            elif command == 'J' and params == '2':
                lines = [''] * len(lines)
            elif command == 'J':
                del lines[row + 1:]
                lines[row] = lines[row][:col]
            else:
                raise AssertionError(f'unexpected control code {code.group()!r}')
            continue
        ch = data[i]
        i += 1
        if ch == '\r':
            col = 0
        elif ch == '\n':
            row += 1
            lines += [''] * (row + 1 - len(lines))
        else:
            line = lines[row].ljust(col)
            lines[row] = line[:col] + ch + line[col + 1:]
            col += 1
    return lines


def test_on_a_terminal_the_monitor_refreshes_in_place(probe: Probe,
                                                      ros_env: dict[str, str]) -> None:
    """Without --plain on a terminal (a pty): every refresh overwrites the last, so the screen
    holds one block however long it runs, and its colours; the cursor is given back at exit."""
    publisher = probe.node.create_publisher(SocEstimate, '/b6/bhm/soc', LATCHED)
    publisher.publish(soc_msg(0.55, 'b6'))
    master, slave = pty.openpty()
    proc = subprocess.Popen([str(BIN / 'bhm-monitor'), '--battery', 'b6', '--period-s', '0.2',
                             '--silence-s', '1.5', '--duration-s', '12'], env=ros_env,
                            stdin=subprocess.DEVNULL, stdout=slave, stderr=subprocess.PIPE)
    os.close(slave)
    chunks: list[bytes] = []

    def read() -> None:
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:   # EIO: the monitor closed the terminal
                return
            if not chunk:
                return
            chunks.append(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        # Shown before the next estimate: the monitor must have subscribed first (else it gets
        # both from the history at once, between two refreshes).
        assert probe.wait_for(lambda: '55.0 ± 1.0 %' in b''.join(chunks).decode(
            errors='replace'), 8.0), b''.join(chunks)
        publisher.publish(soc_msg(0.45, 'b6'))   # then nothing: SILENT after 1.5 s
        code = proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    assert proc.stderr is not None
    stderr = proc.stderr.read().decode()
    proc.stderr.close()
    assert code == 0 and 'Traceback' not in stderr, stderr
    text = b''.join(chunks).decode()
    assert text.count('\x1b[H') >= 30, text            # about 60 refreshes in 12 s
    assert text.startswith('\x1b[?25l\x1b[2J') and text.rstrip().endswith('\x1b[?25h')
    screen = [line for line in emulate_terminal(text) if line.strip()]
    assert sum(line.startswith('bhm-monitor ') for line in screen) == 1, screen
    rows = [line for line in screen if line.startswith('b6')]
    assert len(rows) == 1, screen
    assert row(rows[0], 'b6')[1] == 'SILENT' and row(rows[0], 'b6')[3] == '45.0 ± 1.0 %', screen
    assert '\x1b[1;31m' in text                        # the silent row in red
    assert any('55.0 ± 1.0 %' in frame for frame in text.split('\x1b[H'))   # shown before
