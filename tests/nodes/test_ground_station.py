"""The ground-station nodes as processes: `foxglove_server` seen by a WebSocket client on
127.0.0.1, and `ground_relay`'s decimated `bhm/ground/...` outputs, from one set of processes.

The test process publishes estimates and predictions as the estimator and prognoser would (stamps
10 Hz and 2 Hz) and a `/clock`; the Foxglove client (tests/nodes/foxglove_client.py, the protocol
on the standard library) subscribes channels as the Foxglove app does and decodes what comes with
the schema the server advertised (rosbags, from that text alone). Two nodes started with a bad
parameter beside them must each stop with one fatal line.
"""
from __future__ import annotations

import re
import threading
import time
from typing import Any

import pytest
from builtin_interfaces.msg import Time
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_msgs.msg import EodPrediction, SocEstimate
from bhm_nodes.ros.common import OUTPUT_QOS
from tests.integration.conftest import Probe

from .checkout_nodes import Processes, wait_for
from .foxglove_client import FoxgloveClient

T0 = 100.0          # first stamp, s
CLOCK0_S = 5000     # the simulated time on /clock, s
WARN = range(14, 17)   # estimates 14..16 carry STATUS_WARN


def soc_message(i: int) -> SocEstimate:
    msg = SocEstimate(soc=0.9 - 0.001 * i, soc_std=0.01 + 0.0001 * i, voltage_v=24.0 - 0.01 * i,
                      voltage_pred_v=24.01 - 0.01 * i, state_names=['soc', 'up_v'],
                      state=[0.9 - 0.001 * i, 0.05], covariance=[1e-4, 0.0, 0.0, 1e-3],
                      model='thevenin', estimator='ekf', status=1 if i in WARN else 0)
    msg.header.frame_id = 'b1'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100, i * 100_000_000   # T0 + 0.1 i
    return msg


def eod_message(i: int, method: str) -> EodPrediction:
    msg = EodPrediction(method=method, rul_mean_s=600.0 - 0.5 * i, rul_lower_s=550.0 - 0.5 * i)
    msg.header.frame_id = 'b1'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i // 2, (i % 2) * 500_000_000
    return msg


