"""Writing simulated flights: a rosbag2 (MCAP) with the sensor and the truth, or a CSV recording.

The bag holds `/battery/state` (what the sensor measured) and `/truth/battery_state` (the truth,
`percentage` = true SOC), both `sensor_msgs/BatteryState` with the ROS sign convention (negative
current = discharging), stamped `START_NS` + the flight time. `sensor_replay` plays it and
`bhm_nodes.recordings.recording.read_recording` reads it back. The CSV has the recording columns (docs/formats.md:
`time_s, voltage_v, current_a` discharge positive, `temperature_c`, `soc_true`) and the true
voltage and current as extra columns, which the readers ignore. Uses rosbags, no ROS.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.rosbag2 import StoragePlugin, Writer

from bhm_nodes.recordings.recording import BATTERY_STATE, DEFAULT_TOPIC, TRUTH_TOPIC, typestore

FloatArray = NDArray[np.float64]

START_NS = 1_700_000_000_000_000_000      # 2023-11-14: the stamp of the flight's t = 0
TECHNOLOGIES = ('lipo', 'lion')
CSV_COLUMNS = ('time_s', 'voltage_v', 'current_a', 'temperature_c', 'soc_true',
               'voltage_true_v', 'current_true_a')


@dataclass(frozen=True)
class SimulatedRecording:
    """A simulated flight at the sensor's samples; currents discharge positive, pack level.

    `voltage_v`, `current_a` are measured (noise, bias); `voltage_true_v`, `current_true_a`,
    `soc_true` are the truth; `temperature_c` is the battery's (reported on both topics).
    """

    time_s: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    voltage_true_v: FloatArray
    current_true_a: FloatArray
    soc_true: FloatArray
    temperature_c: FloatArray
    capacity_ah: float

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for name in ('voltage_v', 'current_a', 'voltage_true_v', 'current_true_a', 'soc_true',
                     'temperature_c'):
            if len(getattr(self, name)) != n:
                msg = f'{name} has {len(getattr(self, name))} values, time_s has {n}'
                raise ValueError(msg)
        if n == 0:
            msg = 'a simulated recording needs at least one sample'
            raise ValueError(msg)


def battery_state(store: Any, t_s: float, voltage_v: float, current_a: float,
                  percentage: float, capacity_ah: float, *, temperature_c: float = 25.0,
                  technology: str = 'lipo') -> Any:
    """A `sensor_msgs/BatteryState` (rosbags class); `current_a` is discharge positive."""
    types = store.types
    sec = int(np.floor(t_s))
    stamp = types['builtin_interfaces/msg/Time'](sec=sec, nanosec=int(round((t_s - sec) * 1e9)))
    header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='battery')
    cls = types[BATTERY_STATE]
    tech = (cls.POWER_SUPPLY_TECHNOLOGY_LIPO if technology == 'lipo'
            else cls.POWER_SUPPLY_TECHNOLOGY_LION)
    return cls(
        header=header, voltage=float(voltage_v), temperature=float(temperature_c),
        current=-float(current_a), charge=float('nan'), capacity=float('nan'),
        design_capacity=float(capacity_ah), percentage=float(percentage),
        power_supply_status=cls.POWER_SUPPLY_STATUS_DISCHARGING,
        power_supply_health=cls.POWER_SUPPLY_HEALTH_UNKNOWN, power_supply_technology=tech,
        present=True, cell_voltage=np.zeros(0, dtype=np.float32),
        cell_temperature=np.zeros(0, dtype=np.float32), location='main', serial_number='')


def write_bag(output: Path, rec: SimulatedRecording, *, technology: str = 'lipo') -> None:
    """Write `/battery/state` and `/truth/battery_state` to a new MCAP bag directory."""
    if technology not in TECHNOLOGIES:
        msg = f'technology must be one of {TECHNOLOGIES}, got {technology!r}'
        raise ValueError(msg)
    store = typestore()
    with Writer(output, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        sensor = writer.add_connection(DEFAULT_TOPIC, BATTERY_STATE, typestore=store)
        truth = writer.add_connection(TRUTH_TOPIC, BATTERY_STATE, typestore=store)
        for k, t in enumerate(rec.time_s):
            stamp_ns = START_NS + int(round(t * 1e9))
            t_abs = stamp_ns * 1e-9
            options = {'temperature_c': rec.temperature_c[k], 'technology': technology}
            msg = battery_state(store, t_abs, rec.voltage_v[k], rec.current_a[k],
                                float('nan'), rec.capacity_ah, **options)
            writer.write(sensor, stamp_ns, store.serialize_cdr(msg, BATTERY_STATE))
            msg = battery_state(store, t_abs, rec.voltage_true_v[k], rec.current_true_a[k],
                                rec.soc_true[k], rec.capacity_ah, **options)
            writer.write(truth, stamp_ns, store.serialize_cdr(msg, BATTERY_STATE))


def write_csv(output: Path, rec: SimulatedRecording) -> None:
    """Write the CSV recording (current discharge positive) with the truth as extra columns."""
    columns = (rec.time_s, rec.voltage_v, rec.current_a, rec.temperature_c, rec.soc_true,
               rec.voltage_true_v, rec.current_true_a)
    formats = ('{:.4f}', '{:.5f}', '{:.5f}', '{:.3f}', '{:.7f}', '{:.5f}', '{:.5f}')
    with output.open('w', newline='', encoding='utf-8') as handle:
        out = csv.writer(handle)
        out.writerow(CSV_COLUMNS)
        for row in zip(*columns):
            out.writerow([f.format(float(v)) for f, v in zip(formats, row)])
