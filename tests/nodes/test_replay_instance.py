"""`sensor_replay` on flight logs: the `instance` parameter picks the battery of a ULog or a
DataFlash log; the messages are BatteryState in the ROS sign, stamped with the log's boot time;
a wrong instance ends the node at start-up with the reason."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy

from bhm_nodes.recordings.recording import RecordingError
from bhm_nodes.ros.common import ConfigError
from tests.unit.test_flight_logs import BOOT_S, f32, flight, two_battery_ulog, write_bin


def replay(path: Path, *params: str) -> list[Any]:
    """Build the node with `params`, return the messages it would publish."""
    from bhm_nodes.ros.sensor_replay import SensorReplay

    args = ['test', '--ros-args', '-p', f'file:={path}']
    for p in params:
        args += ['-p', p]
    rclpy.init(args=args)
    try:
        node = SensorReplay()
        try:
            return list(node.items())
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_instance_picks_the_battery_of_a_ulog_and_a_dataflash_log(private_ros: None,
                                                                  tmp_path: Path) -> None:
    f = flight()
    ulog, _ = two_battery_ulog(tmp_path / 'f.ulg')
    binlog = write_bin(tmp_path / 'f.bin', {
        0: {'t_s': f['t_s'] + BOOT_S, 'voltage_v': f['voltage_v'], 'current_a': f['current_a']},
        2: {'t_s': f['t_s'] + BOOT_S, 'voltage_v': f['voltage_v'] - 1.0,
            'current_a': 0.25 * f['current_a']}})
    for path, instance, volts, amps in ((ulog, 1, f['voltage_v'] - 0.5, 0.5 * f['current_a']),
                                        (binlog, 2, f['voltage_v'] - 1.0,
                                         0.25 * f['current_a'])):
        items = replay(path, f'instance:={instance}')
        assert [kind for _, kind, _ in items] == ['state'] * 300
        msgs = [m for _, _, m in items]
        assert [m.voltage for m in msgs] == pytest.approx(f32(volts).tolist(), abs=1e-5)
        # BatteryState: negative while discharging.
        assert [m.current for m in msgs] == pytest.approx((-amps).tolist(), rel=1e-5)
        stamp = msgs[0].header.stamp
        assert stamp.sec + 1e-9 * stamp.nanosec == pytest.approx(BOOT_S, abs=1e-6)
        assert items[0][0] == pytest.approx(BOOT_S, abs=1e-6)
    assert np.isclose(replay(ulog)[0][2].voltage, f['voltage_v'][0], atol=1e-5)


def test_a_wrong_instance_is_refused_at_start_up(private_ros: None, tmp_path: Path) -> None:
    ulog, _ = two_battery_ulog(tmp_path / 'f.ulg')
    with pytest.raises(RecordingError, match=r'no battery_status instance 5; the log has '
                                             r'instance 0 \(battery id 1\), instance 1'):
        replay(ulog, 'instance:=5')
    with pytest.raises(ConfigError, match=r"parameter 'instance'"):
        replay(ulog, 'instance:=-1')          # the descriptor's range: an integer >= 0
    csv_file = tmp_path / 'f.csv'
    csv_file.write_text('time_s,voltage_v,current_a\n0,24,2\n0.1,24,2\n')
    with pytest.raises(ConfigError, match=r"parameter 'instance' \(1\) selects a battery in a "
                                          r'flight log'):
        replay(csv_file, 'instance:=1')
    assert len(replay(csv_file)) == 2
