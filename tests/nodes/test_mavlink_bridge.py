"""The `mavlink_bridge` node, as a process of the checkout, against a pymavlink peer on loopback
UDP: what it sends equals what the estimator and prognoser published; what an autopilot sends
comes out as battery/state per battery id with the ROS sign of the current; bad input (NaN
estimates, malformed bytes, unknown ids, other systems) is counted and survived."""
from __future__ import annotations

import math
from typing import Any, Iterator

import pytest
from bhm_msgs.msg import EodPrediction, SocEstimate
from diagnostic_msgs.msg import DiagnosticArray
from pymavlink.dialects.v20 import common as mavlink2
from sensor_msgs.msg import BatteryState

from bhm_nodes.core.battery import load_battery
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.ros import conversions as conv
from bhm_nodes.ros.common import OUTPUT_QOS
from tests.integration.conftest import Probe

from .checkout_nodes import MavlinkSocket, Processes, free_udp_port, wait_for

UNKNOWN_CELLS = [65535] * 10


@pytest.fixture
def peer() -> Iterator[MavlinkSocket]:
    s = MavlinkSocket()
    yield s
    s.close()


def battery_statuses(peer: MavlinkSocket) -> list[Any]:
    return [m for m in peer.received if m.get_type() == 'BATTERY_STATUS']


def test_what_is_sent_equals_the_estimator_and_prognoser_outputs(
        procs: Processes, probe: Probe, peer: MavlinkSocket) -> None:
    """Estimator, prognoser and bridge on one battery; after the last sample, the last
    BATTERY_STATUS carries the last bhm/soc (SOC, voltage of its cells, current), the RUL
    lower bound of the prognoser's first method counted down to the estimate's stamp, the
    input's temperature and chemistry; it stops when the estimates stop."""
    procs.start('estimator', 'estimator_node', {'initial_soc': 0.8})
    procs.start('prognoser', 'prognoser_node', {
        'methods': ['voltage_sim_mean_power', 'soc_slope_ema'], 'period_s': 5.0, 'nice': 0})
    procs.start('bridge', 'mavlink_bridge', {
        'url': f'udpout:127.0.0.1:{peer.port}', 'rate_hz': 10.0, 'battery_ids': [12],
        'stale_timeout_s': 4.0})
    for name, kind in (('/b1/bhm/soc', SocEstimate), ('/b1/bhm/eod', EodPrediction),
                       ('/b1/bhm/battery_state', BatteryState)):
        probe.subscribe(name, kind, latched=True)
    pub = probe.node.create_publisher(BatteryState, '/b1/battery/state', OUTPUT_QOS)
    probe.wait_for_publishers({'/b1/bhm/soc': 1, '/b1/bhm/eod': 1})
    assert wait_for(lambda: probe.node.count_subscribers('/b1/bhm/soc') >= 2, 20.0)

    model = load_battery(packaged_battery_file()).model
    x, dt, current = model.initial_state(0.8), 0.1, 15.0
    samples = []
    for k in range(250):   # 25 s at 10 Hz: predictions at 1005, 1010, ... 1020 s
        voltage = float(model.voltage(x, current))
        msg = BatteryState(voltage=voltage, current=-current, temperature=31.25, present=True,
                           power_supply_technology=BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO,
                           cell_voltage=[voltage / 6.0] * 6)
        msg.header.stamp = conv.s_to_time(1000.0 + k * dt)
        samples.append(msg)
        x = model.step(x, current, dt)
    probe.publish_until(lambda: pub.publish(samples[0]),
                        lambda: len(probe.get('/b1/bhm/soc')) >= 1)
    for msg in samples[1:]:
        pub.publish(msg)
        probe.wait_for(lambda: False, 0.004)
    last_stamp = conv.time_to_s(samples[-1].header.stamp)
    assert probe.wait_for(lambda: any(conv.time_to_s(m.header.stamp) >= 1020.0
                                      for m in probe.get('/b1/bhm/eod')), 60.0)
    assert probe.wait_for(lambda: conv.time_to_s(probe.get('/b1/bhm/soc')[-1].header.stamp)
                          == last_stamp, 20.0)
    soc = probe.get('/b1/bhm/soc')[-1]
    eods = probe.get('/b1/bhm/eod')
    first = [m for m in eods if m.method == 'voltage_sim_mean_power'][-1]
    other = [m for m in eods if m.method == 'soc_slope_ema'][-1]
    age = conv.time_to_s(soc.header.stamp) - conv.time_to_s(first.header.stamp)
    assert 0.0 <= age < 5.0
    expected_time = max(math.floor(first.rul_lower_s - age), 1)
    assert math.floor(other.rul_lower_s - age) != expected_time   # the method choice shows
    cells = probe.get('/b1/bhm/battery_state')[-1].cell_voltage
    expected_cells = [round(1000.0 * c) for c in cells] + [65535] * 4
    # The bridge sends at 10 Hz what it has: wait until the last estimate, prediction and state
    # have reached it too (each topic is matched on its own).
    try:
        sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS'
                             and m.time_remaining == expected_time
                             and m.voltages == expected_cells, 10.0)
    except AssertionError:
        raise AssertionError(f'last sent: {battery_statuses(peer)[-1:]}, expected time '
                             f'{expected_time}, cells {expected_cells}') from None
    assert (sent.get_srcSystem(), sent.get_srcComponent()) == (1, 191)
    assert sent.id == 12
    assert sent.battery_remaining == round(100.0 * soc.soc)
    assert soc.current_a == pytest.approx(-15.0)   # bhm/soc has BatteryState's sign
    assert sent.current_battery == round(-100.0 * soc.current_a) == 1500
    assert sent.voltages_ext == [0, 0, 0, 0]
    assert sent.temperature == 3125
    assert sent.type == mavlink2.MAV_BATTERY_TYPE_LIPO
    assert sent.charge_state == mavlink2.MAV_BATTERY_CHARGE_STATE_OK
    assert (sent.current_consumed, sent.energy_consumed) == (-1, -1)
    assert any(m.get_type() == 'HEARTBEAT' and m.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
               and m.get_srcComponent() == 191 for m in peer.received)
    # No estimate for stale_timeout_s: no more BATTERY_STATUS, the heartbeat goes on.
    peer.pump(4.5)
    later = peer.pump(1.5)
    assert not [m for m in later if m.get_type() == 'BATTERY_STATUS']
    assert [m for m in later if m.get_type() == 'HEARTBEAT']


