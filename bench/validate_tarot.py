"""SOC on the real Tarot T18 flights (ArduPilot `BAT` logs), not a unit test: docs/validation.md.

The three flights of ../shared/data/drone_tarot_t18_ardupilot_flights (6S pack, about 50 A, no
end of discharge reached) have no true SOC. What can be checked:

- the SOC initialised from the rested voltage before take-off (the tracker does this when no
  initial SOC is given), tracked through the flight by the EKF and the UKF, against the coulomb
  reference `SOC_ref = SOC0 - (currtot - currtot[0]) / Q` (ArduPilot's own count) and against
  the integral of the logged current;
- the voltage residual (model voltage at the estimated state against the measured one);
- after landing, the SOC the rested voltage gives through the OCV curve against the coulomb
  count (a second OCV check; the 15 s of rest are not enough to relax fully, so the
  relaxation is extrapolated with one exponential and both figures are given);
- the sensitivity to the assumed capacity (Q = 20, 22, 24 Ah): whether the voltage corrects a
  wrong capacity or the filters follow the count.

`--identify` re-derives the model numbers of config/battery_tattu_6s_22ah.yaml: R0 from the
voltage steps at current steps of flight 1, Rp and tau from a least-squares fit of flight 1's
voltage (R0 held), each validated on flights 2 and 3.

    PYTHONPATH=. .venv/bin/python bench/validate_tarot.py [--identify] [--plots DIR]
        [--csv-dir DIR] [--data DIR]

`--csv-dir` writes each flight as a CSV recording (`time_s, voltage_v, current_a`), so that
`bhm-evaluate DIR/flight1.csv --battery config/battery_tattu_6s_22ah.yaml --output runs/t1
--compare ekf,ukf` runs the same.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.core.battery import Battery, load_battery
from bhm_nodes.models import RcModel, simulate
from bhm_nodes.core.tracker import SocEstimate, SocTracker, TrackerConfig
from bhm_nodes.recordings.recording import Recording

FloatArray = NDArray[np.float64]

ROOT = Path(__file__).resolve().parents[1]
BATTERY_FILE = ROOT / 'config' / 'battery_tattu_6s_22ah.yaml'
DATA_NAME = 'drone_tarot_t18_ardupilot_flights'
FLIGHTS = (1, 2, 3)
FLYING_A = 4.0             # above this the aircraft is armed and flying (idle is 0.2-2.5 A)
STEP_A = 4.0               # current steps that identify R0
CAPACITIES_AH = (20.0, 22.0, 24.0)


def data_dir(explicit: Path | None = None) -> Path | None:
    """The flights' folder: `explicit`, $BHM_SHARED_DATA, <repo>/../shared/data, /work/shared/data."""
    candidates = [explicit] if explicit else []
    if os.environ.get('BHM_SHARED_DATA'):
        candidates.append(Path(os.environ['BHM_SHARED_DATA']))
    candidates += [ROOT.parent / 'shared' / 'data', Path('/work/shared/data')]
    for base in candidates:
        for folder in (base, base / DATA_NAME):
            if (folder / 'flight1_BAT.csv').is_file():
                return folder
    return None


@dataclass(frozen=True)
class Flight:
    """One ArduPilot BAT log: time from the first row (s), volt, curr (discharge +), currtot."""

    name: str
    time_s: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    consumed_ah: FloatArray      # currtot from the first row, Ah
    resistance_ohm: FloatArray   # ArduPilot's online estimate (`res`)

    @property
    def landing_index(self) -> int:
        """Index of the first sample after the last flying one."""
        return int(np.flatnonzero(self.current_a > FLYING_A)[-1]) + 1

    def recording(self) -> Recording:
        """The flight as the product's `Recording` (what `read_recording` gives for a CSV)."""
        return Recording(time_s=self.time_s, voltage_v=self.voltage_v,
                         current_a=self.current_a, source=self.name)


