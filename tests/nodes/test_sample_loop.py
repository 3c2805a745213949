"""The C sample loops (`bhm_nodes.ros._sample_loop`) in this process, on an rclpy node.

A callback that raises, returns something malformed or None must cost that sample only: the
loop counts it, publishes nothing for it and goes on with the next.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any, Iterator

import numpy as np
import pytest
import rclpy
from bhm_msgs.msg import SocEstimate
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState

from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import OUTPUT_QOS, SENSOR_QOS
from bhm_nodes.ros.common import qos_numbers as qos

_sample_loop = pytest.importorskip('bhm_nodes.ros._sample_loop',
                                   reason="the C extension is built by 'make setup'")


@pytest.fixture
def node(private_ros: None) -> Iterator[Node]:
    context = Context()
    rclpy.init(context=context)
    n = Node('loop_test', namespace='/t1', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(n)

    def spin() -> None:
        while context.ok():
            try:
                executor.spin_once(timeout_sec=0.05)
            except Exception:  # shutting down
                return
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    yield n
    executor.shutdown(timeout_sec=1.0)
    n.destroy_node()
    rclpy.try_shutdown(context=context)
    thread.join(timeout=2.0)


def wait_for(condition: Any, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def answer(voltage: float) -> tuple[Any, ...]:
    soc = voltage / 100.0
    return ((soc, 0.01, soc - 0.02, soc + 0.02, 2.0 * soc, 2.0, voltage, 10.0, 10.0 * voltage,
             voltage - 0.1, 0.1, 0.05), np.array([soc, 0.5]), np.eye(2).ravel() * 1e-4, 1,
            f'sample at {voltage} V', (soc, 2.0, 2.0 * soc, 3.0, 2))


def test_a_bad_callback_costs_its_sample_only(node: Node) -> None:
    seen: list[tuple[Any, ...]] = []

    def callback(*numbers: Any) -> Any:
        seen.append(numbers)
        voltage = numbers[2]
        if voltage == 21.0:
            raise RuntimeError('a bug in the filter')
        if voltage == 22.0:
            return ('not', 'the', 'right', 'shape')
        if voltage == 23.0:
            return None
        if voltage == 24.0:
            good = answer(voltage)
            return (good[0], np.zeros(2, dtype=np.float32), *good[2:])  # not float64
        return answer(voltage)

    loop = _sample_loop.SampleLoop(node.handle.pointer, callback, 'battery/state', 'bhm/soc',
                                   'bhm/battery_state', qos(SENSOR_QOS), qos(OUTPUT_QOS), 'b7',
                                   'thevenin', 'ekf', ['soc', 'v1_v'])
    got: dict[str, list[Any]] = {'soc': [], 'state': []}
    keep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    node.create_subscription(SocEstimate, '/t1/bhm/soc', got['soc'].append, keep)
    node.create_subscription(BatteryState, '/t1/bhm/battery_state', got['state'].append, keep)
    pub = node.create_publisher(BatteryState, '/t1/battery/state', keep)
    loop.start()
    try:
        assert wait_for(lambda: pub.get_subscription_count() >= 1
                        and node.count_publishers('/t1/bhm/soc') >= 1)
        time.sleep(0.3)
        for k, voltage in enumerate((20.0, 21.0, 22.0, 23.0, 24.0, 25.0)):
            msg = BatteryState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + k, 250_000_000
            msg.header.frame_id = 'pack'
            msg.voltage, msg.current, msg.temperature = voltage, -10.0, math.nan
            msg.design_capacity = math.nan
            msg.serial_number = f'sn{k}'
            pub.publish(msg)
        assert wait_for(lambda: len(got['soc']) >= 2 and len(got['state']) >= 2)
        assert wait_for(lambda: loop.counts()['taken'] == 6)
        time.sleep(0.3)
    finally:
        loop.close()
    assert loop.counts() == {'taken': 6, 'published': 2, 'errors': 3, 'fast': 0}
    assert [n[:3] for n in seen] == [(1000 + k, 250_000_000, float(v)) for k, v in
                                     enumerate((20.0, 21.0, 22.0, 23.0, 24.0, 25.0))]
    assert seen[0][3] == -10.0 and math.isnan(seen[0][4]) and math.isnan(seen[0][6])
    first, last = got['soc']
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (1000, 250_000_000)
    assert last.header.stamp.sec == 1005 and last.header.frame_id == 'b7'
    assert last.soc == 0.25 and last.power_w == 250.0 and list(last.state) == [0.25, 0.5]
    assert list(last.covariance) == [1e-4, 0.0, 0.0, 1e-4]
    assert (last.model, last.estimator, list(last.state_names)) == ('thevenin', 'ekf',
                                                                    ['soc', 'v1_v'])
    assert (last.status, last.status_message) == (1, 'sample at 25.0 V')
    state = got['state'][1]
    assert (state.header.frame_id, state.serial_number, state.voltage) == ('pack', 'sn5', 25.0)
    assert (state.percentage, state.capacity, state.charge, state.design_capacity,
            state.power_supply_health) == (0.25, 2.0, 0.5, 3.0, 2)
    loop.close()   # a second close does nothing
    with pytest.raises(RuntimeError, match='closed'):
        loop.start()


def test_bad_arguments_are_refused(node: Node) -> None:
    args = [node.handle.pointer, print, 'battery/state', 'bhm/soc', 'bhm/battery_state',
            qos(SENSOR_QOS), qos(OUTPUT_QOS), 'b1', 'thevenin', 'ekf', ['soc']]
    with pytest.raises(TypeError, match='callable'):
        _sample_loop.SampleLoop(*args[:1], 'not callable', *args[2:])
    with pytest.raises(ValueError, match='depth'):
        _sample_loop.SampleLoop(*args[:5], (1, -1, 2, 2), *args[6:])
    with pytest.raises(RuntimeError, match='topic|rcl_subscription_init'):
        _sample_loop.SampleLoop(*args[:2], 'bad topic name!', *args[3:])


def test_the_estimate_loop_passes_the_fields_and_survives_a_bad_callback(node: Node) -> None:
    seen: list[tuple[Any, ...]] = []

    def callback(*fields: Any) -> None:
        seen.append(fields)
        if len(seen) == 2:
            raise ValueError('a bug in the prognoser')

    loop = _sample_loop.EstimateLoop(node.handle.pointer, callback, 'bhm/soc',
                                     qos(OUTPUT_QOS))
    keep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(SocEstimate, '/t1/bhm/soc', keep)
    loop.start()
    try:
        assert wait_for(lambda: pub.get_subscription_count() >= 1)
        for k in range(3):
            msg = SocEstimate()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 50 + k, 7
            msg.soc, msg.soc_std, msg.voltage_v, msg.current_a = 0.8 - k / 10, 0.01, \
                23.0, -12.0
            msg.voltage_pred_v, msg.innovation_v, msg.innovation_std_v = 23.1, -0.1, 0.02
            msg.status, msg.status_message = 1, 'gap of 6.0 s'
            msg.state, msg.covariance = [0.8 - k / 10, 0.2], [1e-4, 0.0, 0.0, 2e-4]
            pub.publish(msg)
        assert wait_for(lambda: loop.counts()['taken'] == 3)
    finally:
        loop.close()
    assert loop.counts() == {'taken': 3, 'published': 0, 'errors': 1, 'fast': 0}
    assert seen[0] == (50, 7, 0.8, 0.01, 23.0, -12.0, 23.1, -0.1, 0.02, 1, 'gap of 6.0 s',
                       (0.8, 0.2), (1e-4, 0.0, 0.0, 2e-4))
    assert [f[0] for f in seen] == [50, 51, 52]


def test_entities_come_and_go_while_samples_flow(node: Node) -> None:
    """rclpy creating and destroying entities on the node (as it does when use_sim_time
    changes) while the loop's callback holds the GIL must not deadlock: the callback never runs
    on the middleware's receiving thread, which such a call waits for."""
    def callback(*numbers: Any) -> Any:
        deadline = time.perf_counter() + 0.002   # hold the GIL a while, as a busy filter would
        while time.perf_counter() < deadline:
            pass
        return answer(numbers[2])

    loop = _sample_loop.SampleLoop(node.handle.pointer, callback, 'battery/state', 'bhm/soc',
                                   'bhm/battery_state', qos(SENSOR_QOS), qos(OUTPUT_QOS), 'b7',
                                   'thevenin', 'ekf', ['soc', 'v1_v'])
    pub = node.create_publisher(BatteryState, '/t1/battery/state', SENSOR_QOS)
    loop.start()
    stop = threading.Event()

    def feed() -> None:
        msg = BatteryState()
        k = 0
        while not stop.is_set():
            k += 1
            msg.header.stamp.sec, msg.voltage = k, 20.0 + (k % 10)
            pub.publish(msg)
            time.sleep(0.001)
    feeder = threading.Thread(target=feed, daemon=True)
    try:
        assert wait_for(lambda: pub.get_subscription_count() >= 1)
        feeder.start()
        assert wait_for(lambda: loop.counts()['taken'] > 20)
        cycles = 0
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            sub = node.create_subscription(SocEstimate, '/t1/other', lambda m: None, 10)
            node.destroy_subscription(sub)
            cycles += 1
        assert cycles > 20 and loop.counts()['published'] > 20
    finally:
        stop.set()
        feeder.join(timeout=2.0)
        loop.close()


