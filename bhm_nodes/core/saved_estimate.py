"""The estimator's last estimate on disk, so that a restarted estimator resumes from it.

An estimator killed in flight (SIGKILL, a crash, the companion computer rebooting) loses its
filter state; started again from the voltage under load, its SOC can be off by several percent
until the filter settles. The estimator node therefore writes its last estimate (state,
covariance, the sample it answered) to a small JSON file about once a second, atomically
(written aside, then renamed), and on start-up resumes from it when it fits the first new
sample: same battery, model, estimator and state, the sample at most `max_gap_s` after the
saved one (not before it: a replay from the start is a new run), and its voltage not saying
another pack. Across the gap the tracker predicts as over any gap between samples, with the
mean of the two bounding currents.

A file survives what a latched topic does not: the publisher's transient-local sample dies with
the process that holds it.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
FORMAT = 'bhm_nodes saved estimate 1'


@dataclass(frozen=True)
class SavedEstimate:
    """The last estimate of one estimator and what it belongs to."""

    battery: str
    model: str
    estimator: str
    state_names: tuple[str, ...]
    t_s: float               # stamp of the sample answered
    voltage_v: float
    current_a: float         # discharge positive
    state: FloatArray
    covariance: FloatArray
    soc: float
    soc_std: float

    def to_json(self) -> str:
        """The file's text."""
        return json.dumps({
            'format': FORMAT, 'battery': self.battery, 'model': self.model,
            'estimator': self.estimator, 'state_names': list(self.state_names),
            't_s': self.t_s, 'voltage_v': self.voltage_v, 'current_a': self.current_a,
            'state': np.asarray(self.state, dtype=float).tolist(),
            'covariance': np.asarray(self.covariance, dtype=float).tolist(),
            'soc': self.soc, 'soc_std': self.soc_std}) + '\n'

    @classmethod
    def from_json(cls, text: str) -> SavedEstimate:
        """Parse a file's text; ValueError naming what is wrong."""
        try:
            data: dict[str, Any] = json.loads(text)
        except json.JSONDecodeError as err:
            msg = f'not JSON: {err}'
            raise ValueError(msg) from err
        if not isinstance(data, dict) or data.get('format') != FORMAT:
            msg = f'not a saved estimate (format {FORMAT!r} expected)'
            raise ValueError(msg)
        try:
            state = np.asarray(data['state'], dtype=float)
            covariance = np.asarray(data['covariance'], dtype=float)
            saved = cls(str(data['battery']), str(data['model']), str(data['estimator']),
                        tuple(str(n) for n in data['state_names']), float(data['t_s']),
                        float(data['voltage_v']), float(data['current_a']), state, covariance,
                        float(data['soc']), float(data['soc_std']))
        except (KeyError, TypeError, ValueError) as err:
            msg = f'a field is missing or malformed: {type(err).__name__}: {err}'
            raise ValueError(msg) from err
        n = len(saved.state_names)
        if state.shape != (n,) or covariance.shape != (n, n):
            msg = (f'state of shape {state.shape} and covariance {covariance.shape} for '
                   f'{n} state names')
            raise ValueError(msg)
        numbers = (saved.t_s, saved.voltage_v, saved.current_a)
        if not (all(math.isfinite(v) for v in numbers) and np.isfinite(state).all()
                and np.isfinite(covariance).all()):
            msg = 'non-finite numbers'
            raise ValueError(msg)
        return saved


def save(path: Path, saved: SavedEstimate) -> None:
    """Write `saved` to `path` atomically: a reader (a restarted node) sees the old file or the
    new one, never a part. OSError when the file system refuses."""
    path.parent.mkdir(parents=True, exist_ok=True)
    aside = path.with_name(path.name + '.tmp')
    aside.write_text(saved.to_json(), encoding='utf-8')
    os.replace(aside, path)


def load(path: Path) -> tuple[SavedEstimate | None, str]:
    """The estimate saved at `path`, or None and why not ('' when there is no file)."""
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        return None, ''
    except (OSError, UnicodeDecodeError) as err:
        return None, f'cannot read {path}: {err}'
    try:
        return SavedEstimate.from_json(text), ''
    except ValueError as err:
        return None, f'{path}: {err}'


# A first voltage this far (in SOC) from the saved estimate is another pack, not the same one
# a minute later: a minute of flight moves the SOC by a few percent, and the SOC read from one
# voltage under load (polarization taken as settled) is off by several percent, not tens.
MAX_SOC_JUMP = 0.3


def refusal(saved: SavedEstimate, *, battery: str, model: str, estimator: str,
            state_names: tuple[str, ...], t_s: float, max_gap_s: float,
            soc_from_voltage: float = math.nan) -> str:
    """Why `saved` cannot seed an estimator of this kind at a first sample stamped `t_s`
    whose voltage alone says SOC `soc_from_voltage` ('' when it can)."""
    mine = (battery, model, estimator, tuple(state_names))
    theirs = (saved.battery, saved.model, saved.estimator, saved.state_names)
    if mine != theirs:
        return (f'saved for battery {saved.battery!r}, model {saved.model}, estimator '
                f'{saved.estimator} with states {list(saved.state_names)}; this is {battery!r}, '
                f'{model}, {estimator} with {list(state_names)}')
    gap = t_s - saved.t_s
    if gap <= 0.0:
        return (f'the first sample ({t_s:.3f} s) is not after the saved estimate '
                f'({saved.t_s:.3f} s): a new run')
    if gap > max_gap_s:
        return f'saved {gap:.1f} s before the first sample (at most {max_gap_s:g} s resumed)'
    if abs(soc_from_voltage - saved.soc) > MAX_SOC_JUMP:
        return (f'the first voltage says SOC {soc_from_voltage:.2f}, the saved estimate '
                f'{saved.soc:.2f}: another pack?')
    return ''