def read_bat_csv(path: Path) -> Flight:
    """Read an ArduPilot BAT export (`timeus` in us, `volt`, `curr`, `currtot` in mAh, `res`)."""
    columns = ('timeus', 'volt', 'curr', 'currtot', 'res')
    with path.open(newline='', encoding='utf-8') as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            msg = f'{path}: missing column(s) {missing} of an ArduPilot BAT export'
            raise ValueError(msg)
        rows = [[float(row[c]) for c in columns] for row in reader]
    data = np.asarray(rows, dtype=float)
    if len(data) < 10 or not np.all(np.diff(data[:, 0]) > 0):
        msg = f'{path}: need >= 10 rows with timeus increasing'
        raise ValueError(msg)
    return Flight(name=path.stem.replace('_BAT', ''), time_s=(data[:, 0] - data[0, 0]) * 1e-6,
                  voltage_v=data[:, 1], current_a=data[:, 2],
                  consumed_ah=(data[:, 3] - data[0, 3]) / 1000.0, resistance_ohm=data[:, 4])


def write_spec_csv(flight: Flight, path: Path) -> None:
    """The flight as a CSV recording (current discharge positive, as logged)."""
    with path.open('w', newline='', encoding='utf-8') as handle:
        out = csv.writer(handle)
        out.writerow(['time_s', 'voltage_v', 'current_a'])
        for t, v, i in zip(flight.time_s, flight.voltage_v, flight.current_a):
            out.writerow([f'{t:.4f}', f'{v:.5f}', f'{i:.4f}'])


def with_capacity(battery: Battery, capacity_ah: float) -> Battery:
    """`battery` with another capacity (everything else the file's)."""
    return replace(battery, model=replace(battery.model, capacity_ah=capacity_ah))


# --- Identification (--identify) ----------------------------------------------------------------

def step_resistance(flight: Flight) -> tuple[float, int]:
    """R0 from consecutive samples whose current moved by more than STEP_A: -dV/dI regressed."""
    dv, di = np.diff(flight.voltage_v), np.diff(flight.current_a)
    steps = np.abs(di) > STEP_A
    return float(-np.sum(dv[steps] * di[steps]) / np.sum(di[steps] ** 2)), int(steps.sum())


def open_loop_voltage(model: RcModel, flight: Flight) -> FloatArray:
    """Model voltage over the flight from the rested state at the first voltage (no filter)."""
    soc0 = float(model.ocv.soc_from_voltage(flight.voltage_v[0]))
    current = 0.5 * (flight.current_a[1:] + flight.current_a[:-1])
    res = simulate(model, model.initial_state(soc0), np.diff(flight.time_s), current_a=current)
    return np.concatenate([[flight.voltage_v[0]],
                           np.asarray(model.voltage(res.states[1:], flight.current_a[1:]))])


def identify(battery: Battery, flights: dict[int, Flight]) -> None:
    """Print R0 (steps) and Rp, tau (least squares) from flight 1, validated on 2 and 3."""
    from scipy.optimize import least_squares

    model = battery.model
    if not isinstance(model, RcModel) or model.n_branches != 1:
        msg = f'--identify fits a thevenin model, the file has {model.name!r}'
        raise ValueError(msg)
    for k, flight in flights.items():
        r0, n = step_resistance(flight)
        print(f'{flight.name}: R0 from {n} current steps {1000 * r0:.1f} mOhm; ArduPilot res '
              f'median in flight {1000 * np.median(flight.resistance_ohm[flight.current_a > 20]):.1f}'
              ' mOhm')
    r0, _ = step_resistance(flights[1])

    def build(p: FloatArray) -> RcModel:
        return replace(model, r0_ohm=(r0,), r_ohm=((float(p[0]),),), c_f=((float(p[1] / p[0]),),))

    def residual(p: FloatArray) -> FloatArray:
        return open_loop_voltage(build(p), flights[1]) - flights[1].voltage_v

    fit = least_squares(residual, [0.015, 10.0], bounds=([1e-4, 0.5], [0.2, 3000.0]),
                        x_scale=[0.015, 10.0])
    print(f'fit on flight1 (R0 held at {1000 * r0:.2f} mOhm): Rp {1000 * fit.x[0]:.2f} mOhm, '
          f'tau {fit.x[1]:.2f} s (Cp {fit.x[1] / fit.x[0]:.0f} F)')
    for name, m in (('identified', build(fit.x)), ('battery file', model)):
        rmse = {k: 1000 * float(np.sqrt(np.mean((open_loop_voltage(m, f) - f.voltage_v) ** 2)))
                for k, f in flights.items()}
        print(f'  open-loop voltage RMSE, {name}: ' + ', '.join(
            f'flight{k} {v:.0f} mV' for k, v in rmse.items()) + ' (1 = fit, 2-3 = validation)')


