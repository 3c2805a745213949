"""SOC error of the estimators on a pack whose R0 and Rp drift to 2.5x the battery file's values.

    PYTHONPATH=. .venv/bin/python bench/ffrls_vs_joint.py

The flight is the one of tests/unit/test_coestimation.py (1500 s at 10 Hz, a throttle stepping
every 15 s around 1.5C, 10 mV voltage noise, a 10 % initial SOC error); prints the SOC RMSE after
the first 500 s and, for ekf_ffrls, the R0 identified at the end against the truth's.
"""
from __future__ import annotations

import numpy as np

from bhm_nodes.config.share import packaged_battery_file
from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.estimators import make_estimator
from tests.unit.test_coestimation import DT_S, drifting_flight


def main() -> None:
    battery = load_battery(packaged_battery_file())
    flight = drifting_flight(battery)
    late = slice(len(flight['soc']) // 3, None)
    for name in ('ekf', 'ukf', 'ekf_joint', 'ukf_joint', 'ekf_ffrls'):
        est = make_estimator(name, battery.model, battery.tuning)
        est.reset(est.model.initial_state(0.85))
        socs = np.empty(len(flight['soc']))
        for j, (i, v) in enumerate(zip(flight['current'], flight['voltage'])):
            est.step(DT_S, float(i), float(v))
            socs[j] = est.soc
        rmse = float(np.sqrt(np.mean((socs[late] - flight['soc'][late]) ** 2)))
        found = getattr(est, 'last_identification', None)
        extra = '' if found is None else (f', R0 identified {found.r0_ohm * 1e3:.1f} mOhm '
                                          f'(truth {float(flight["r0_end"]) * 1e3:.1f})')
        print(f'{name}: SOC RMSE {100 * rmse:.2f} %{extra}')


if __name__ == '__main__':
    main()