def soc_msg(t_s: float, soc: float, voltage_v: float, discharge_current_a: float
            ) -> SocEstimate:
    msg = SocEstimate(soc=soc, soc_std=0.01, voltage_v=voltage_v,
                      current_a=-discharge_current_a,
                      state_names=['soc', 'v1_v'], state=[soc, 0.0], covariance=[1e-4, 0, 0, 1e-4])
    msg.header.stamp = conv.s_to_time(t_s)
    return msg


def eod_msg(t_s: float, rul_lower_s: float, horizon_s: float = 3600.0) -> EodPrediction:
    msg = EodPrediction(method='unscented', rul_lower_s=rul_lower_s, rul_mean_s=rul_lower_s,
                        rul_median_s=rul_lower_s, rul_upper_s=rul_lower_s, horizon_s=horizon_s,
                        warning=2)
    msg.header.stamp = conv.s_to_time(t_s)
    return msg


def settle(probe: Probe) -> None:
    """Let a prediction reach the bridge before the estimate it goes with (two topics)."""
    probe.wait_for(lambda: False, 0.3)


def test_nan_estimates_and_unreached_bounds_go_out_as_unknown_then_recover(
        procs: Processes, probe: Probe, peer: MavlinkSocket) -> None:
    procs.start('bridge', 'mavlink_bridge', {
        'url': f'udpout:127.0.0.1:{peer.port}', 'rate_hz': 20.0, 'eod_max_age_s': 100.0})
    soc_pub = probe.node.create_publisher(SocEstimate, '/b1/bhm/soc', OUTPUT_QOS)
    eod_pub = probe.node.create_publisher(EodPrediction, '/b1/bhm/eod', OUTPUT_QOS)
    assert wait_for(lambda: probe.node.count_subscribers('/b1/bhm/soc') >= 1
                    and probe.node.count_subscribers('/b1/bhm/eod') >= 1, 20.0)

    soc_pub.publish(soc_msg(10.0, math.nan, math.nan, math.nan))
    sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS', 10.0)
    assert sent.id == 10                                   # the default id: clear of 0, 1, ...
    assert (sent.battery_remaining, sent.current_battery, sent.time_remaining) == (-1, -1, 0)
    assert sent.voltages == UNKNOWN_CELLS and sent.temperature == 32767
    assert sent.charge_state == mavlink2.MAV_BATTERY_CHARGE_STATE_UNDEFINED

    # An unreached lower bound: at least the horizon, counted down by the age.
    eod_pub.publish(eod_msg(90.0, math.inf))
    settle(probe)
    soc_pub.publish(soc_msg(100.0, 0.5, 70.5, -0.01))
    sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS'
                         and m.battery_remaining == 50, 10.0)
    assert sent.time_remaining == 3590
    assert sent.voltages == [65534, 70500 - 65534] + [65535] * 8   # > 65.534 V: carried on
    assert sent.current_battery == 0                        # -1 cA would say "unknown"
    assert sent.charge_state == mavlink2.MAV_BATTERY_CHARGE_STATE_CRITICAL

    # Predicted end already passed, a NaN RUL, a prediction too old: 1 s, unknown, unknown.
    eod_pub.publish(eod_msg(101.0, -5.0))
    settle(probe)
    soc_pub.publish(soc_msg(102.0, 0.25, 22.0, 20.0))
    sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS'
                         and m.battery_remaining == 25, 10.0)
    assert sent.time_remaining == 1 and sent.current_battery == 2000
    eod_pub.publish(eod_msg(103.0, math.nan))
    settle(probe)
    soc_pub.publish(soc_msg(104.0, 0.24, 22.0, 20.0))
    sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS'
                         and m.battery_remaining == 24, 10.0)
    assert sent.time_remaining == 0
    soc_pub.publish(soc_msg(300.0, 0.2, 22.0, 20.0))   # 197 s after the last prediction
    sent = peer.wait_for(lambda m: m.get_type() == 'BATTERY_STATUS'
                         and m.battery_remaining == 20, 10.0)
    assert sent.time_remaining == 0
    assert procs.procs['bridge'].poll() is None