def test_without_the_extension_the_nodes_take_the_rclpy_path(
        private_ros: None, monkeypatch: pytest.MonkeyPatch) -> None:
    import bhm_nodes.ros as ros_package
    from bhm_nodes.ros.estimator_node import EstimatorNode
    from bhm_nodes.ros.prognoser_node import PrognoserNode

    monkeypatch.setitem(sys.modules, 'bhm_nodes.ros._sample_loop', None)   # import fails
    monkeypatch.delattr(ros_package, '_sample_loop', raising=False)
    rclpy.init(args=['test', '--ros-args', '-p', 'initial_soc:=0.5'])
    try:
        estimator, prognoser = EstimatorNode(), PrognoserNode()
        try:
            assert estimator.sample_loop is None and prognoser.estimate_loop is None
            # The rclpy path's entities (the C path would not make these Python objects).
            assert estimator.soc_pub.topic_name == '/bhm/soc'
            assert estimator.state_pub.topic_name == '/bhm/battery_state'
            assert any(s.topic_name == '/bhm/soc' for s in prognoser.subscriptions)
        finally:
            estimator.destroy_node()
            prognoser.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_the_fast_path_takes_ordinary_samples_and_carries_the_warnings(node: Node) -> None:
    """With a tracker's C step: ordinary samples never reach the callback; the output health
    follows the node's SOC level and the prognoser's warning while that holds; a sample whose
    SOC leaves the level's band, and a bad one, go to the callback."""
    from bhm_nodes.core.battery import load_battery
    from bhm_nodes.core.tracker import Sample, SocTracker, TrackerConfig
    from bhm_nodes.config.share import packaged_battery_file

    battery = load_battery(packaged_battery_file())
    tracker = SocTracker(battery, TrackerConfig(initial_soc=0.8))
    if tracker.core is None:
        pytest.skip('bhm_nodes.core._fast_tracker is not built')
    seen: list[float] = []

    def callback(*numbers: Any) -> Any:
        seen.append(numbers[2])
        return None

    loop = _sample_loop.SampleLoop(node.handle.pointer, callback, 'battery/state', 'bhm/soc',
                                   'bhm/battery_state', qos(SENSOR_QOS), qos(OUTPUT_QOS), 'b7',
                                   'thevenin', 'ekf', ['soc', 'v1_v'])
    with pytest.raises(TypeError, match='FastTracker'):
        loop.set_fast(object(), 5.0, *conv.fast_path_conversions())
    with pytest.raises(ValueError, match='capacity'):
        loop.set_fast(tracker.core, 0.0, *conv.fast_path_conversions())
    table, sign = conv.fast_path_conversions()
    for bad in ((table[:10], sign), (table, 0.5)):
        with pytest.raises(ValueError, match='fast_path_conversions'):
            loop.set_fast(tracker.core, battery.capacity_ah, *bad)
    v0 = float(battery.model.voltage(battery.model.initial_state(0.8), 10.0))
    tracker.update(Sample(1000.0, v0, 10.0))   # the first sample: the state goes to C
    assert tracker.core.active
    loop.set_fast(tracker.core, battery.capacity_ah, *conv.fast_path_conversions())
    loop.set_soc_level(0, 0.5, math.inf)
    got: dict[str, list[Any]] = {'soc': [], 'state': []}
    keep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    node.create_subscription(SocEstimate, '/t1/bhm/soc', got['soc'].append, keep)
    node.create_subscription(BatteryState, '/t1/bhm/battery_state', got['state'].append, keep)
    pub = node.create_publisher(BatteryState, '/t1/battery/state', keep)
    loop.start()
    k = 0

    def send(voltage: float, health: int = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN) -> None:
        nonlocal k
        k += 1
        msg = BatteryState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1000, 10_000_000 * k
        msg.voltage, msg.current, msg.temperature = voltage, -10.0, math.nan
        msg.design_capacity = math.nan
        msg.power_supply_health = health
        pub.publish(msg)

    try:
        assert wait_for(lambda: pub.get_subscription_count() >= 1
                        and node.count_publishers('/t1/bhm/soc') >= 1)
        time.sleep(0.3)
        expected = []
        for rul_level, until, source, health in (
                (0, -math.inf, 0, BatteryState.POWER_SUPPLY_HEALTH_GOOD),
                (1, time.monotonic() + 60.0, 0, BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE),
                (2, time.monotonic() + 60.0, 0, BatteryState.POWER_SUPPLY_HEALTH_DEAD),
                (2, time.monotonic() - 1.0, 0, BatteryState.POWER_SUPPLY_HEALTH_GOOD),  # stale
                (2, time.monotonic() + 60.0, BatteryState.POWER_SUPPLY_HEALTH_OVERHEAT,
                 BatteryState.POWER_SUPPLY_HEALTH_OVERHEAT)):   # the driver's own fault kept
            loop.set_rul_warning(rul_level, until)
            n = len(got['state'])
            send(v0, source)
            expected.append(health)
            assert wait_for(lambda: len(got['state']) == n + 1)
        assert [m.power_supply_health for m in got['state']] == expected
        assert seen == [] and loop.counts()['fast'] == len(expected)
        assert loop.last_fast_time() == pytest.approx(time.monotonic(), abs=5.0)
        soc = got['soc'][-1]
        assert soc.status == 0 and soc.soc == pytest.approx(0.8, abs=0.01)
        assert list(soc.state_names) == ['soc', 'v1_v'] and len(soc.covariance) == 4
        assert soc.charge_ah == pytest.approx(soc.soc * battery.capacity_ah)
        loop.set_soc_level(1, 0.9, math.inf)   # the SOC leaves this band: the callback's
        send(v0)
        send(math.nan)                         # a bad sample: the callback's
        assert wait_for(lambda: len(seen) == 2)
        assert seen[0] == pytest.approx(v0) and math.isnan(seen[1])
        loop.set_fast(None)
        loop.set_soc_level(0, -math.inf, math.inf)
        send(v0)
        assert wait_for(lambda: len(seen) == 3)
    finally:
        loop.close()
    assert loop.counts()['fast'] == len(expected)
