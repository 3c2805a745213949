"""Checks of parsed configuration files, shared by battery files, flight plans and launch files.

Each check names the value by its path in the file (`model.r1_ohm`, `legs[2].power_w`) and
raises `SchemaError` with one line; the file readers prefix the file's name. An unknown key is
refused with the nearest allowed one ("did you mean ..."), at every level of nesting, so a
misspelt optional key is not silently replaced by its default.
"""
from __future__ import annotations

from collections.abc import Iterable
import difflib
import math
from typing import Any


class SchemaError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def show(value: Any, limit: int = 60) -> str:
    """`repr(value)`, cut to `limit` characters (error messages stay one short line)."""
    text = ' '.join(repr(value).split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


def join(where: str, key: str) -> str:
    """The path of `key` inside the section at `where` ('' is the top level)."""
    return f'{where}.{key}' if where else key


def mapping(value: Any, where: str) -> dict[str, Any]:
    """`value` if it is a mapping, else a `SchemaError` naming `where`."""
    if not isinstance(value, dict):
        msg = f'{where or "the file"} must be a mapping, got {type(value).__name__}'
        raise SchemaError(msg)
    return value


def nearest(key: str, allowed: Iterable[str]) -> str | None:
    """The allowed key closest to `key`, if one is close (difflib's ratio >= 0.6)."""
    found = difflib.get_close_matches(key, list(allowed), n=1)
    return found[0] if found else None


def reject_unknown(section: dict[str, Any], allowed: Iterable[str], where: str) -> None:
    """Refuse the first key of `section` not in `allowed`, with the nearest allowed one."""
    allowed = tuple(allowed)
    for key in section:
        if key in allowed:
            continue
        name = str(key)
        msg = f'unknown key {join(where, name)!r}'
        guess = nearest(name, allowed)
        if guess is not None:
            msg += f' (did you mean {join(where, guess)!r}?)'
        else:
            msg += f' (allowed: {", ".join(allowed)})'
        raise SchemaError(msg)


def require(section: dict[str, Any], key: str, where: str) -> Any:
    """`section[key]`, or a `SchemaError` saying that the key is missing."""
    mapping(section, where)
    if key not in section:
        msg = f'missing key {join(where, key)}'
        raise SchemaError(msg)
    return section[key]


def is_number(value: Any) -> bool:
    """True for an int or a float (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(section: dict[str, Any], key: str, where: str, *, default: float | None = None,
           positive: bool = False, nonnegative: bool = False) -> float:
    """A finite number at `section[key]` (or `default` when absent), optionally > 0 or >= 0."""
    if default is not None and isinstance(section, dict) and key not in section:
        return default
    value = require(section, key, where)
    label = join(where, key)
    if not is_number(value) or not math.isfinite(value):
        msg = f'{label} must be a finite number, got {show(value)}'
        raise SchemaError(msg)
    if positive and value <= 0:
        msg = f'{label} must be a positive number, got {show(value)}'
        raise SchemaError(msg)
    if nonnegative and value < 0:
        msg = f'{label} must be a number >= 0, got {show(value)}'
        raise SchemaError(msg)
    return float(value)


def numbers(section: dict[str, Any], key: str, where: str) -> tuple[float, ...]:
    """A list of finite numbers at `section[key]`."""
    value = require(section, key, where)
    if (not isinstance(value, list)
            or not all(is_number(v) and math.isfinite(v) for v in value)):
        msg = f'{join(where, key)} must be a list of finite numbers, got {show(value)}'
        raise SchemaError(msg)
    return tuple(float(v) for v in value)


def choice(section: dict[str, Any], key: str, where: str, choices: tuple[str, ...], *,
           default: str | None = None) -> str:
    """One of `choices` at `section[key]` (or `default` when absent)."""
    if default is not None and key not in section:
        return default
    value = require(section, key, where)
    if value not in choices:
        listed = ' or '.join(repr(c) for c in choices)
        msg = f'{join(where, key)} must be {listed}, got {show(value)}'
        raise SchemaError(msg)
    return str(value)