# --- Tracking ------------------------------------------------------------------------------------

def track(battery: Battery, flight: Flight, estimator: str) -> list[SocEstimate]:
    """Run the product's tracker over the flight, SOC initialised from the first voltage."""
    tracker = SocTracker(battery, TrackerConfig(estimator=estimator, initial_soc=None))
    out = [tracker.update(s) for s in flight.recording().samples()]
    estimates = [e for e in out if isinstance(e, SocEstimate)]
    if len(estimates) != len(out):
        msg = f'{flight.name}: {len(out) - len(estimates)} samples skipped'
        raise ValueError(msg)
    return estimates


def rested_voltage(flight: Flight) -> tuple[float, float]:
    """Last voltage after landing, and its one-exponential extrapolation to full rest."""
    from scipy.optimize import least_squares

    k = flight.landing_index
    t = flight.time_s[k:] - flight.time_s[k]
    v = flight.voltage_v[k:]
    keep = t > 0.25
    fit = least_squares(lambda p: p[0] - p[1] * np.exp(-t[keep] / p[2]) - v[keep],
                        [v[-1] + 0.1, 0.3, 10.0],
                        bounds=([v[-1], 0.0, 0.5], [v[-1] + 2.0, 5.0, 600.0]))
    return float(v[-1]), float(fit.x[0])


@dataclass(frozen=True)
class FlightResult:
    """The figures of one flight and estimator."""

    soc0: float
    rmse_ref: float          # SOC RMSE against the coulomb reference (currtot)
    end_diff: float          # estimate minus reference at the last sample
    landing_diff: float      # at the landing
    integral_vs_currtot: float   # integral of I dt minus currtot at the end, Ah
    voltage_rmse_v: float    # model voltage at the estimate against the measured one, in flight
    soc_end: float
    soc_ref_end: float


def evaluate_flight(battery: Battery, flight: Flight, estimator: str
                    ) -> tuple[FlightResult, list[SocEstimate], FloatArray]:
    """Track one flight and compare with the coulomb reference at the file's capacity."""
    est = track(battery, flight, estimator)
    soc = np.array([e.soc for e in est])
    ref = soc[0] - flight.consumed_ah / battery.capacity_ah
    integral_ah = float(np.trapezoid(flight.current_a, flight.time_s)) / 3600.0
    k = flight.landing_index
    flying = flight.current_a > FLYING_A
    v_pred = np.array([e.voltage_pred_v for e in est])
    return FlightResult(
        soc0=float(soc[0]), rmse_ref=float(np.sqrt(np.mean((soc - ref) ** 2))),
        end_diff=float(soc[-1] - ref[-1]), landing_diff=float(soc[k - 1] - ref[k - 1]),
        integral_vs_currtot=integral_ah - float(flight.consumed_ah[-1]),
        voltage_rmse_v=float(np.sqrt(np.mean((v_pred - flight.voltage_v)[flying] ** 2))),
        soc_end=float(soc[-1]), soc_ref_end=float(ref[-1])), est, ref