def sys_status(mv: int, ca: int, remaining: int) -> Any:
    return mavlink2.MAVLink_sys_status_message(0, 0, 0, 500, mv, ca, remaining, 0, 0, 0, 0, 0, 0)


def battery_status(battery_id: int, voltages: list[int], ca: int, *, temperature: int = 2750,
                   remaining: int = 64, charge_state: int = 1) -> Any:
    return mavlink2.MAVLink_battery_status_message(
        battery_id, 1, 1, temperature, voltages + [65535] * (10 - len(voltages)), ca, 1200, -1,
        remaining, 600, charge_state, [0, 0, 0, 0], 0, 0)


def test_autopilot_battery_messages_become_battery_state_per_id(
        procs: Processes, probe: Probe, peer: MavlinkSocket) -> None:
    """One connection both ways (as a serial link would be): the peer is the autopilot. SYS_STATUS
    stands for battery 0 until its BATTERY_STATUS comes; currents change sign (MAVLink: positive
    discharging; BatteryState: negative); malformed bytes, an unknown id, another system and a
    message without voltage are counted, and a good message after them is still published."""
    port = free_udp_port()
    url = f'udpin:127.0.0.1:{port}'
    procs.start('bridge', 'mavlink_bridge', {
        'url': url, 'input_url': url, 'input_ids': [0, 1], 'input_namespaces': ['/b1', '/b2'],
        'rate_hz': 10.0, 'input_rate_hz': 4.0})
    probe.subscribe('/b1/battery/state', BatteryState)
    probe.subscribe('/b2/battery/state', BatteryState)
    probe.subscribe('/diagnostics', DiagnosticArray)
    probe.wait_for_publishers({'/b1/battery/state': 1, '/b2/battery/state': 1})

    def got(name: str, n: int) -> bool:
        return len(probe.get(name)) >= n

    # Sent again until the bridge's writer has matched the probe (see Probe.publish_until).
    tries = []
    probe.publish_until(lambda: tries.append(peer.send(sys_status(16800, 1000, 50), port)),
                        lambda: got('/b1/battery/state', 1))
    n1 = len(probe.get('/b1/battery/state'))
    # The bridge answers the peer's address: its HEARTBEAT and the rate request come back.
    request = peer.wait_for(lambda m: m.get_type() == 'COMMAND_LONG', 15.0)
    assert (request.command, request.param1, request.param2) == (
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 147.0, 250000.0)
    first = probe.get('/b1/battery/state')[0]
    assert (first.voltage, first.current, first.location) == (pytest.approx(16.8), -10.0, 'id0')
    assert first.percentage == pytest.approx(0.5)
    assert math.isnan(first.temperature) and list(first.cell_voltage) == []

    peer.send(battery_status(0, [4000, 4010, 4020], 1550), port)
    peer.send(battery_status(1, [65534, 10466], -300, charge_state=7), port)
    assert probe.wait_for(lambda: got('/b1/battery/state', n1 + 1)
                          and got('/b2/battery/state', 1), 10.0)
    b1 = probe.get('/b1/battery/state')[n1]
    assert b1.voltage == pytest.approx(12.03) and b1.current == pytest.approx(-15.5)
    assert list(b1.cell_voltage) == pytest.approx([4.0, 4.01, 4.02])
    assert (b1.temperature, b1.percentage) == (pytest.approx(27.5), pytest.approx(0.64))
    assert b1.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
    assert b1.power_supply_technology == BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
    b2 = probe.get('/b2/battery/state')[0]
    assert b2.voltage == pytest.approx(76.0) and list(b2.cell_voltage) == []   # carried on
    assert b2.current == pytest.approx(3.0) and b2.location == 'id1'
    assert b2.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_CHARGING

    # Battery 0 has its BATTERY_STATUS now: SYS_STATUS no longer stands for it.
    peer.send(sys_status(16000, 1000, 40), port)
    # Bad input, then a good message.
    peer.send_bytes(b'\xfd\x09\x00\x00\x07\x01\x01\x93\x00\x00garbage', port)
    corrupt = bytearray(battery_status(0, [3900], 100).pack(peer.sender))
    corrupt[-1] ^= 0xFF                                       # a wrong checksum
    peer.send_bytes(bytes(corrupt), port)
    peer.send(battery_status(7, [3900], 100), port)           # not an input id
    peer.send(battery_status(0, [], 100), port)               # no voltage at all
    other = MavlinkSocket(system=2, component=1)              # another vehicle
    try:
        other.send(battery_status(0, [3000], 100), port)
    finally:
        other.close()
    peer.send(battery_status(0, [3950, 3960, 3970], -1, temperature=32767, remaining=-1), port)
    assert probe.wait_for(lambda: got('/b1/battery/state', n1 + 2), 10.0)
    probe.wait_for(lambda: False, 0.5)
    last = probe.get('/b1/battery/state')
    assert len(last) == n1 + 2, [m.voltage for m in last]
    assert last[-1].voltage == pytest.approx(11.88)
    assert math.isnan(last[-1].current) and math.isnan(last[-1].temperature)
    assert math.isnan(last[-1].percentage)
    assert last[-1].power_supply_status == BatteryState.POWER_SUPPLY_STATUS_UNKNOWN

    def counts() -> dict[str, str]:
        return probe.last_values('bhm/b1/mavlink_bridge')
    assert probe.wait_for(lambda: counts().get('published') == str(len(tries) + 3), 5.0), \
        counts()
    values = counts()
    assert int(values['bad_data']) >= 2
    assert (values['unknown_battery_ids'], values['invalid'], values['other_sources']) == (
        '1', '1', '1'), values
    assert (values['sys_status_in'], values['battery_status_in']) == (
        str(len(tries) + 1), '5'), values
    assert procs.procs['bridge'].poll() is None


@pytest.mark.parametrize(('params', 'fatal'), [
    ({'url': 'udpout:127.0.0.1'}, 'cannot open MAVLink connection'),
    ({'battery_ids': [300]}, "'battery_ids' must give distinct ids"),
    ({'batteries': ['/b1', '/b2'], 'battery_ids': [5, 5]}, "'battery_ids' must give distinct"),
    ({'time_remaining_statistic': 'worst'}, "'time_remaining_statistic' must be one of"),
    ({'input_url': 'udpin:127.0.0.1:0', 'input_ids': [0, 1],
      'input_namespaces': ['/a', '/b', '/c']},
     "'input_namespaces' must have one entry"),
    ({'rate_hz': 0.0}, "parameter 'rate_hz'"),
])
def test_a_bad_configuration_is_one_fatal_line_and_exit_1(
        procs: Processes, params: dict[str, Any], fatal: str) -> None:
    proc = procs.start('bridge', 'mavlink_bridge', params)
    assert proc.wait(timeout=30) == 1
    lines = [line for line in procs.log('bridge').splitlines() if 'FATAL' in line]
    assert len(lines) == 1 and fatal in lines[0], procs.log('bridge')
