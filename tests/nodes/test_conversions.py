"""Message conversions: the one place with the BatteryState sign convention."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import BatteryState

from bhm_nodes.prognosis import EodDistribution
from bhm_nodes.core.tracker import STATUS_WARN, Sample, SocEstimate
from bhm_nodes.ros import conversions as conv


def test_battery_state_current_is_negative_when_discharging() -> None:
    msg = conv.battery_state_from_sample(Sample(12.25, 22.1, 30.0, 25.0))
    assert msg.current == pytest.approx(-30.0)
    assert msg.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
    back = conv.sample_from_battery_state(msg)
    assert back.current_a == pytest.approx(30.0)
    assert back.t_s == pytest.approx(12.25)
    assert back.voltage_v == pytest.approx(22.1, abs=1e-5)   # float32 field


def test_charging_is_positive_in_ros() -> None:
    msg = BatteryState()
    msg.current = 5.0
    assert conv.sample_from_battery_state(msg).current_a == -5.0


def test_stamps_round_trip_and_are_clamped() -> None:
    t = 1_700_000_123.456789
    assert conv.time_to_s(conv.s_to_time(t)) == pytest.approx(t, abs=1e-6)
    assert conv.time_to_s(conv.s_to_time(-5.0)) == 0.0
    assert conv.s_to_time(math.inf).sec == 2 ** 31 - 1


def estimate() -> SocEstimate:
    return SocEstimate(t_s=100.5, soc=0.62, soc_std=0.01, state=np.array([0.62, 0.4]),
                       covariance=np.array([[1e-4, 2e-5], [2e-5, 3e-3]]), voltage_v=21.0,
                       current_a=20.0, voltage_pred_v=21.01, innovation_v=-0.02,
                       innovation_std_v=0.05, status=STATUS_WARN, status_message='gap')


def test_soc_estimate_message_round_trip() -> None:
    est = estimate()
    msg = conv.soc_estimate_msg(est, frame_id='b1', capacity_ah=6.0, model='thevenin',
                                estimator='ekf', state_names=('soc', 'v1_v'))
    assert msg.charge_ah == pytest.approx(0.62 * 6.0)
    assert msg.soc_lower == pytest.approx(0.60) and msg.soc_upper == pytest.approx(0.64)
    # Currents in BatteryState's sign (negative when discharging), the power with them.
    assert msg.current_a == -20.0 and msg.power_w == pytest.approx(-420.0)
    assert conv.discharge_current_a(msg) == 20.0
    assert list(msg.state_names) == ['soc', 'v1_v']
    back = conv.soc_estimate_from_msg(msg)
    assert back.covariance == pytest.approx(est.covariance)
    assert back.current_a == 20.0 and back.status == STATUS_WARN
    assert conv.soc_estimate_fields(est, 6.0)[7:9] == (msg.current_a, msg.power_w)


def test_soc_estimate_with_inconsistent_covariance_is_refused() -> None:
    msg = conv.soc_estimate_msg(estimate(), frame_id='b1', capacity_ah=6.0, model='thevenin',
                                estimator='ekf', state_names=('soc', 'v1_v'))
    msg.covariance = [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match='2 states and 3 covariance values'):
        conv.soc_estimate_from_msg(msg)


def test_output_battery_state_fills_percentage_charge_capacity() -> None:
    src = conv.battery_state_from_sample(Sample(1.0, 22.0, 10.0), frame_id='pack')
    out = conv.output_battery_state(src, estimate(), capacity_ah=6.0)
    assert out.percentage == pytest.approx(0.62)
    assert out.charge == pytest.approx(3.72) and out.capacity == pytest.approx(6.0)
    assert out.current == src.current and out.header.frame_id == 'pack'


def test_power_supply_health_follows_the_warning_level() -> None:
    src = conv.battery_state_from_sample(Sample(1.0, 22.0, 10.0), frame_id='pack')
    health = [conv.output_battery_state(src, estimate(), capacity_ah=6.0,
                                        warning_level=level).power_supply_health
              for level in (0, 1, 2)]
    assert health == [BatteryState.POWER_SUPPLY_HEALTH_GOOD,
                      BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE,
                      BatteryState.POWER_SUPPLY_HEALTH_DEAD]
    src.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_OVERHEAT   # the driver's fault
    out = conv.output_battery_state(src, estimate(), capacity_ah=6.0, warning_level=1)
    assert out.power_supply_health == BatteryState.POWER_SUPPLY_HEALTH_OVERHEAT


def test_eod_prediction_message_with_an_unreached_bound() -> None:
    pred = EodDistribution(t_s=100.0, method='voltage_sim_mean_power', criterion='voltage',
                           eod_mean_s=400.0, eod_median_s=400.0, eod_lower_s=350.0,
                           eod_upper_s=math.inf, eod_std_s=math.inf, n_simulations=3,
                           n_reached=2, reached_probability=0.9, horizon_s=3600.0,
                           bounds='sigma', bounds_probability=0.95, future_power_w=450.0)
    msg = conv.eod_prediction_msg(pred, frame_id='b1', v_eod_v=18.6, soc_floor=0.2, warning=1,
                                  warning_message='low')
    assert msg.rul_mean_s == 300.0 and msg.rul_lower_s == 250.0
    assert math.isinf(msg.rul_upper_s) and msg.horizon_reached
    assert msg.eod_mean_s == 400.0 and not hasattr(msg, 'eod_stamp')   # the EOD, once
    assert math.isnan(msg.future_current_a)
