"""Compile every kernel ahead of use: `python -m bhm_nodes.models.compile`.

numba compiles a kernel on its first call and keeps the machine code in its cache
(`cache=True`): the `__pycache__` folder beside each module, or `NUMBA_CACHE_DIR` when set
(numba falls back to a folder in the user's cache directory when the package's folder is not
writable). `make setup` runs this once for the checkout and once for the installed package, so
a node starts in a fraction of a second instead of compiling for several. It runs each model
kind through the calls the filters, the predictors and the tracker make.
"""
from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.estimators import ESTIMATOR_NAMES, make_estimator
from bhm_nodes.core.flight_plan import FlightLeg, FlightPlan
from bhm_nodes.config.share import share_file
from bhm_nodes.models import current_for_power, simulate
from bhm_nodes.prognosis import CutOff, UnscentedPredictor, constant_load, simulate_to_eod

PRESETS = ('battery_paper000_6s.yaml', 'battery_paper001_uav.yaml',
           'battery_paper002_edge540t.yaml')


def warm_up() -> float:
    """Run every kernel once on every model kind; return the seconds it took."""
    start = time.perf_counter()
    plan = FlightPlan(legs=(FlightLeg(30.0, 'power', 100.0), FlightLeg(30.0, 'current', 5.0)),
                      uncertainty=0.2)
    for preset in PRESETS:
        battery = load_battery(share_file('config', preset))
        model = battery.model
        x = model.initial_state(np.array([0.9, 0.5]))
        model.state_jacobian(x, 1.0, 1.0)
        model.output_jacobian(x, 1.0)
        model.soc_gradient(x)
        model.clamp(x)
        current_for_power(model, x, 10.0)
        simulate(model, x[0], 1.0, current_a=np.ones(3))
        for name in ESTIMATOR_NAMES:
            if name == 'ekf_ffrls' and model.name != 'thevenin':
                continue   # Thevenin files only; its steps are the EKF's kernels
            estimator = make_estimator(name, model, battery.tuning)
            estimator.step(1.0, 1.0, float(estimator.model.voltage(estimator.x, 1.0)))
            _ = estimator.soc_std
            cut_off = CutOff(v_eod_v=float(model.voltage(x[1], 0.0)) - 0.5, horizon_s=120.0)
            estimate = SimpleNamespace(t_s=0.0, state=estimator.x, covariance=estimator.p)
            UnscentedPredictor(estimator.model, cut_off).predict(estimate, plan)
        simulate_to_eod(model, x, constant_load(10.0, 'power'), CutOff(v_eod_v=0.0, horizon_s=10.0))
    return time.perf_counter() - start


def main() -> None:
    print(f'bhm_nodes kernels compiled and cached in {warm_up():.1f} s')


if __name__ == '__main__':
    main()
