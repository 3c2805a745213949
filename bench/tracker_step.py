"""Per-sample cost of the tracker's ordinary sample: `SocTracker.update` and the C-callable step.

Run on a tree: `PYTHONPATH=TREE .venv/bin/python bench/tracker_step.py config/battery_*.yaml`
(docs/design.md, Numerical core, compares the compiled kernels with the former C step).
"""
import sys, time
import numpy as np
from bhm_nodes.core.battery import load_battery
from bhm_nodes.core.tracker import SocTracker, TrackerConfig, Sample

def stream(battery, n):
    rng = np.random.default_rng(0)
    model = battery.model
    x = model.initial_state(0.9)
    out = []
    t = 0.0
    for k in range(n):
        i = 20.0 + 5.0 * np.sin(k / 50.0)
        x = model.step(x, i, 0.0025)
        t += 0.0025
        out.append(Sample(t, float(model.voltage(x, i)) + rng.normal(0, 0.005), i))
    return out

for preset in sys.argv[1:]:
    battery = load_battery(preset)
    samples = stream(battery, 20000)
    for fast in (True, False):
        tracker = SocTracker(battery, TrackerConfig(initial_soc=0.9), fast=fast)
        for s in samples[:200]:
            tracker.update(s)
        t0 = time.perf_counter()
        for s in samples[200:]:
            tracker.update(s)
        dt = (time.perf_counter() - t0) / (len(samples) - 200) * 1e6
        print(f'{preset.split("/")[-1]} update fast={fast}: {dt:.2f} us/sample')
    tracker = SocTracker(battery, TrackerConfig(initial_soc=0.9))
    for s in samples[:200]:
        tracker.update(s)
    core = tracker.core
    if core is not None and core.active:
        t0 = time.perf_counter()
        n = 0
        for s in samples[200:]:
            if core.step(s.t_s, s.voltage_v, s.current_a) is not None:
                n += 1
        dt = (time.perf_counter() - t0) / (len(samples) - 200) * 1e6
        print(f'{preset.split("/")[-1]} core.step from Python: {dt:.2f} us/sample ({n} taken)')
