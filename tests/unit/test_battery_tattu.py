"""The Tattu 6S 22 Ah battery file, and one real Tarot T18 flight tracked through it.

The flight test is a real-data regression test: it needs the ArduPilot logs of
drone_tarot_t18_ardupilot_flights, looked for in $BHM_SHARED_DATA, <repo>/../shared/data and
/work/shared/data, and is skipped (saying so) when they are absent.
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from bhm_nodes.core.battery import load_battery
from bhm_nodes.models import RcModel
from bhm_nodes.core.tracker import SocEstimate, SocTracker, TrackerConfig, Sample

ROOT = Path(__file__).resolve().parents[2]
BATTERY = ROOT / 'config' / 'battery_tattu_6s_22ah.yaml'
DATA_NAME = 'drone_tarot_t18_ardupilot_flights'


def _flight_file(name: str) -> Path | None:
    bases = [Path(os.environ['BHM_SHARED_DATA'])] if os.environ.get('BHM_SHARED_DATA') else []
    bases += [ROOT.parent / 'shared' / 'data', Path('/work/shared/data')]
    for base in bases:
        for folder in (base / DATA_NAME, base):
            if (folder / name).is_file():
                return folder / name
    return None


def test_file_loads_with_physical_numbers() -> None:
    b = load_battery(BATTERY)
    m = b.model
    assert isinstance(m, RcModel) and m.name == 'thevenin'
    assert (b.series, b.parallel) == (6, 1)
    assert m.capacity_ah == 22.0
    # A 22 Ah 6S LiPo: a few tens of mOhm, a time constant of seconds to minutes.
    assert 0.005 < m.r0_ohm[0] < 0.06
    assert 0.002 < m.r_ohm[0][0] < 0.06
    assert 1.0 < m.time_constants_s(0.5)[0] < 600.0
    assert (b.v_eod_v, b.v_max_v) == (18.0, 25.2)     # 3.0 and 4.2 V per cell
    assert float(m.ocv.voltage(0.0)) / 6 == pytest.approx(3.353, abs=1e-3)
    assert float(m.ocv.voltage(1.0)) / 6 == pytest.approx(4.169, abs=1e-3)


@pytest.mark.parametrize('volts_per_cell, low, high', [(4.15, 0.95, 1.0), (3.80, 0.5, 0.75),
                                                       (3.50, 0.0, 0.15)])
def test_ocv_maps_rest_voltages_to_plausible_soc(volts_per_cell: float, low: float,
                                                 high: float) -> None:
    ocv = load_battery(BATTERY).model.ocv
    assert low <= float(ocv.soc_from_voltage(6 * volts_per_cell)) <= high


def _read_bat(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    with path.open(newline='', encoding='utf-8') as handle:
        rows = [(float(r['timeus']), float(r['volt']), float(r['curr']), float(r['currtot']))
                for r in csv.DictReader(handle)]
    data = np.asarray(rows)
    return ((data[:, 0] - data[0, 0]) * 1e-6, data[:, 1], data[:, 2],
            (data[:, 3] - data[0, 3]) / 1000.0)


@pytest.mark.parametrize('estimator', ['ekf', 'ukf'])
def test_tarot_flight2_tracks_the_coulomb_reference(estimator: str) -> None:
    path = _flight_file('flight2_BAT.csv')
    if path is None:
        pytest.skip(f'real Tarot data absent: {DATA_NAME}/flight2_BAT.csv not found in '
                    '$BHM_SHARED_DATA, <repo>/../shared/data or /work/shared/data')
    battery = load_battery(BATTERY)
    t, v, i, used_ah = _read_bat(path)
    tracker = SocTracker(battery, TrackerConfig(estimator=estimator, initial_soc=None))
    out = [tracker.update(Sample(float(a), float(b), float(c))) for a, b, c in zip(t, v, i)]
    assert all(isinstance(e, SocEstimate) for e in out)
    soc = np.array([e.soc for e in out])
    # Initialised from the rested voltage before take-off (4.144 V per cell).
    assert soc[0] == pytest.approx(float(battery.model.ocv.soc_from_voltage(v[0])), abs=1e-3)
    assert soc[0] > 0.95
    ref = soc[0] - used_ah / battery.capacity_ah
    # Measured (validate_tarot.py): RMSE 2.4 % (ekf) and 2.6 % (ukf), +0.4 % at the end, at
    # most 8.6 % (ukf, in the seconds after arming, where the voltage drops 0.9 V while the
    # logged current stays near 1 A); the tolerances leave room for tuning, not for a failure.
    assert float(np.sqrt(np.mean((soc - ref) ** 2))) < 0.04
    assert abs(soc[-1] - ref[-1]) < 0.03
    assert float(np.max(np.abs(soc - ref))) < 0.11
