"""Battery files: a YAML description of one battery (pack topology, model, OCV, limits, tuning).

A battery file is what `bhm-identify` writes and what the estimator and prognoser read. Every
section and key is validated here, so a missing, unknown or misspelt key or an impossible value
is reported with the file's name and the key's path before any node starts. The model section
is read by the schema its `model.type` names (`bhm_nodes.models.MODEL_SCHEMAS`): each model
declares its keys, their ranges and how each scales from a cell to the pack (docs/equations.md,
Conventions) when the section says `level: cell`; this module has no per-model code.

Layout (see `config/battery_*.yaml` for complete, commented examples, docs/formats.md)::

    name, source, assumptions        # free text
    pack: {series: Ns, parallel: Np}
    capacity_ah: Q                   # thevenin and rc2; at the model's level unless
    capacity_level: cell | pack      #   capacity_level says otherwise
    coulombic_efficiency: 1.0        # thevenin and rc2, optional
    ocv: {type: polynomial, level: cell | pack, coefficients: [k0, ..., kn]}
       | {type: table, level: cell | pack, soc: [...], voltage_v: [...]}
    model:                           # level: cell | pack (default pack)
      {type: thevenin, level, soc: [...] (optional), r0_ohm, r1_ohm, c1_f}
      {type: rc2, level, soc: [...] (optional), r0_ohm, r1_ohm, c1_f, r2_ohm, c2_f}
      {type: nasa_circuit, level, qmax_c, cmax_c, ccb0_f, ccb1_f, ccb2_f, ccb3_f, rs_ohm, cs_f,
       rcp0_ohm, rcp1_ohm, rcp2, ccp0_f, ccp1_f, ccp2, rp_ohm}
    limits: {v_eod_v, v_max_v, soc_floor}
    filter: {initial_std: [one per state], process_noise_density: [one per state],
             voltage_noise_std_v, current_noise_std_a}

A thevenin model's `rp_ohm`, `cp_f` (the names of earlier files) are still read as `r1_ohm`,
`c1_f`, with one warning line.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import logging
from pathlib import Path
from typing import Any

import numpy as np

from bhm_nodes.config.schema import (mapping, number, numbers, reject_unknown, require, show)
from bhm_nodes.config.yaml_files import dump_yaml, read_yaml_file, YamlFileError
from bhm_nodes.models import BatteryModel, MODEL_SCHEMAS
from bhm_nodes.models.schema import read_model, write_model

_LOG = logging.getLogger(__name__)


class BatteryFileError(ValueError):
    """A battery file is missing, malformed, or describes an impossible battery."""


@dataclass(frozen=True)
class FilterTuning:
    """Noise settings of the Kalman filters, per state of the model.

    `process_noise_density` is a variance per second for each state (it is multiplied by the
    time step, so irregular sampling is handled); `initial_std` is the standard deviation of
    each state at initialization from the voltage.
    """

    initial_std: tuple[float, ...]
    process_noise_density: tuple[float, ...]
    voltage_noise_std_v: float
    current_noise_std_a: float = 0.0

    def __post_init__(self) -> None:
        if len(self.initial_std) != len(self.process_noise_density):
            msg = (f'initial_std has {len(self.initial_std)} values but process_noise_density has '
                   f'{len(self.process_noise_density)}: both need one per state')
            raise ValueError(msg)
        values = (*self.initial_std, *self.process_noise_density, self.voltage_noise_std_v,
                  self.current_noise_std_a)
        if not all(np.isfinite(v) and v >= 0 for v in values):
            msg = f'filter tuning values must be finite and >= 0, got {values}'
            raise ValueError(msg)
        if self.voltage_noise_std_v <= 0:
            msg = f'voltage_noise_std_v must be > 0, got {self.voltage_noise_std_v}'
            raise ValueError(msg)


@dataclass(frozen=True)
class Battery:
    """A battery as the product sees it: its model, limits and filter tuning."""

    name: str
    model: BatteryModel
    series: int
    parallel: int
    v_eod_v: float
    v_max_v: float
    soc_floor: float
    tuning: FilterTuning
    source: str = ''
    path: Path | None = field(default=None, compare=False)

    @property
    def capacity_ah(self) -> float:
        """Usable capacity of the battery, Ah."""
        return self.model.capacity_ah

    def __post_init__(self) -> None:
        if not 0 < self.v_eod_v < self.v_max_v:
            msg = f'need 0 < v_eod_v < v_max_v, got v_eod_v={self.v_eod_v}, v_max_v={self.v_max_v}'
            raise ValueError(msg)
        if not 0.0 <= self.soc_floor < 1.0:
            msg = f'soc_floor must be in [0, 1), got {self.soc_floor}'
            raise ValueError(msg)
        if len(self.tuning.initial_std) != self.model.n_states:
            msg = (f'filter tuning has {len(self.tuning.initial_std)} values per state, model '
                   f'{self.model.name!r} has {self.model.n_states} states '
                   f'{self.model.state_names}')
            raise ValueError(msg)


_COMMON_KEYS = ('name', 'source', 'assumptions', 'pack', 'model', 'limits', 'filter')
_PACK_KEYS = ('series', 'parallel')
_LIMIT_KEYS = ('v_eod_v', 'v_max_v', 'soc_floor')
_FILTER_KEYS = ('initial_std', 'process_noise_density', 'voltage_noise_std_v',
                'current_noise_std_a')


def _model(data: dict[str, Any], series: int, parallel: int) -> tuple[BatteryModel, list[str]]:
    section = mapping(require(data, 'model', 'battery'), 'model')
    kind = require(section, 'type', 'model')
    schema = MODEL_SCHEMAS.get(kind) if isinstance(kind, str) else None
    if schema is None:
        msg = (f'model.type {show(kind)} is not supported (supported: '
               f'{", ".join(MODEL_SCHEMAS)})')
        raise BatteryFileError(msg)
    return read_model(schema, data, series=series, parallel=parallel)


def battery_from_dict(data: Any, *, origin: str = '<dict>') -> Battery:
    """Build a validated `Battery` from the parsed YAML of a battery file.

    A former key name that was read is reported by one warning line (logging) naming `origin`.
    """
    try:
        mapping(data, 'a battery file')
        allowed = _COMMON_KEYS + tuple(dict.fromkeys(
            key for schema in MODEL_SCHEMAS.values()
            for key in (*schema.battery_keys, *schema.refused)))
        reject_unknown(data, allowed, '')
        pack = mapping(data.get('pack', {'series': 1, 'parallel': 1}), 'pack')
        reject_unknown(pack, _PACK_KEYS, 'pack')
        series_f = number(pack, 'series', 'pack')
        parallel_f = number(pack, 'parallel', 'pack')
        if series_f != int(series_f) or parallel_f != int(parallel_f):
            msg = f'pack.series and pack.parallel must be whole numbers, got {show(pack)}'
            raise BatteryFileError(msg)
        series, parallel = int(series_f), int(parallel_f)
        if series < 1 or parallel < 1:
            msg = f'pack.series and pack.parallel must be >= 1, got {series} x {parallel}'
            raise BatteryFileError(msg)
        model, warnings = _model(data, series, parallel)
        limits = mapping(require(data, 'limits', 'battery'), 'limits')
        reject_unknown(limits, _LIMIT_KEYS, 'limits')
        tuning_section = mapping(require(data, 'filter', 'battery'), 'filter')
        reject_unknown(tuning_section, _FILTER_KEYS, 'filter')
        tuning = FilterTuning(
            initial_std=numbers(tuning_section, 'initial_std', 'filter'),
            process_noise_density=numbers(tuning_section, 'process_noise_density', 'filter'),
            voltage_noise_std_v=number(tuning_section, 'voltage_noise_std_v', 'filter'),
            current_noise_std_a=number(tuning_section, 'current_noise_std_a', 'filter',
                                       default=0.0),
        )
        battery = Battery(
            name=str(data.get('name', 'battery')),
            model=model,
            series=series,
            parallel=parallel,
            v_eod_v=number(limits, 'v_eod_v', 'limits'),
            v_max_v=number(limits, 'v_max_v', 'limits'),
            soc_floor=number(limits, 'soc_floor', 'limits', default=0.0),
            tuning=tuning,
            source=str(data.get('source', '')).strip(),
        )
    except (ValueError, TypeError) as err:
        msg = f'battery file {origin}: {err}'
        raise BatteryFileError(msg) from err
    for warning in warnings:
        _LOG.warning('battery file %s: %s', origin, warning)
    return battery


def model_keys(model: BatteryModel, *, level: str = 'pack', series: int = 1,
               parallel: int = 1) -> dict[str, Any]:
    """The battery-file keys of `model` (`model:` and those the model reads, as `ocv:`), for
    a pack of `series` x `parallel`, written at `level`: the inverse of reading them."""
    schema = MODEL_SCHEMAS.get(model.name)
    if schema is None:
        msg = (f'model {model.name!r} has no battery-file schema (known: '
               f'{", ".join(MODEL_SCHEMAS)})')
        raise BatteryFileError(msg)
    return write_model(schema, model, level=level, series=series, parallel=parallel)


def battery_to_dict(battery: Battery, *, level: str = 'pack') -> dict[str, Any]:
    """The battery file (a YAML mapping) of `battery`, its model written at `level`: the
    inverse of `battery_from_dict` (what `bhm-identify` and the tests write)."""
    t = battery.tuning
    return {
        'name': battery.name,
        'source': battery.source,
        'pack': {'series': battery.series, 'parallel': battery.parallel},
        **model_keys(battery.model, level=level, series=battery.series,
                     parallel=battery.parallel),
        'limits': {'v_eod_v': battery.v_eod_v, 'v_max_v': battery.v_max_v,
                   'soc_floor': battery.soc_floor},
        'filter': {'initial_std': list(t.initial_std),
                   'process_noise_density': list(t.process_noise_density),
                   'voltage_noise_std_v': t.voltage_noise_std_v,
                   'current_noise_std_a': t.current_noise_std_a},
    }


def load_battery(path: str | Path) -> Battery:
    """Read and validate a battery file (YAML read with the limits of `yaml_files`)."""
    file = Path(path)
    try:
        data = read_yaml_file(file, what='battery file')
    except YamlFileError as err:
        raise BatteryFileError(str(err)) from None
    battery = battery_from_dict(data, origin=repr(str(file)))
    object.__setattr__(battery, 'path', file)
    return battery


def write_battery_file(document: dict[str, Any], path: str | Path, *,
                       header: str = 'Battery file written by bhm-identify.') -> Path:
    """Write a battery document (`battery_to_dict`, `bhm-identify`) as YAML with a comment."""
    file = Path(path)
    file.parent.mkdir(parents=True, exist_ok=True)
    file.write_text(f'# {header}\n' + dump_yaml(document), encoding='utf-8')
    return file