def plot_flight(folder: Path, flight: Flight, runs: dict[str, list[SocEstimate]],
                ref: FloatArray) -> Path:
    """SOC (estimators and the coulomb reference) and voltage (measured and predicted)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (ax_soc, ax_v) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for name, est in runs.items():
        ax_soc.plot(flight.time_s, [100 * e.soc for e in est], label=name)
        ax_v.plot(flight.time_s, [e.voltage_pred_v for e in est], lw=0.6, label=f'{name} model')
    ax_soc.plot(flight.time_s, 100 * ref, 'k--', label='SOC0 - currtot / Q')
    ax_soc.set(ylabel='SOC (%)', title=f'{flight.name}: SOC from the rested voltage, tracked')
    ax_soc.legend()
    ax_v.plot(flight.time_s, flight.voltage_v, 'k', lw=0.4, label='measured')
    ax_v.set(xlabel='time (s)', ylabel='voltage (V)')
    ax_v.legend()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f'{flight.name}_soc.png'
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path


def report(battery: Battery, flights: dict[int, Flight], plots: Path | None) -> None:
    """Print the per-flight tables, the rest check and the capacity sensitivity."""
    print(f'battery {battery.name}: Q {battery.capacity_ah:.1f} Ah, model {battery.model.name}')
    print(f'{"flight":8} {"est":4} {"SOC0 %":>7} {"RMSE vs ref %":>14} {"landing diff %":>15} '
          f'{"end diff %":>11} {"V RMSE mV":>10} {"int I - currtot mAh":>20}')
    for k, flight in flights.items():
        runs = {}
        for name in ('ekf', 'ukf'):
            r, est, ref = evaluate_flight(battery, flight, name)
            runs[name] = est
            print(f'{flight.name:8} {name:4} {100 * r.soc0:7.2f} {100 * r.rmse_ref:14.2f} '
                  f'{100 * r.landing_diff:+15.2f} {100 * r.end_diff:+11.2f} '
                  f'{1000 * r.voltage_rmse_v:10.0f} {1000 * r.integral_vs_currtot:+20.1f}')
        if plots is not None:
            plot_flight(plots, flight, runs, ref)
    print('\nrest after landing: SOC from the OCV curve vs the coulomb count (Q from the file)')
    for k, flight in flights.items():
        ocv = battery.model.ocv
        soc0 = float(ocv.soc_from_voltage(flight.voltage_v[0]))
        last_v, relaxed_v = rested_voltage(flight)
        count = soc0 - float(flight.consumed_ah[-1]) / battery.capacity_ah
        s_last = float(ocv.soc_from_voltage(last_v))
        s_relaxed = float(ocv.soc_from_voltage(relaxed_v))
        used = float(flight.consumed_ah[-1])
        print(f'  {flight.name}: count {100 * count:.1f} %; OCV at the last voltage '
              f'{last_v:.3f} V -> {100 * s_last:.1f} %, extrapolated {relaxed_v:.3f} V -> '
              f'{100 * s_relaxed:.1f} %; capacity these imply {used / (soc0 - s_last):.1f} / '
              f'{used / max(soc0 - s_relaxed, 1e-9):.1f} Ah')
    print('\ncapacity sensitivity: end SOC % of the filters and of the coulomb reference')
    for k, flight in flights.items():
        cells = []
        for q in CAPACITIES_AH:
            b = with_capacity(battery, q)
            ends = [evaluate_flight(b, flight, n)[0] for n in ('ekf', 'ukf')]
            cells.append(f'Q {q:.0f}: ekf {100 * ends[0].soc_end:.1f} ukf '
                         f'{100 * ends[1].soc_end:.1f} ref {100 * ends[0].soc_ref_end:.1f}')
        print(f'  {flight.name}: ' + '; '.join(cells))


def main(argv: list[str] | None = None) -> int:
    """Command line; 2 when the data are not found."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--data', type=Path, default=None, help='folder of flight*_BAT.csv')
    parser.add_argument('--battery', type=Path, default=BATTERY_FILE)
    parser.add_argument('--plots', type=Path, default=None, help='write plots here')
    parser.add_argument('--csv-dir', type=Path, default=None, help='write CSV recordings here')
    parser.add_argument('--identify', action='store_true',
                        help='re-derive the model numbers of the battery file first')
    args = parser.parse_args(argv)
    folder = data_dir(args.data)
    if folder is None:
        print('validate_tarot: flight1_BAT.csv not found (give --data, or set BHM_SHARED_DATA)',
              file=sys.stderr)
        return 2
    battery = load_battery(args.battery)
    flights = {k: read_bat_csv(folder / f'flight{k}_BAT.csv') for k in FLIGHTS}
    if args.csv_dir is not None:
        args.csv_dir.mkdir(parents=True, exist_ok=True)
        for flight in flights.values():
            write_spec_csv(flight, args.csv_dir / f'{flight.name}.csv')
    if args.identify:
        identify(battery, flights)
        print()
    report(battery, flights, args.plots)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
