"""Synthetic HPPC tests: a protocol of pulses and SOC steps run on one of the product's models.

For round-trip tests (simulate known parameters, identify, compare) and for trying protocols:
an optional CC-CV charge to full, then at each SOC level a train of pulses with rests between
them, an SOC step at constant current and a long rest, and optionally a discharge to the cut-off
with a final rest. Logging is event-driven like a cycler's: every `dt_pulse_s` inside pulses and
for 5 s after them, every `dt_step_s` in steps and short rests, every second for the first
minute of a long rest and every `dt_rest_s` after. The current is held over `(t[k-1], t[k]]`
(zero-order hold), as the identification assumes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bhm_nodes.models import BatteryModel
from bhm_nodes.recordings.recording import Recording

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HppcProtocol:
    """An HPPC protocol in C-rates of `capacity_ah` (positive = discharge)."""

    capacity_ah: float
    pulse_c_rates: tuple[float, ...] = (3.0, -2.25)
    pulse_s: float = 10.0
    pulse_rest_s: float = 40.0
    soc_step: float = 0.1
    step_c_rate: float = 1.0
    rest_s: float = 3600.0
    min_soc: float = 0.1
    charge_from_soc: float | None = 0.4
    charge_c_rate: float = 0.5
    v_max_v: float = 4.2
    cv_cutoff_c_rate: float = 0.05
    initial_rest_s: float = 3600.0
    v_cut_v: float | None = None
    dt_pulse_s: float = 0.1
    dt_step_s: float = 2.0
    dt_rest_s: float = 10.0

    def __post_init__(self) -> None:
        positive = ('capacity_ah', 'pulse_s', 'pulse_rest_s', 'soc_step', 'step_c_rate',
                    'rest_s', 'charge_c_rate', 'v_max_v', 'cv_cutoff_c_rate', 'initial_rest_s',
                    'dt_pulse_s', 'dt_step_s', 'dt_rest_s')
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                msg = f'{name} must be a positive number, got {value!r}'
                raise ValueError(msg)
        if not self.pulse_c_rates or any(c == 0 for c in self.pulse_c_rates):
            msg = f'pulse_c_rates must be non-zero C-rates, got {self.pulse_c_rates}'
            raise ValueError(msg)

    def levels(self) -> FloatArray:
        """Nominal SOC of the pulse levels: 1, 1 - step, ... down to `min_soc`."""
        n = int(np.floor((1.0 - self.min_soc) / self.soc_step + 1e-9)) + 1
        return 1.0 - self.soc_step * np.arange(n)


class _Runner:
    """Advances a model sample by sample and records what a cycler would log."""

    def __init__(self, model: BatteryModel, soc0: float) -> None:
        self.model = model
        self.x = model.initial_state(soc0)
        self.t = 0.0
        self.rows: list[tuple[float, float, float, float]] = [
            (0.0, float(model.voltage(self.x, 0.0)), 0.0, float(model.soc(self.x)))]

    def _sample(self, current_a: float, dt_s: float) -> float:
        self.x = self.model.step(self.x, current_a, dt_s)
        self.t += dt_s
        v = float(self.model.voltage(self.x, current_a))
        self.rows.append((self.t, v, current_a, float(self.model.soc(self.x))))
        return v

    def hold(self, current_a: float, duration_s: float, dt_s: float, *,
             fine_s: float = 0.0, fine_dt_s: float = 0.0, v_stop: float | None = None) -> None:
        """Constant current for `duration_s` (logged every `dt_s`, every `fine_dt_s` for the
        first `fine_s`); a discharge stops early when the voltage reaches `v_stop`."""
        elapsed = 0.0
        while elapsed < duration_s - 1e-9:
            step = fine_dt_s if elapsed < fine_s and fine_dt_s > 0 else dt_s
            step = min(step, duration_s - elapsed)
            v = self._sample(current_a, step)
            elapsed += step
            if v_stop is not None and v <= v_stop:
                return

    def constant_voltage(self, v_set: float, cutoff_a: float, dt_s: float) -> None:
        """Charge at `v_set` until the current falls to `cutoff_a` (explicit current update)."""
        for _ in range(100000):
            e, r = self.model.source_and_resistance(self.x)
            current = float((e - v_set) / r)
            if -current <= cutoff_a:
                return
            self._sample(current, dt_s)
        msg = 'constant-voltage charge did not taper off'
        raise RuntimeError(msg)

    def charge_to(self, current_a: float, v_set: float, dt_s: float) -> None:
        """Constant-current charge (current < 0) until the voltage reaches `v_set`."""
        for _ in range(1000000):
            e, r = self.model.source_and_resistance(self.x)
            if float(e - r * current_a) >= v_set:
                return
            self._sample(current_a, dt_s)
        msg = 'constant-current charge never reached the set voltage'
        raise RuntimeError(msg)


def simulate_protocol(model: BatteryModel, protocol: HppcProtocol, *,
                      rng: np.random.Generator | None = None, voltage_noise_v: float = 0.0,
                      current_noise_a: float = 0.0) -> Recording:
    """Run `protocol` on `model` and return the record (with `soc_true`), noise optional."""
    p = protocol
    c = p.capacity_ah
    start = p.charge_from_soc if p.charge_from_soc is not None else 1.0
    run = _Runner(model, start)
    if p.charge_from_soc is not None:
        run.hold(0.0, p.initial_rest_s, p.dt_rest_s * 6)
        run.charge_to(-p.charge_c_rate * c, p.v_max_v, p.dt_step_s * 5)
        run.constant_voltage(p.v_max_v, p.cv_cutoff_c_rate * c, p.dt_step_s * 5)
    run.hold(0.0, p.rest_s, p.dt_rest_s, fine_s=60.0, fine_dt_s=1.0)
    levels = p.levels()
    for n, _ in enumerate(levels):
        for rate in p.pulse_c_rates:
            # Like a cycler, a discharge pulse stops at the cut-off.
            run.hold(rate * c, p.pulse_s, p.dt_pulse_s, v_stop=p.v_cut_v if rate > 0 else None)
            run.hold(0.0, p.pulse_rest_s, p.dt_step_s, fine_s=5.0, fine_dt_s=p.dt_pulse_s)
        if n + 1 < len(levels):
            net = sum(r * p.pulse_s for r in p.pulse_c_rates) / 3600.0
            step_h = max(p.soc_step - net, 0.0) / p.step_c_rate
            run.hold(p.step_c_rate * c, step_h * 3600.0, p.dt_step_s, fine_s=10.0,
                     fine_dt_s=p.dt_pulse_s, v_stop=p.v_cut_v)
            run.hold(0.0, p.rest_s, p.dt_rest_s, fine_s=60.0, fine_dt_s=1.0)
    if p.v_cut_v is not None:
        run.hold(p.step_c_rate * c, 2.0 * 3600.0 / p.step_c_rate, p.dt_step_s,
                 v_stop=p.v_cut_v)
        run.hold(0.0, p.rest_s, p.dt_rest_s, fine_s=60.0, fine_dt_s=1.0)
    data = np.asarray(run.rows, dtype=float)
    gen = rng if rng is not None else np.random.default_rng(0)
    v = data[:, 1] + (gen.normal(0.0, voltage_noise_v, data.shape[0]) if voltage_noise_v else 0)
    i = data[:, 2] + (gen.normal(0.0, current_noise_a, data.shape[0]) if current_noise_a else 0)
    return Recording(time_s=data[:, 0], voltage_v=np.asarray(v, dtype=float),
                     current_a=np.asarray(i, dtype=float), soc_true=data[:, 3],
                     source='synthetic HPPC')


def simulate_slow_discharge(model: BatteryModel, *, capacity_ah: float, c_rate: float = 0.04,
                            v_cut_v: float, dt_s: float = 60.0) -> Recording:
    """A C/25 pseudo-OCV discharge from full rest to `v_cut_v` (for `--ocv-file` tests)."""
    run = _Runner(model, 1.0)
    run.hold(0.0, 600.0, 60.0)
    run.hold(c_rate * capacity_ah, 1.2 * 3600.0 / c_rate, dt_s, v_stop=v_cut_v)
    run.hold(0.0, 600.0, 60.0)
    data = np.asarray(run.rows, dtype=float)
    return Recording(time_s=data[:, 0], voltage_v=data[:, 1], current_a=data[:, 2],
                     soc_true=data[:, 3], source='synthetic slow discharge')
