"""Make the shipped sample bag: a simulated drone flight on the packaged 6S pack
(battery_paper000_6s.yaml), to the cut-off.

The truth is `bhm_nodes.sim.truth` (two SOC-dependent RC branches, a Butler-Volmer overpotential,
a perturbed OCV and 3 % less capacity than nominal), never the estimator's own model. The flight
is a 4.2 kg quadrotor: take-off and climb, hover, cruise legs at different speeds with a
payload drop, all with turbulence, repeated until the loaded voltage reaches the cut-off.
The sensor adds Gaussian noise to voltage and current and a small current bias.

    python -m bhm_nodes.tools.make_sample_bag --output bags/sample_flight
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import yaml

from bhm_nodes.core.battery import load_battery
from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.sim.flight import Multirotor, power_profile
from bhm_nodes.sim.output import SimulatedRecording, write_bag as write_simulated_bag
from bhm_nodes.sim.truth import TruthCell, simulate_power
from bhm_nodes.tools.cli import make_parser

SIM_DT_S = 0.02
SENSOR_DT_S = 0.1


def flight_legs(drone: Multirotor) -> list[tuple[float, float]]:
    """The mission: (duration s, power W) legs; the last one is flown until the cut-off."""
    payload = 0.8
    return [
        (5.0, 30.0),                                        # armed on the ground
        (25.0, drone.climb_power_w(2.0, payload)),          # take-off, climb to 50 m
        (15.0, drone.hover_power_w(payload)),
        (120.0, drone.cruise_power_w(12.0, payload)),       # out at 12 m/s with the payload
        (20.0, drone.hover_power_w(payload)),               # drop
        (15.0, drone.climb_power_w(1.0)),
        (140.0, drone.cruise_power_w(15.0)),                # back faster, lighter
        (30.0, drone.hover_power_w()),
        (60.0, drone.cruise_power_w(8.0)),                  # survey loop
        (2000.0, drone.hover_power_w()),                    # loiter until the cut-off
    ]


def simulate(seed: int = 7) -> dict[str, np.ndarray]:
    """Simulate the flight and the sensor; return sensor-rate arrays and the truth."""
    rng = np.random.default_rng(seed)
    battery = load_battery(packaged_battery_file())
    cell = TruthCell(ocv=battery.model.ocv, capacity_ah=0.97 * battery.capacity_ah,
                     series=battery.series, initial_soc=0.98)
    drone = Multirotor()
    power = power_profile(flight_legs(drone), SIM_DT_S, total_s=3000.0, rng=rng)
    truth = simulate_power(cell, power, SIM_DT_S)
    # Simulate well past the cut-off, then end the recording one second after the first
    # *measured* voltage at or below it (the true EOD is defined on the measurement).
    step = int(round(SENSOR_DT_S / SIM_DT_S))
    idx = np.arange(step - 1, len(truth['t_s']), step)
    n = len(idx)
    # Average the fine current over each sensor period (a sensor's anti-alias filter).
    current = truth['current_a'][:n * step].reshape(n, step).mean(axis=1)
    voltage = truth['voltage_v'][idx] + rng.normal(0.0, 0.02, n)
    measured_current = current + 0.15 + rng.normal(0.0, 0.25, n)
    below = np.flatnonzero(voltage <= battery.v_eod_v)
    if not below.size:
        msg = 'the simulated flight never reached the cut-off: lengthen the last leg'
        raise RuntimeError(msg)
    end = below[0] + int(round(1.0 / SENSOR_DT_S)) + 1
    idx, current, voltage, measured_current = (
        idx[:end], current[:end], voltage[:end], measured_current[:end])
    return {
        't_s': truth['t_s'][idx],
        'voltage_v': voltage,
        'current_a': measured_current,
        'soc_true': truth['soc'][idx],
        'voltage_true_v': truth['voltage_v'][idx],
        'current_true_a': current,
        'v_eod_v': np.array(battery.v_eod_v),
        'capacity_ah': np.array(battery.capacity_ah),
    }


def write_bag(output: Path, data: dict[str, np.ndarray]) -> None:
    """Write `battery/state` and `truth/battery_state` to an MCAP bag directory (replaced)."""
    if output.exists():
        shutil.rmtree(output)
    n = len(data['t_s'])
    recording = SimulatedRecording(
        time_s=data['t_s'], voltage_v=data['voltage_v'], current_a=data['current_a'],
        voltage_true_v=data['voltage_true_v'], current_true_a=data['current_true_a'],
        soc_true=data['soc_true'], temperature_c=np.full(n, 25.0),
        capacity_ah=float(data['capacity_ah']))
    write_simulated_bag(output, recording, technology='lipo')


def write_plan(path: Path, drone: Multirotor) -> None:
    """The mission as a flight plan (what the pilot planned: no turbulence, no ramps)."""
    names = ['armed', 'takeoff_climb', 'hover', 'cruise_out_payload', 'drop', 'climb',
             'cruise_back', 'hover', 'survey', 'loiter']
    legs = [{'name': n, 'duration_s': d, 'power_w': round(p, 1)}
            for n, (d, p) in zip(names, flight_legs(drone))]
    plan = {'name': 'sample_flight', 'source': 'bhm_nodes/tools/make_sample_bag.py flight_legs(), '
            'the mission flown in bags/sample_flight (written by make bags)',
            'uncertainty': 0.1, 'after_last_leg': 'repeat', 'legs': legs}
    header = ('# Flight plan of the shipped sample flight, written by make bags '
              '(bhm_nodes/tools/make_sample_bag.py).\n# The flown power adds 5 % turbulence and '
              '2 s ramps at leg changes; uncertainty 0.1 covers it.\n')
    path.write_text(header + yaml.safe_dump(plan, sort_keys=False), encoding='utf-8')


def main(argv: list[str] | None = None) -> int:
    """Command line: write the sample bag."""
    parser = make_parser('make_sample_bag', __doc__.strip())
    parser.add_argument('--output', type=Path, default=Path('bags/sample_flight'),
                        help='bag directory to write')
    parser.add_argument('--seed', type=int, default=7, help='seed of the sensor noise')
    parser.add_argument('--plan', type=Path, default=Path('config/missions/sample_flight.yaml'),
                        help='where to write the flight plan of the mission')
    args = parser.parse_args(argv)
    data = simulate(args.seed)
    write_bag(args.output, data)
    write_plan(args.plan, Multirotor())
    duration = data['t_s'][-1]
    print(f'wrote {args.output}: {len(data["t_s"])} samples, {duration:.1f} s, '
          f'SOC {data["soc_true"][0]:.3f} -> {data["soc_true"][-1]:.3f}, '
          f'mean current {data["current_true_a"].mean():.1f} A, '
          f'final voltage {data["voltage_true_v"][-1]:.2f} V')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
