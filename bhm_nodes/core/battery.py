"""Battery files: a YAML description of one battery (pack topology, model, OCV, limits, tuning).

A battery file is what `bhm-identify` writes and what the estimator and prognoser read. Every
section and key is validated here, so a missing key or an impossible value is reported with the
file's name and the key's path before any node starts. The cell-to-pack scaling (docs/equations.md, Conventions)
is applied here when a section says `level: cell`: `V x Ns`, `R x Ns/Np`, `C x Np/Ns`,
capacity `x Np`.

Layout (see `config/battery_*.yaml` for complete, commented examples)::

    name, source, assumptions        # free text
    pack: {series: Ns, parallel: Np}
    capacity_ah: Q                   # thevenin and rc2; at the model's level unless
    capacity_level: cell | pack      #   capacity_level says otherwise
    coulombic_efficiency: 1.0        # thevenin and rc2, optional
    ocv: {type: polynomial, level: cell | pack, coefficients: [k0, ..., kn]}
       | {type: table, level: cell | pack, soc: [...], voltage_v: [...]}
    model:                           # level: cell | pack (default pack)
      {type: thevenin, level, soc: [...] (optional), r0_ohm, rp_ohm, cp_f}
      {type: rc2, level, soc: [...] (optional), r0_ohm, r1_ohm, c1_f, r2_ohm, c2_f}
      {type: nasa_circuit, level, qmax_c, cmax_c, ccb0_f, ccb1_f, ccb2_f, ccb3_f, rs_ohm, cs_f,
       rcp0_ohm, rcp1_ohm, rcp2, ccp0_f, ccp1_f, ccp2, rp_ohm}
    limits: {v_eod_v, v_max_v, soc_floor}
    filter: {initial_std: [one per state], process_noise_density: [one per state],
             voltage_noise_std_v, current_noise_std_a}

thevenin and rc2 parameters are numbers (constants) or lists with one value per `model.soc`
breakpoint (linear interpolation, clamped at the ends). A nasa_circuit model carries its own
open-circuit voltage (`qb/Cb`) and capacity (`cmax_c`), so `ocv`, `capacity_ah`,
`capacity_level` and `coulombic_efficiency` are refused for it. Its cell-to-pack scaling:
charges `qmax_c`, `cmax_c` x Np; capacitances `ccb*_f`, `ccp0_f`, `ccp1_f`, `cs_f` x Np/Ns;
resistances `rs_ohm`, `rcp0_ohm`, `rcp1_ohm`, `rp_ohm` x Ns/Np; the exponents `rcp2`, `ccp2`
unchanged (they act on SOC). This keeps every capacitor voltage x Ns and every time constant
unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bhm_nodes.models import BatteryModel, NasaCircuitModel, Rc2Model, TheveninModel
from bhm_nodes.models.ocv import OcvCurve, PolynomialOcv, TableOcv


MODEL_TYPES = ('thevenin', 'rc2', 'nasa_circuit')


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


def _get(section: dict[str, Any], key: str, where: str) -> Any:
    if not isinstance(section, dict):
        msg = f'{where} must be a mapping, got {type(section).__name__}'
        raise BatteryFileError(msg)
    if key not in section:
        msg = f'missing key {where}.{key}'
        raise BatteryFileError(msg)
    return section[key]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(section: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if default is not None and isinstance(section, dict) and key not in section:
        return default
    value = _get(section, key, where)
    if not _is_number(value):
        msg = f'{where}.{key} must be a number, got {value!r}'
        raise BatteryFileError(msg)
    return float(value)


def _numbers(section: dict[str, Any], key: str, where: str) -> tuple[float, ...]:
    value = _get(section, key, where)
    if not isinstance(value, list) or not all(_is_number(v) for v in value):
        msg = f'{where}.{key} must be a list of numbers, got {value!r}'
        raise BatteryFileError(msg)
    return tuple(float(v) for v in value)


def _positive(section: dict[str, Any], key: str, where: str) -> float:
    value = _number(section, key, where)
    if not (math.isfinite(value) and value > 0):
        msg = f'{where}.{key} must be a positive number, got {value!r}'
        raise BatteryFileError(msg)
    return value


def _level(section: dict[str, Any], where: str, default: str) -> str:
    level = section.get('level', default)
    if level not in ('cell', 'pack'):
        msg = f"{where}.level must be 'cell' or 'pack', got {level!r}"
        raise BatteryFileError(msg)
    return str(level)


def _ocv(section: dict[str, Any], series: int) -> OcvCurve:
    kind = _get(section, 'type', 'ocv')
    scale = float(series) if _level(section, 'ocv', 'cell') == 'cell' else 1.0
    if kind == 'polynomial':
        return PolynomialOcv(_numbers(section, 'coefficients', 'ocv'), scale=scale)
    if kind == 'table':
        return TableOcv(_numbers(section, 'soc', 'ocv'), _numbers(section, 'voltage_v', 'ocv'),
                        scale=scale)
    msg = f"ocv.type must be 'polynomial' or 'table', got {kind!r}"
    raise BatteryFileError(msg)


def _breakpoints(section: dict[str, Any]) -> tuple[float, ...]:
    """The `model.soc` breakpoints of SOC-dependent parameters; () when absent (constants)."""
    if 'soc' not in section:
        return ()
    bp = _numbers(section, 'soc', 'model')
    if not bp:
        msg = 'model.soc must list at least one SOC breakpoint (or be omitted for constants)'
        raise BatteryFileError(msg)
    if any(not 0.0 <= s <= 1.0 for s in bp) or any(b <= a for a, b in zip(bp, bp[1:])):
        msg = f'model.soc must be SOC fractions in [0, 1], strictly increasing, got {list(bp)}'
        raise BatteryFileError(msg)
    return bp


def _table(section: dict[str, Any], key: str, breakpoints: tuple[float, ...],
           scale: float) -> tuple[float, ...]:
    """A parameter given as a number (constant) or a list with one value per breakpoint."""
    where = f'model.{key}'
    value = _get(section, key, 'model')
    values = [value] if _is_number(value) else value
    if not isinstance(values, list) or not values or not all(_is_number(v) for v in values):
        msg = f'{where} must be a number or a list of numbers, got {value!r}'
        raise BatteryFileError(msg)
    if len(values) not in (1, len(breakpoints)):
        have = (f'model.soc has {len(breakpoints)} breakpoints' if breakpoints
                else 'model.soc is not given')
        msg = (f'{where} has {len(values)} values but {have}: give one value (a constant) or '
               'one per SOC breakpoint')
        raise BatteryFileError(msg)
    for k, v in enumerate(values):
        if not (math.isfinite(v) and v > 0):
            label = where if _is_number(value) else f'{where}[{k}]'
            msg = f'{label} must be a positive number, got {v!r}'
            raise BatteryFileError(msg)
    return tuple(float(v) * scale for v in values)


def _thevenin(section: dict[str, Any], ocv: OcvCurve, r_scale: float, capacity_ah: float,
              efficiency: float) -> TheveninModel:
    bp = _breakpoints(section)
    r0, rp, cp = (_table(section, key, bp, scale) for key, scale in
                  (('r0_ohm', r_scale), ('rp_ohm', r_scale), ('cp_f', 1.0 / r_scale)))
    constant = all(len(t) == 1 for t in (r0, rp, cp))
    return TheveninModel(
        ocv=ocv,
        r0_ohm=r0[0] if constant else r0,
        rp_ohm=rp[0] if constant else rp,
        cp_f=cp[0] if constant else cp,
        capacity_ah=capacity_ah,
        coulombic_efficiency=efficiency,
        soc_breakpoints=None if constant else bp,
    )


def _rc2(section: dict[str, Any], ocv: OcvCurve, r_scale: float, capacity_ah: float,
         efficiency: float) -> Rc2Model:
    bp = _breakpoints(section)
    tables = {key: _table(section, key, bp, scale) for key, scale in
              (('r0_ohm', r_scale), ('r1_ohm', r_scale), ('c1_f', 1.0 / r_scale),
               ('r2_ohm', r_scale), ('c2_f', 1.0 / r_scale))}
    constant = all(len(t) == 1 for t in tables.values())
    return Rc2Model(ocv=ocv, capacity_ah=capacity_ah, soc_breakpoints=() if constant else bp,
                    coulombic_efficiency=efficiency, **tables)


# Keys of a nasa_circuit model and how each scales from a cell to the pack (docs/equations.md, Conventions):
# charges x Np (capacity), capacitances x Np/Ns, resistances x Ns/Np, exponents unchanged
# (they act on SOC, which is the same for a cell and the pack).
_NASA_KEYS = {
    'qmax_c': 'charge', 'cmax_c': 'charge',
    'ccb0_f': 'capacitance', 'ccb1_f': 'capacitance', 'ccb2_f': 'capacitance',
    'ccb3_f': 'capacitance', 'rs_ohm': 'resistance', 'cs_f': 'capacitance',
    'rcp0_ohm': 'resistance', 'rcp1_ohm': 'resistance', 'rcp2': 'exponent',
    'ccp0_f': 'capacitance', 'ccp1_f': 'capacitance', 'ccp2': 'exponent',
    'rp_ohm': 'resistance',
}
_MUST_BE_POSITIVE = ('qmax_c', 'cmax_c', 'rs_ohm', 'cs_f', 'rp_ohm')


def _nasa_circuit(section: dict[str, Any], series: int, parallel: int,
                  level: str) -> NasaCircuitModel:
    scales = {'charge': float(parallel), 'capacitance': parallel / series,
              'resistance': series / parallel, 'exponent': 1.0}
    values = {}
    for key, kind in _NASA_KEYS.items():
        value = (_positive(section, key, 'model') if key in _MUST_BE_POSITIVE
                 else _number(section, key, 'model'))
        values[key] = value * (scales[kind] if level == 'cell' else 1.0)
    return NasaCircuitModel(**values)


def _model(data: dict[str, Any], series: int, parallel: int) -> BatteryModel:
    section = _get(data, 'model', 'battery')
    kind = _get(section, 'type', 'model')
    level = _level(section, 'model', 'pack')
    if kind not in MODEL_TYPES:
        msg = f'model.type {kind!r} is not supported (supported: {", ".join(MODEL_TYPES)})'
        raise BatteryFileError(msg)
    if kind == 'nasa_circuit':
        for key, why in (('ocv', 'its open-circuit voltage is qb/Cb(soc) of the model section'),
                         ('capacity_ah', 'its capacity is model.cmax_c'),
                         ('capacity_level', 'its capacity is model.cmax_c'),
                         ('coulombic_efficiency', 'the circuit has no efficiency parameter')):
            if key in data:
                msg = f'battery.{key} is not used by model.type nasa_circuit ({why}): remove it'
                raise BatteryFileError(msg)
        try:
            return _nasa_circuit(section, series, parallel, level)
        except BatteryFileError:
            raise
        except ValueError as err:
            msg = f'model: {err}'
            raise BatteryFileError(msg) from err
    capacity_ah = _positive(data, 'capacity_ah', 'battery')
    # The capacity is at the model's level unless `capacity_level` says otherwise (x Np from a
    # cell to the pack).
    capacity_level = data.get('capacity_level', level)
    if capacity_level not in ('cell', 'pack'):
        msg = f"battery.capacity_level must be 'cell' or 'pack', got {capacity_level!r}"
        raise BatteryFileError(msg)
    if capacity_level == 'cell':
        capacity_ah *= parallel
    efficiency = _number(data, 'coulombic_efficiency', 'battery', default=1.0)
    try:
        ocv = _ocv(_get(data, 'ocv', 'battery'), series)
    except BatteryFileError:
        raise
    except ValueError as err:
        msg = f'ocv: {err}'
        raise BatteryFileError(msg) from err
    r_scale = series / parallel if level == 'cell' else 1.0
    try:
        if kind == 'thevenin':
            return _thevenin(section, ocv, r_scale, capacity_ah, efficiency)
        return _rc2(section, ocv, r_scale, capacity_ah, efficiency)
    except BatteryFileError:
        raise
    except ValueError as err:
        msg = f'model: {err}'
        raise BatteryFileError(msg) from err


def battery_from_dict(data: Any, *, origin: str = '<dict>') -> Battery:
    """Build a validated `Battery` from the parsed YAML of a battery file."""
    try:
        if not isinstance(data, dict):
            msg = f'a battery file must be a YAML mapping, got {type(data).__name__}'
            raise BatteryFileError(msg)
        pack = data.get('pack', {'series': 1, 'parallel': 1})
        series_f = _number(pack, 'series', 'pack')
        parallel_f = _number(pack, 'parallel', 'pack')
        if series_f != int(series_f) or parallel_f != int(parallel_f):
            msg = f'pack.series and pack.parallel must be whole numbers, got {pack}'
            raise BatteryFileError(msg)
        series, parallel = int(series_f), int(parallel_f)
        if series < 1 or parallel < 1:
            msg = f'pack.series and pack.parallel must be >= 1, got {series} x {parallel}'
            raise BatteryFileError(msg)
        model = _model(data, series, parallel)
        limits = _get(data, 'limits', 'battery')
        tuning_section = _get(data, 'filter', 'battery')
        tuning = FilterTuning(
            initial_std=_numbers(tuning_section, 'initial_std', 'filter'),
            process_noise_density=_numbers(tuning_section, 'process_noise_density', 'filter'),
            voltage_noise_std_v=_number(tuning_section, 'voltage_noise_std_v', 'filter'),
            current_noise_std_a=_number(tuning_section, 'current_noise_std_a', 'filter',
                                        default=0.0),
        )
        return Battery(
            name=str(data.get('name', 'battery')),
            model=model,
            series=series,
            parallel=parallel,
            v_eod_v=_number(limits, 'v_eod_v', 'limits'),
            v_max_v=_number(limits, 'v_max_v', 'limits'),
            soc_floor=_number(limits, 'soc_floor', 'limits', default=0.0),
            tuning=tuning,
            source=str(data.get('source', '')).strip(),
        )
    except (ValueError, TypeError) as err:
        msg = f'battery file {origin}: {err}'
        raise BatteryFileError(msg) from err


def load_battery(path: str | Path) -> Battery:
    """Read and validate a battery file."""
    file = Path(path)
    try:
        text = file.read_text(encoding='utf-8')
    except OSError as err:
        msg = f'cannot read battery file {str(file)!r}: {err.strerror}'
        raise BatteryFileError(msg) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        msg = f'battery file {str(file)!r} is not valid YAML: {err}'
        raise BatteryFileError(msg) from err
    battery = battery_from_dict(data, origin=repr(str(file)))
    object.__setattr__(battery, 'path', file)
    return battery
