"""BATTERY_STATUS and SYS_STATUS fields <-> the battery monitor's numbers (no ROS, no pymavlink).

Out: `battery_status_fields(report)` gives the keyword arguments of pymavlink's
`battery_status_encode` for one battery's estimate (`BatteryReport`). In:
`reading_from_battery_status(fields)` and `reading_from_sys_status(fields)` turn the fields of a
received message (a mapping, e.g. pymavlink's `msg.to_dict()`) into a `BatteryReading`.

MAVLink's units and "unknown" values (common.xml): voltages in mV, UINT16_MAX for a cell that is
not there; a pack voltage with no cell voltages goes in cell 0 (over 65.534 V: 65534 there and
the rest in the next cells); `voltages_ext` (cells 11-14) uses 0 for "not there" (so MAVLink 2 can
truncate it); current in cA, positive when discharging, -1 unknown; temperature in cdegC,
INT16_MAX unknown; `battery_remaining` in %, -1 unknown; `time_remaining` in s, 0 unknown.
Here NaN is "unknown" on the side of the numbers, and currents are positive when discharging
(the core's convention; ROS's BatteryState is the opposite, which is the node's business).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

UINT16_UNKNOWN = 0xFFFF           # a cell voltage (voltages[]) or SYS_STATUS voltage not there
CELL_CARRY_MV = 0xFFFE            # 65.534 V in a cell: the next cell carries the rest
INT16_UNKNOWN = 0x7FFF            # temperature unknown
INT16_MIN = -0x8000
INT32_MAX = 0x7FFFFFFF
CURRENT_UNKNOWN = -1              # current_battery (cA), current_consumed, energy_consumed
REMAINING_UNKNOWN = -1            # battery_remaining (%)
TIME_UNKNOWN = 0                  # time_remaining (s)
N_CELLS = 10                      # voltages[]
N_CELLS_EXT = 4                   # voltages_ext[]

# MAV_BATTERY_FUNCTION, MAV_BATTERY_TYPE, MAV_BATTERY_CHARGE_STATE, MAV_BATTERY_FAULT (common.xml)
FUNCTION_ALL = 1
TYPES = {0: 'unknown', 1: 'lipo', 2: 'life', 3: 'lion', 4: 'nimh'}
TYPE_IDS = {name: number for number, name in TYPES.items()}
CHARGE_UNDEFINED, CHARGE_OK, CHARGE_LOW, CHARGE_CRITICAL = 0, 1, 2, 3
CHARGE_EMERGENCY, CHARGE_FAILED, CHARGE_UNHEALTHY, CHARGE_CHARGING = 4, 5, 6, 7
FAULT_OVER_TEMPERATURE, FAULT_UNDER_TEMPERATURE = 16, 32
FAULTS_FAILURE = 1 | 2 | 4 | 8 | 64 | 128 | 256   # deep discharge, spikes, cell, current, config


@dataclass(frozen=True)
class BatteryReport:
    """One battery's state to send, in SI units; NaN where unknown.

    `time_remaining_s` is the remaining useful life already brought to the time of `soc` (see
    `time_remaining_s`); `warning_level` is 0 ok, 1 low, 2 critical, -1 unknown.
    """

    battery_id: int
    soc: float
    time_remaining_s: float
    voltage_v: float
    discharge_current_a: float
    temperature_c: float = math.nan
    cell_voltages_v: tuple[float, ...] = ()
    warning_level: int = -1
    technology: str = 'unknown'

    def __post_init__(self) -> None:
        if not 0 <= self.battery_id <= 254:
            msg = f'MAVLink battery id must be within 0..254, got {self.battery_id}'
            raise ValueError(msg)
        if self.technology not in TYPE_IDS:
            msg = f'technology must be one of {tuple(TYPE_IDS)}, got {self.technology!r}'
            raise ValueError(msg)


@dataclass(frozen=True)
class BatteryReading:
    """One battery's numbers from an autopilot's message; NaN where the message says unknown.

    `voltage_v` is the pack voltage (the cells added up); `cell_voltages_v` the cells when the
    message has them one by one (empty when it carries only the pack voltage).
    `health` is 'unknown', 'overheat', 'cold' or 'failure' (from the fault bits and charge state).
    """

    battery_id: int
    voltage_v: float
    discharge_current_a: float
    temperature_c: float
    remaining: float
    cell_voltages_v: tuple[float, ...] = ()
    time_remaining_s: float = math.nan
    charging: bool = False
    technology: str = 'unknown'
    health: str = 'unknown'
    source: str = 'BATTERY_STATUS'


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def battery_remaining_pct(soc: float) -> int:
    """`battery_remaining` (%) of a SOC fraction: rounded, within 0..100; -1 if unknown."""
    if not _finite(soc):
        return REMAINING_UNKNOWN
    return int(min(max(round(100.0 * soc), 0), 100))


def time_remaining_s(rul_s: float, *, horizon_s: float = math.inf, age_s: float = 0.0) -> float:
    """The remaining time to send: a prediction's RUL `rul_s`, made `age_s` seconds (of stamps)
    before the estimate it goes out with, counted down by that age, never below 0.

    An RUL of +inf (the discharge did not end within the prediction's horizon) is at least the
    horizon: `horizon_s`, counted down the same way (+inf stays +inf if the horizon is unknown).
    NaN stays NaN (unknown).
    """
    if math.isnan(rul_s):
        return math.nan
    age = max(age_s, 0.0) if _finite(age_s) else 0.0
    if math.isinf(rul_s):
        if rul_s < 0:
            return 0.0
        rul_s = horizon_s
    return max(rul_s - age, 0.0)


def time_remaining_field(remaining_s: float) -> int:
    """`time_remaining` (s, int32) of a remaining time: rounded down (the cautious side), at least
    1 s when known (0 means unknown), 0 if unknown."""
    if math.isnan(remaining_s):
        return TIME_UNKNOWN
    if math.isinf(remaining_s):
        return INT32_MAX if remaining_s > 0 else 1
    return int(min(max(math.floor(remaining_s), 1), INT32_MAX))


def current_field_ca(discharge_current_a: float) -> int:
    """`current_battery` (cA, int16, positive when discharging) of a current; -1 if unknown.

    A measured current that rounds to -1 cA (10 mA of charge) is sent as 0, which -1 would
    otherwise claim as "not measured"."""
    if not _finite(discharge_current_a):
        return CURRENT_UNKNOWN
    ca = int(min(max(round(100.0 * discharge_current_a), INT16_MIN), INT16_UNKNOWN))
    return 0 if ca == CURRENT_UNKNOWN else ca


def temperature_field_cdeg(temperature_c: float) -> int:
    """`temperature` (cdegC, int16) of a temperature; INT16_MAX if unknown."""
    if not _finite(temperature_c):
        return INT16_UNKNOWN
    return int(min(max(round(100.0 * temperature_c), INT16_MIN), INT16_UNKNOWN - 1))


def _mv(volts: float) -> int:
    return int(min(max(round(1000.0 * volts), 0), CELL_CARRY_MV - 1))


def voltage_fields(voltage_v: float, cell_voltages_v: tuple[float, ...] = ()
                   ) -> tuple[list[int], list[int]]:
    """`(voltages, voltages_ext)` in mV: the cells when all are known and there are 2 to 14 of
    them, else the pack voltage in cell 0 (carried on into the next cells above 65.534 V);
    every cell unknown if the pack voltage is unknown too."""
    voltages = [UINT16_UNKNOWN] * N_CELLS
    ext = [0] * N_CELLS_EXT
    cells = tuple(cell_voltages_v)
    if 2 <= len(cells) <= N_CELLS + N_CELLS_EXT and all(_finite(c) and c >= 0 for c in cells):
        for k, cell in enumerate(cells):
            if k < N_CELLS:
                voltages[k] = _mv(cell)
            else:
                ext[k - N_CELLS] = max(_mv(cell), 1)   # 0 would say "no cell"
        return voltages, ext
    if not _finite(voltage_v) or voltage_v < 0:
        return voltages, ext
    total_mv = int(round(1000.0 * voltage_v))
    for k in range(N_CELLS):
        if total_mv <= CELL_CARRY_MV - 1 or k == N_CELLS - 1:
            voltages[k] = min(total_mv, CELL_CARRY_MV - 1)
            break
        voltages[k] = CELL_CARRY_MV
        total_mv -= CELL_CARRY_MV
    return voltages, ext


def charge_state(warning_level: int, discharge_current_a: float) -> int:
    """MAV_BATTERY_CHARGE_STATE of a warning level (0 ok, 1 low, 2 critical, -1 unknown); a
    battery taking charge is CHARGING."""
    if _finite(discharge_current_a) and discharge_current_a < 0 and warning_level <= 0:
        return CHARGE_CHARGING
    return {0: CHARGE_OK, 1: CHARGE_LOW, 2: CHARGE_CRITICAL}.get(warning_level, CHARGE_UNDEFINED)


def battery_status_fields(report: BatteryReport) -> dict[str, Any]:
    """The keyword arguments of pymavlink's `battery_status_encode` for `report`.

    Consumed charge and energy are -1 (not provided): the estimator estimates the charge left,
    not what was drawn since some start."""
    voltages, ext = voltage_fields(report.voltage_v, report.cell_voltages_v)
    return {
        'id': report.battery_id,
        'battery_function': FUNCTION_ALL,
        'type': TYPE_IDS[report.technology],
        'temperature': temperature_field_cdeg(report.temperature_c),
        'voltages': voltages,
        'current_battery': current_field_ca(report.discharge_current_a),
        'current_consumed': CURRENT_UNKNOWN,
        'energy_consumed': CURRENT_UNKNOWN,
        'battery_remaining': battery_remaining_pct(report.soc),
        'time_remaining': time_remaining_field(report.time_remaining_s),
        'charge_state': charge_state(report.warning_level, report.discharge_current_a),
        'voltages_ext': ext,
        'mode': 0,
        'fault_bitmask': 0,
    }


def cells_from_fields(voltages: Any, voltages_ext: Any = ()) -> tuple[float, ...]:
    """The voltages (V) in `voltages` and `voltages_ext`, a 65534 carried into the next value;
    `voltages` ends at its first UINT16_MAX, `voltages_ext` at its first 0 or UINT16_MAX (PX4
    v1.13 and v1.14 fill it with UINT16_MAX)."""
    out: list[float] = []
    carry_mv = 0
    for k, mv in enumerate(list(voltages) + list(voltages_ext)):
        mv = int(mv)
        if mv == UINT16_UNKNOWN or (k >= N_CELLS and mv == 0):
            break
        if mv == CELL_CARRY_MV:
            carry_mv += mv
            continue
        out.append((carry_mv + mv) / 1000.0)
        carry_mv = 0
    return tuple(out)


def _health(charge: int, faults: int) -> str:
    if faults & FAULT_OVER_TEMPERATURE:
        return 'overheat'
    if faults & FAULT_UNDER_TEMPERATURE:
        return 'cold'
    if faults & FAULTS_FAILURE or charge in (CHARGE_FAILED, CHARGE_UNHEALTHY):
        return 'failure'
    return 'unknown'


def reading_from_battery_status(fields: Mapping[str, Any]) -> BatteryReading:
    """A reading from the fields of a BATTERY_STATUS; ValueError if it has no voltage."""
    cells = cells_from_fields(fields['voltages'], fields.get('voltages_ext', ()))
    if not cells:
        msg = f'BATTERY_STATUS of battery {fields["id"]} has no voltage (voltages[0] unknown)'
        raise ValueError(msg)
    current = int(fields['current_battery'])
    temperature = int(fields['temperature'])
    remaining = int(fields['battery_remaining'])
    time_left = int(fields.get('time_remaining', 0))
    charge = int(fields.get('charge_state', CHARGE_UNDEFINED))
    return BatteryReading(
        battery_id=int(fields['id']), voltage_v=math.fsum(cells),
        discharge_current_a=math.nan if current == CURRENT_UNKNOWN else current / 100.0,
        temperature_c=math.nan if temperature == INT16_UNKNOWN else temperature / 100.0,
        remaining=math.nan if not 0 <= remaining <= 100 else remaining / 100.0,
        cell_voltages_v=cells if len(cells) > 1 else (),
        time_remaining_s=math.nan if time_left <= 0 else float(time_left),
        charging=charge == CHARGE_CHARGING, technology=TYPES.get(int(fields['type']), 'unknown'),
        health=_health(charge, int(fields.get('fault_bitmask', 0))))


def reading_from_sys_status(fields: Mapping[str, Any]) -> BatteryReading:
    """A reading of battery 0 from the fields of a SYS_STATUS; ValueError if it has no voltage
    (an autopilot with no battery monitor sends UINT16_MAX)."""
    mv = int(fields['voltage_battery'])
    if mv == UINT16_UNKNOWN:
        raise ValueError('SYS_STATUS has no battery voltage (UINT16_MAX)')
    current = int(fields['current_battery'])
    remaining = int(fields['battery_remaining'])
    return BatteryReading(
        battery_id=0, voltage_v=mv / 1000.0,
        discharge_current_a=math.nan if current == CURRENT_UNKNOWN else current / 100.0,
        temperature_c=math.nan,
        remaining=math.nan if not 0 <= remaining <= 100 else remaining / 100.0,
        source='SYS_STATUS')
