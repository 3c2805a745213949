"""The one place that knows both ROS messages and the core's types (and the sign convention).

`sensor_msgs/BatteryState.current` is negative when discharging, and so is every current in the
bhm_msgs messages (`SocEstimate.current_a`); the core's current is positive when discharging
(docs/equations.md, Conventions). The conversion happens here, once, in each direction.
"""
from __future__ import annotations

import array
import math
from typing import Any

import numpy as np
from bhm_msgs.msg import EodPrediction as EodPredictionMsg
from bhm_msgs.msg import SocEstimate as SocEstimateMsg
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import BatteryState

from bhm_nodes.prognosis import EodDistribution
from bhm_nodes.core.tracker import STATUS_ERROR, STATUS_OK, STATUS_WARN, Sample, SocEstimate


def time_to_s(stamp: Time) -> float:
    """Seconds of a `builtin_interfaces/Time`."""
    return stamp_s(stamp.sec, stamp.nanosec)


def stamp_s(sec: int, nanosec: int) -> float:
    """Seconds of a stamp given as its two fields."""
    return float(sec) + 1e-9 * float(nanosec)


def s_to_time(t_s: float) -> Time:
    """A `builtin_interfaces/Time` for `t_s` seconds (clamped to the representable range)."""
    sec, nanosec = _sec_nanosec(t_s)
    return Time(sec=sec, nanosec=nanosec)


def _sec_nanosec(t_s: float) -> tuple[int, int]:
    """Seconds and nanoseconds of `s_to_time(t_s)`."""
    if not math.isfinite(t_s):
        t_s = 0.0 if t_s < 0 else 2.0 ** 31 - 1.0
    t_s = min(max(t_s, 0.0), 2.0 ** 31 - 1.0)
    sec = int(math.floor(t_s))
    return sec, min(int(round((t_s - sec) * 1e9)), 999_999_999)


# BatteryState's current is negative when discharging; the core's is positive: the one place
# that says so (the estimator's C sample loop takes it from here too, `fast_path_conversions`).
# A message's current times DISCHARGE_SIGN is the core's; the core's divided by it, a message's.
DISCHARGE_SIGN = -1.0


def discharge_current_a(msg: SocEstimateMsg) -> float:
    """The current of a `bhm_msgs/SocEstimate`, positive when discharging (the core's sign)."""
    return DISCHARGE_SIGN * float(msg.current_a)


def sample_from_battery_state(msg: BatteryState) -> Sample:
    """Core sample from a BatteryState: current sign flipped to discharge positive."""
    stamp = msg.header.stamp
    return sample_from_numbers(stamp.sec, stamp.nanosec, msg.voltage, msg.current,
                               msg.temperature)


def sample_from_numbers(sec: int, nanosec: int, voltage: float, current: float,
                        temperature: float) -> Sample:
    """Core sample from a BatteryState's stamp and numbers as they are (ROS current sign)."""
    return Sample(t_s=stamp_s(sec, nanosec), voltage_v=float(voltage),
                  current_a=DISCHARGE_SIGN * float(current), temperature_c=float(temperature))


def battery_state_from_sample(sample: Sample, *, frame_id: str = '') -> BatteryState:
    """BatteryState from a core sample: current sign flipped to negative when discharging."""
    msg = BatteryState()
    msg.header.stamp = s_to_time(sample.t_s)
    msg.header.frame_id = frame_id
    msg.voltage = float(sample.voltage_v)
    msg.current = -float(sample.current_a)
    msg.temperature = float(sample.temperature_c)
    msg.charge = math.nan
    msg.capacity = math.nan
    msg.design_capacity = math.nan
    msg.percentage = math.nan
    msg.power_supply_status = (BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
                               if sample.current_a > 0 else
                               BatteryState.POWER_SUPPLY_STATUS_CHARGING
                               if sample.current_a < 0 else
                               BatteryState.POWER_SUPPLY_STATUS_NOT_CHARGING)
    msg.present = True
    return msg


_STATUS_LEVEL = {STATUS_OK: DiagnosticStatus.OK, STATUS_WARN: DiagnosticStatus.WARN,
                 STATUS_ERROR: DiagnosticStatus.ERROR}


