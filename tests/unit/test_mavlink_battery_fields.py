"""bhm_nodes.mavlink.battery_fields: BATTERY_STATUS fields round trip through a real pymavlink encoder
and parser, edge values, and no ROS import."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bhm_nodes.mavlink import battery_fields as mav


def round_trip(report: mav.BatteryReport) -> mav.BatteryReading:
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    data = sender.battery_status_encode(**mav.battery_status_fields(report)).pack(sender)
    (msg,) = mavlink2.MAVLink(None).parse_buffer(data)
    return mav.reading_from_battery_status(msg.to_dict())


@pytest.mark.parametrize('cells', [(), (3.71, 3.72, 3.73, 3.74, 3.75, 3.76),
                                   tuple(3.5 + 0.01 * k for k in range(14))])
def test_round_trip_keeps_the_numbers_to_their_resolution(cells: tuple[float, ...]) -> None:
    voltage = sum(cells) if cells else 22.2
    back = round_trip(mav.BatteryReport(battery_id=11, soc=0.734, time_remaining_s=612.9,
                                        voltage_v=voltage, discharge_current_a=-3.21,
                                        temperature_c=-5.5, cell_voltages_v=cells))
    assert back.battery_id == 11 and back.voltage_v == pytest.approx(voltage, abs=1e-3 * 14)
    assert back.cell_voltages_v == pytest.approx(cells, abs=5e-4)
    assert back.discharge_current_a == pytest.approx(-3.21)
    assert back.temperature_c == pytest.approx(-5.5) and back.remaining == pytest.approx(0.73)
    assert back.time_remaining_s == 612.0 and back.charging   # negative current, no warning


def test_a_pack_above_65_v_is_carried_into_the_next_cells() -> None:
    assert mav.voltage_fields(150.0)[0][:4] == [65534, 65534, 150000 - 2 * 65534, 65535]
    back = round_trip(mav.BatteryReport(battery_id=0, soc=0.5, time_remaining_s=math.nan,
                                        voltage_v=150.0, discharge_current_a=math.nan))
    assert back.voltage_v == pytest.approx(150.0) and back.cell_voltages_v == ()
    assert math.isnan(back.discharge_current_a) and math.isnan(back.time_remaining_s)


def test_unknowns_and_limits() -> None:
    assert [mav.battery_remaining_pct(s) for s in (math.nan, -0.2, 0.004, 0.995, 1.7)] == [
        -1, 0, 0, 100, 100]
    assert mav.time_remaining_s(math.inf, horizon_s=3600.0, age_s=100.0) == 3500.0
    assert mav.time_remaining_s(50.0, age_s=80.0) == 0.0
    assert [mav.time_remaining_field(t) for t in (math.nan, 0.0, 0.4, 99.9, math.inf)] == [
        0, 1, 1, 99, 2**31 - 1]
    assert [mav.current_field_ca(i) for i in (math.nan, -0.01, 1000.0, -1000.0)] == [
        -1, 0, 32767, -32768]
    assert mav.temperature_field_cdeg(math.inf) == 32767
    assert mav.voltage_fields(math.nan) == ([65535] * 10, [0] * 4)
    with pytest.raises(ValueError, match='battery id must be within 0..254, got 255'):
        mav.BatteryReport(battery_id=255, soc=0.5, time_remaining_s=1.0, voltage_v=1.0,
                          discharge_current_a=1.0)
    with pytest.raises(ValueError, match='has no voltage'):
        mav.reading_from_battery_status({'id': 3, 'voltages': [65535] * 10,
                                         'voltages_ext': [0] * 4, 'current_battery': -1,
                                         'temperature': 0, 'battery_remaining': -1, 'type': 0})
    # PX4 v1.13/v1.14 fill voltages_ext with UINT16_MAX: no cells there.
    assert mav.cells_from_fields([4000, 4000] + [65535] * 8, [65535] * 4) == (4.0, 4.0)


def test_imports_no_ros() -> None:
    code = ('import sys, bhm_nodes.mavlink.battery_fields, bhm_nodes.mavlink.link\n'
            "print(','.join(m for m in sys.modules if m.split('.')[0] == 'rclpy'"
            " or m.split('.')[0].endswith('_msgs')))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ''
