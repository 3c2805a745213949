"""How a model is written in a battery file, declared as data, and the one reader and writer.

A model module declares a `ModelSchema`: the `model:` keys with their unit, range, whether a
key may be a table over `model.soc` breakpoints, and how each scales from a cell to a pack of
`Ns` in series and `Np` in parallel (docs/equations.md, Conventions); the battery-file keys
outside `model:` that it reads (an RC model's `capacity_ah`, `ocv`); and two functions, `build`
(values at the pack's level -> the model) and `export` (the model -> its values), the inverse
of each other. `read_model` and `write_model` are the same for every model, so the loader
(`bhm_nodes.core.battery`) has no per-model branch and `bhm-identify` writes its files through
the schema that reads them.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
import math
from typing import Any

from bhm_nodes.config.schema import (choice, is_number, mapping, numbers, reject_unknown,
                                     require, SchemaError, show)

LEVELS = ('cell', 'pack')

# Cell-to-pack factor of each kind of quantity, for a pack of `s` cells in series and `p` in
# parallel: every branch voltage x s, every current x p, every time constant unchanged.
SCALINGS: dict[str, Callable[[int, int], float]] = {
    'resistance': lambda s, p: s / p,
    'capacitance': lambda s, p: p / s,
    'charge': lambda s, p: float(p),
    'voltage': lambda s, p: float(s),
    'none': lambda s, p: 1.0,
}

Value = float | tuple[float, ...]


@dataclass(frozen=True)
class Parameter:
    """One key of a `model:` section."""

    key: str
    unit: str
    scaling: str                   # a key of SCALINGS
    positive: bool = True          # > 0 (else any finite number)
    table: bool = False            # a number, or one value per `model.soc` breakpoint
    default: float | None = None   # None: required
    aliases: tuple[str, ...] = ()  # former names, still read with a warning

    def __post_init__(self) -> None:
        if self.scaling not in SCALINGS:
            msg = f'{self.key}: scaling must be one of {sorted(SCALINGS)}, got {self.scaling!r}'
            raise ValueError(msg)


@dataclass(frozen=True)
class ModelValues:
    """A `model:` section read and scaled to the pack, with what the model reads outside it."""

    values: dict[str, Value]             # parameter key -> number or table, pack level
    breakpoints: tuple[float, ...]       # `model.soc` (() for constants)
    level: str
    series: int
    parallel: int
    battery: dict[str, Any]              # the whole file, for the keys in `battery_keys`


@dataclass(frozen=True)
class ModelSchema:
    """How one `model.type` is read from and written to a battery file."""

    type: str
    parameters: tuple[Parameter, ...]
    build: Callable[[ModelValues], Any]
    # export(model, level, series, parallel) -> (parameter values at the pack's level,
    # `model.soc` breakpoints, the `battery_keys` entries written at `level`)
    export: Callable[[Any, str, int, int],
                     tuple[dict[str, Value], tuple[float, ...], dict[str, Any]]]
    battery_keys: tuple[str, ...] = ()   # top-level keys the model reads
    refused: Mapping[str, str] = field(default_factory=dict)  # other models' keys -> why not

    @property
    def tables(self) -> bool:
        """Whether some parameter may be a table over `model.soc`."""
        return any(p.table for p in self.parameters)

    def keys(self) -> tuple[str, ...]:
        """The keys a `model:` section of this type may have (former names excluded)."""
        return (('type', 'level') + (('soc',) if self.tables else ())
                + tuple(p.key for p in self.parameters))


def _breakpoints(section: dict[str, Any]) -> tuple[float, ...]:
    if 'soc' not in section:
        return ()
    bp = numbers(section, 'soc', 'model')
    if not bp:
        msg = 'model.soc must list at least one SOC breakpoint (or be omitted for constants)'
        raise SchemaError(msg)
    if any(not 0.0 <= s <= 1.0 for s in bp) or any(b <= a for a, b in zip(bp, bp[1:])):
        msg = f'model.soc must be SOC fractions in [0, 1], strictly increasing, got {list(bp)}'
        raise SchemaError(msg)
    return bp


def _value(section: dict[str, Any], p: Parameter, key: str,
           breakpoints: tuple[float, ...]) -> Value:
    where = f'model.{p.key}'
    value = require(section, key, 'model')
    if not p.table:
        if not is_number(value) or not math.isfinite(value):
            msg = f'{where} must be a finite number, got {show(value)}'
            raise SchemaError(msg)
        if p.positive and not value > 0:
            msg = f'{where} must be a positive number, got {show(value)}'
            raise SchemaError(msg)
        return float(value)
    values = [value] if is_number(value) else value
    if not isinstance(values, list) or not values or not all(is_number(v) for v in values):
        msg = f'{where} must be a number or a list of numbers, got {show(value)}'
        raise SchemaError(msg)
    if len(values) not in (1, len(breakpoints)):
        have = (f'model.soc has {len(breakpoints)} breakpoints' if breakpoints
                else 'model.soc is not given')
        msg = (f'{where} has {len(values)} values but {have}: give one value (a constant) or '
               'one per SOC breakpoint')
        raise SchemaError(msg)
    for k, v in enumerate(values):
        if not math.isfinite(v) or (p.positive and not v > 0):
            label = where if is_number(value) else f'{where}[{k}]'
            kind = 'a positive number' if p.positive else 'a finite number'
            msg = f'{label} must be {kind}, got {show(v)}'
            raise SchemaError(msg)
    return tuple(float(v) for v in values)


def _scaled(value: Value, factor: float) -> Value:
    if isinstance(value, tuple):
        return tuple(v * factor for v in value)
    return value * factor


def read_model(schema: ModelSchema, battery: dict[str, Any], *, series: int,
               parallel: int) -> tuple[Any, list[str]]:
    """Build the model of `battery['model']` (a `type: schema.type` section).

    Returns the model and the warnings to show (former key names that were read).
    """
    section = mapping(require(battery, 'model', ''), 'model')
    aliases = {a: p.key for p in schema.parameters for a in p.aliases}
    reject_unknown(section, schema.keys() + tuple(aliases), 'model')
    for key, why in schema.refused.items():
        if key in battery:
            msg = f'battery.{key} is not used by model.type {schema.type} ({why}): remove it'
            raise SchemaError(msg)
    level = choice(section, 'level', 'model', LEVELS, default='pack')
    breakpoints = _breakpoints(section) if schema.tables else ()
    renamed = []
    values: dict[str, Value] = {}
    for p in schema.parameters:
        key = p.key
        old = [a for a in p.aliases if a in section]
        if old and key in section:
            msg = f'model.{key} and its former name model.{old[0]} are both given: keep {key}'
            raise SchemaError(msg)
        if old:
            key = old[0]
            renamed.append((key, p.key))
        if key not in section and p.default is not None:
            value: Value = p.default
        else:
            value = _value(section, p, key, breakpoints)
        factor = SCALINGS[p.scaling](series, parallel) if level == 'cell' else 1.0
        values[p.key] = _scaled(value, factor)
    warnings = []
    if renamed:
        old_names = ', '.join(f'model.{old}' for old, _ in renamed)
        new_names = ', '.join(f'model.{new}' for _, new in renamed)
        warnings.append(f'{old_names}: former name(s), read as {new_names}; rename them')
    read = ModelValues(values=values, breakpoints=breakpoints, level=level, series=series,
                       parallel=parallel, battery=battery)
    try:
        return schema.build(read), warnings
    except SchemaError:
        raise
    except ValueError as err:
        msg = f'model: {err}'
        raise SchemaError(msg) from err


def _plain(value: Value) -> float | list[float]:
    return list(value) if isinstance(value, tuple) else value


def write_model(schema: ModelSchema, model: Any, *, level: str = 'pack', series: int = 1,
                parallel: int = 1) -> dict[str, Any]:
    """The battery-file keys of `model` (its `model:` section and `battery_keys`): the inverse
    of `read_model` for a pack of `series` x `parallel`, written at `level`."""
    choice({'level': level}, 'level', 'write_model', LEVELS)
    values, breakpoints, battery = schema.export(model, level, series, parallel)
    section: dict[str, Any] = {'type': schema.type, 'level': level}
    if breakpoints:
        section['soc'] = list(breakpoints)
    for p in schema.parameters:
        factor = SCALINGS[p.scaling](series, parallel) if level == 'cell' else 1.0
        section[p.key] = _plain(_scaled(values[p.key], 1.0 / factor))
    return {**battery, 'model': section}


__all__ = ['LEVELS', 'ModelSchema', 'ModelValues', 'Parameter', 'read_model', 'SCALINGS',
           'Value', 'write_model']