def soc_estimate_msg(est: SocEstimate, *, frame_id: str, capacity_ah: float, model: str,
                     estimator: str, state_names: tuple[str, ...],
                     out: SocEstimateMsg | None = None) -> SocEstimateMsg:
    """`bhm_msgs/SocEstimate` from a core estimate.

    Every field is set, so `out`, a message to fill instead of a new one, gives the same
    message: a node that publishes one per sample (hundreds per second) reuses one, since
    building a message costs more than filling it (publishing copies it).
    """
    # The arrays go in as array.array from their bytes, not element by element: the same
    # values as float() of each element.
    msg = SocEstimateMsg() if out is None else out
    header = msg.header
    header.stamp.sec, header.stamp.nanosec = _sec_nanosec(est.t_s)
    header.frame_id = frame_id
    (msg.soc, msg.soc_std, msg.soc_lower, msg.soc_upper, msg.charge_ah, msg.capacity_ah,
     msg.voltage_v, msg.current_a, msg.power_w, msg.voltage_pred_v, msg.innovation_v,
     msg.innovation_std_v) = soc_estimate_fields(est, capacity_ah)
    msg.state_names = list(state_names)
    msg.state = _doubles(est.state)
    msg.covariance = _doubles(est.covariance)
    msg.model = model
    msg.estimator = estimator
    msg.status = est.status
    msg.status_message = est.status_message
    return msg


def soc_estimate_fields(est: SocEstimate, capacity_ah: float) -> tuple[float, ...]:
    """The float fields of `bhm_msgs/SocEstimate` from `soc` to `innovation_std_v`, in the
    message's order (the estimator's C sample path fills its message from these too): the
    current and the power in BatteryState's sign, negative when discharging."""
    soc, soc_std, capacity = est.soc, est.soc_std, float(capacity_ah)
    current = est.current_a / DISCHARGE_SIGN
    return (soc, soc_std, min(max(soc - 2.0 * soc_std, 0.0), 1.0),
            min(max(soc + 2.0 * soc_std, 0.0), 1.0), soc * capacity, capacity, est.voltage_v,
            current, est.voltage_v * current, est.voltage_pred_v, est.innovation_v,
            est.innovation_std_v)


def _doubles(values: Any) -> array.array[float]:
    """A float64 `array.array` of `values` flattened (a message's `float64[]` field)."""
    return array.array('d', np.ascontiguousarray(values, dtype=np.float64).tobytes())


def soc_estimate_from_msg(msg: SocEstimateMsg) -> SocEstimate:
    """Core estimate from a `bhm_msgs/SocEstimate` (as the prognoser receives it)."""
    stamp = msg.header.stamp
    return soc_estimate_from_numbers(
        stamp.sec, stamp.nanosec, msg.soc, msg.soc_std, msg.voltage_v, msg.current_a,
        msg.voltage_pred_v, msg.innovation_v, msg.innovation_std_v, msg.status,
        msg.status_message, msg.state, msg.covariance)


def soc_estimate_from_numbers(sec: int, nanosec: int, soc: float, soc_std: float,
                              voltage_v: float, current_a: float,
                              voltage_pred_v: float, innovation_v: float,
                              innovation_std_v: float, status: int, status_message: str,
                              state: Any, covariance: Any) -> SocEstimate:
    """Core estimate from the fields of a `bhm_msgs/SocEstimate` (the prognoser's C intake
    passes them so; `current_a` in the message's sign); ValueError if the covariance does not
    fit the state."""
    n = len(state)
    cov = np.asarray(covariance, dtype=float)
    if n == 0 or cov.size != n * n:
        text = f'SocEstimate has {n} states and {cov.size} covariance values (expected n and n^2)'
        raise ValueError(text)
    return SocEstimate(
        t_s=stamp_s(sec, nanosec), soc=float(soc), soc_std=float(soc_std),
        state=np.asarray(state, dtype=float), covariance=cov.reshape(n, n),
        voltage_v=float(voltage_v), current_a=DISCHARGE_SIGN * float(current_a),
        voltage_pred_v=float(voltage_pred_v), innovation_v=float(innovation_v),
        innovation_std_v=float(innovation_std_v), status=int(status),
        status_message=str(status_message))


def power_supply_health(warning_level: int, source_health: int) -> int:
    """`power_supply_health` for a warning level (0 ok, 1 low, 2 critical).

    A fault the battery's own driver reports (overheat, cold, over-voltage, ...) is kept. Otherwise
    ok is GOOD, critical is DEAD (land now), and low is UNSPEC_FAILURE: BatteryState has no "low"
    value, and a consumer that knows only standard messages must still see that the battery
    needs attention.
    """
    if source_health not in (BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN,
                             BatteryState.POWER_SUPPLY_HEALTH_GOOD):
        return source_health
    if warning_level >= 2:
        return BatteryState.POWER_SUPPLY_HEALTH_DEAD
    if warning_level == 1:
        return BatteryState.POWER_SUPPLY_HEALTH_UNSPEC_FAILURE
    return BatteryState.POWER_SUPPLY_HEALTH_GOOD