def stamp(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def server_port(procs: Processes, name: str) -> int:
    found: list[int] = []

    def logged() -> bool:
        m = re.search(r'serving Foxglove on ws://127\.0\.0\.1:(\d+)', procs.log(name))
        found.extend([int(m.group(1))] if m else [])
        return bool(found)
    assert wait_for(logged, 60.0), procs.log(name)
    return found[0]


def test_foxglove_clients_get_the_ros_bytes_and_the_relay_decimates(
        procs: Processes, probe: Probe) -> None:
    # Started with the others (one start-up for all), checked at the end.
    procs.start('bad_relay', 'ground_relay', {'topics': ['bhm/nonsense']})
    procs.start('bad_server', 'foxglove_server', {'host': '127.0.0.1', 'port': 70000})
    procs.start('ground_relay', 'ground_relay', {'period_s': 1.0,
                                                'methods': ['unscented', 'soc_slope_ema']})
    procs.start('foxglove_server', 'foxglove_server', {
        'host': '127.0.0.1', 'port': 0, 'discovery_period_s': 0.2, 'use_sim_time': True,
        'topics': ['bhm/soc', 'bhm/ground/soc', 'bhm/ground/eod', 'bhm/unpublished']})
    node = probe.node
    soc_pub = node.create_publisher(SocEstimate, '/b1/bhm/soc', OUTPUT_QOS)
    eod_pub = node.create_publisher(EodPrediction, '/b1/bhm/eod', OUTPUT_QOS)
    clock_pub = node.create_publisher(Clock, '/clock', 10)
    # What a subscriber on this machine gets on the wire, to compare the WebSocket's bytes with.
    wire: list[bytes] = []
    lock = threading.Lock()

    def keep(raw: bytes) -> None:
        with lock:
            wire.append(raw)
    node.create_subscription(SocEstimate, '/b1/bhm/soc', keep, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE), raw=True)
    for topic, kind in (('/b1/bhm/ground/soc', SocEstimate), ('/b1/bhm/ground/eod', EodPrediction),
                        ('/b1/bhm/ground/battery_state', BatteryState),
                        ('/b1/bhm/unpublished', SocEstimate)):
        probe.subscribe(topic, kind, latched=True)

    port = server_port(procs, 'foxglove_server')
    # Simulated time from now on: the server stamps what it sends with its /clock time.
    clock = {'s': CLOCK0_S}
    ticking = threading.Event()

    def tick() -> None:
        while not ticking.wait(0.02):
            clock_pub.publish(Clock(clock=Time(sec=clock['s'])))
    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    client = FoxgloveClient('127.0.0.1', port)
    try:
        assert wait_for(lambda: soc_pub.get_subscription_count() >= 3
                        and eod_pub.get_subscription_count() >= 1, 60.0), (
            procs.log('ground_relay') + procs.log('foxglove_server'))
        # The relay's publishers exist once it subscribed; the server finds them within 0.2 s.
        client.wait_for_channels({'/b1/bhm/soc', '/b1/bhm/ground/soc', '/b1/bhm/ground/eod'},
                                 15.0)
        raw_sub = client.subscribe('/b1/bhm/soc')
        ground_sub = client.subscribe('/b1/bhm/ground/soc')
        client.pump(0.5)    # the subscriptions reach the server before the first message
        sent_soc = [soc_message(i) for i in range(31)]      # T0 ... T0 + 3.0 s at 10 Hz
        methods = ('unscented', 'soc_slope_ema', 'monte_carlo')
        sent_eod = [eod_message(i, m) for i in range(7) for m in methods]
        for i, msg in enumerate(sent_soc):
            clock['s'] = CLOCK0_S + i
            time.sleep(0.03)
            soc_pub.publish(msg)
            if i % 5 == 0:
                for eod in sent_eod[3 * (i // 5): 3 * (i // 5) + 3]:
                    eod_pub.publish(eod)
            client.pump(0.01)
        assert wait_for(lambda: len(probe.get('/b1/bhm/ground/soc')) >= 5
                        and len(probe.get('/b1/bhm/ground/eod')) >= 8, 10.0)
        deadline = time.monotonic() + 10.0
        while (len(client.received(raw_sub)) < 31 or len(client.received(ground_sub)) < 5) \
                and time.monotonic() < deadline:
            client.pump(0.1)
        time.sleep(0.5)
        client.pump(0.3)
    finally:
        ticking.set()
        client.close()

    # A topic that only has subscribers waits for a publisher (whose QoS it must match).
    assert '/b1/bhm/unpublished' not in client.channels
    # The WebSocket carries the serialized ROS messages byte for byte, in order (what came
    # across processes ends padded to 4 bytes, CDR's final alignment; the subscriber in the
    # publishing process gets them unpadded)...
    got = client.received(raw_sub)
    with lock:
        assert len(got) == len(wire) == 31, (len(got), len(wire))
        for data, local in zip(got, wire):
            assert data.payload[:len(local)] == local
            assert data.payload[len(local):] == bytes(-len(local) % 4)
    # ...that the advertised schema alone decodes (as Foxglove does) into the values sent.
    channel = client.channels['/b1/bhm/soc']
    assert (channel['encoding'], channel['schemaEncoding'], channel['schemaName']) == (
        'cdr', 'ros2msg', 'bhm_msgs/msg/SocEstimate')
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel['schema'], channel['schemaName']))
    for data, sent in zip(got, sent_soc):
        decoded = store.deserialize_cdr(data.payload, 'bhm_msgs/msg/SocEstimate')
        assert (decoded.soc, decoded.soc_std, decoded.voltage_v, decoded.voltage_pred_v,
                decoded.status, decoded.header.frame_id, decoded.header.stamp.nanosec) == (
            sent.soc, sent.soc_std, sent.voltage_v, sent.voltage_pred_v, sent.status, 'b1',
            sent.header.stamp.nanosec)
        assert list(decoded.state) == list(sent.state)
        assert list(decoded.covariance) == list(sent.covariance)
    # Stamped with the server's simulated time (use_sim_time, /clock), not the wall clock.
    times = [m.timestamp_ns for m in got]
    assert all(CLOCK0_S * 10**9 <= t <= (CLOCK0_S + 31) * 10**9 for t in times), times
    assert times == sorted(times)

    # The relay: one estimate per second of stamp time, and every change of status at once.
    relayed = probe.get('/b1/bhm/ground/soc')
    expected = [0, 10, 14, 17, 27]   # 100.0, 101.0, WARN from 101.4, OK from 101.7, 102.7
    assert [round((stamp(m) - T0) * 10) for m in relayed] == expected
    assert [(m.soc, m.status, list(m.state)) for m in relayed] == [
        (sent_soc[i].soc, sent_soc[i].status, list(sent_soc[i].state)) for i in expected]
    # Predictions: one a second for each method relayed (a method never hides another); those
    # of a method not in `methods`, none.
    for method, expected_stamps in (('unscented', [100.0, 101.0, 102.0, 103.0]),
                                    ('soc_slope_ema', [100.0, 101.0, 102.0, 103.0]),
                                    ('monte_carlo', [])):
        stamps = [stamp(m) for m in probe.get('/b1/bhm/ground/eod') if m.method == method]
        assert stamps == expected_stamps, (method, stamps)
    assert probe.get('/b1/bhm/ground/battery_state') == []     # nothing published, nothing sent
    # And Foxglove gets the decimated stream too (a radio link serves only that).
    ground = client.received(ground_sub)
    assert [store.deserialize_cdr(m.payload, 'bhm_msgs/msg/SocEstimate').soc
            for m in ground] == [sent_soc[i].soc for i in expected]

    # A bad configuration stops a node with one fatal line naming the parameter.
    for name, expected in (('bad_relay', "parameter 'topics' must name some of"),
                           ('bad_server', "parameter 'port'")):
        assert procs.procs[name].wait(timeout=30) == 1, procs.log(name)
        log = procs.log(name)
        fatal = [line for line in log.splitlines() if 'FATAL' in line]
        assert len(fatal) == 1 and expected in fatal[0], log
        assert 'Traceback' not in log