WARNING_LEVELS = 3   # ok, low, critical


def fast_path_conversions() -> tuple[bytes, float]:
    """What the estimator's C sample loop needs of this module: `power_supply_health` as a
    table (byte `level * 256 + source_health`, for the warning levels 0..2 and every source
    health), and the sign that turns a BatteryState current into a discharge current."""
    table = bytes(power_supply_health(level, source) for level in range(WARNING_LEVELS)
                  for source in range(256))
    return table, DISCHARGE_SIGN


def output_battery_state(source: BatteryState, est: SocEstimate, *,
                         capacity_ah: float, warning_level: int = 0,
                         out: BatteryState | None = None) -> BatteryState:
    """The input BatteryState with percentage, charge and capacity from the estimate, and the
    health from the warning level (`power_supply_health`).

    Every field is set: `out`, a message to fill instead of a new one, gives the same message
    (see `soc_estimate_msg`).
    """
    # Field by field rather than by name through getattr/setattr: this runs for every sample.
    msg = BatteryState() if out is None else out
    msg.header = source.header
    msg.voltage = source.voltage
    msg.temperature = source.temperature
    msg.current = source.current
    msg.design_capacity = source.design_capacity
    msg.power_supply_status = source.power_supply_status
    msg.power_supply_technology = source.power_supply_technology
    msg.present = source.present
    msg.cell_voltage = source.cell_voltage
    msg.cell_temperature = source.cell_temperature
    msg.location = source.location
    msg.serial_number = source.serial_number
    (msg.percentage, msg.capacity, msg.charge, msg.design_capacity,
     msg.power_supply_health) = battery_state_fields(
        est, capacity_ah=capacity_ah, warning_level=warning_level,
        source_health=source.power_supply_health, source_design_capacity=source.design_capacity)
    return msg


def battery_state_fields(est: SocEstimate, *, capacity_ah: float, warning_level: int,
                         source_health: int, source_design_capacity: float
                         ) -> tuple[float, float, float, float, int]:
    """What the output BatteryState changes of its source: `(percentage, capacity, charge,
    design_capacity, power_supply_health)` (the design capacity is the source's unless NaN)."""
    design = (float(capacity_ah) if math.isnan(source_design_capacity)
              else float(source_design_capacity))
    return (float(est.soc), float(capacity_ah), float(est.soc * capacity_ah), design,
            power_supply_health(warning_level, source_health))


def eod_prediction_msg(pred: EodDistribution, *, frame_id: str, v_eod_v: float, soc_floor: float,
                       warning: int = 0, warning_message: str = '') -> EodPredictionMsg:
    """`bhm_msgs/EodPrediction` from a core prediction; unreached bounds are +inf."""
    msg = EodPredictionMsg()
    msg.header.stamp = s_to_time(pred.t_s)
    msg.header.frame_id = frame_id
    msg.method = pred.method
    msg.criterion = pred.criterion
    msg.eod_mean_s = pred.eod_mean_s
    msg.eod_median_s = pred.eod_median_s
    msg.eod_lower_s = pred.eod_lower_s
    msg.eod_upper_s = pred.eod_upper_s
    msg.rul_mean_s = pred.eod_mean_s - pred.t_s
    msg.rul_median_s = pred.eod_median_s - pred.t_s
    msg.rul_lower_s = pred.eod_lower_s - pred.t_s
    msg.rul_upper_s = pred.eod_upper_s - pred.t_s
    msg.bounds_probability = pred.bounds_probability
    msg.n_simulations = pred.n_simulations
    msg.n_reached = pred.n_reached
    msg.horizon_reached = pred.horizon_reached
    msg.horizon_s = pred.horizon_s
    msg.v_eod_v = float(v_eod_v)
    msg.soc_floor = float(soc_floor)
    msg.future_power_w = pred.future_power_w
    msg.future_current_a = pred.future_current_a
    msg.warning = warning
    msg.warning_message = warning_message
    return msg


def diagnostic_status(*, name: str, hardware_id: str, status: int, message: str,
                      values: dict[str, str]) -> DiagnosticStatus:
    """A DiagnosticStatus at the level of core `status` (STATUS_OK/WARN/ERROR), with values."""
    msg = DiagnosticStatus()
    msg.level = _STATUS_LEVEL[status]
    msg.name = name
    msg.hardware_id = hardware_id
    msg.message = message
    msg.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return msg
