"""The one YAML reader of the package: safe, and bounded in size, depth and alias expansion.

Every YAML file the package reads (battery files, flight plans, launch descriptions, mission
files) goes through `read_yaml_file` or `parse_yaml`. They use PyYAML's safe loader (no Python
objects) with three limits, so that a hostile or broken file fails fast, in bounded time and
memory, with one line that names the file:

- size: at most `MAX_BYTES` of text;
- depth: at most `MAX_DEPTH` nested collections, checked while the document is composed (before
  PyYAML's recursive composer and constructor could exhaust the stack);
- aliases: at most `MAX_ALIASES` alias references, and at most `MAX_NODES` nodes in the document
  once every alias is expanded ("billion laughs": nine levels of ten aliases are 10^9 nodes to
  whoever walks the result, although PyYAML itself shares them).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from yaml.events import AliasEvent, CollectionStartEvent

MAX_BYTES = 4 * 1024 * 1024
MAX_DEPTH = 64
MAX_ALIASES = 100
MAX_NODES = 1_000_000


class YamlFileError(ValueError):
    """A YAML file cannot be read, is not valid YAML, or exceeds a limit (one line)."""


class _Limit(yaml.YAMLError):
    """A limit of `_BoundedLoader` was exceeded (turned into a `YamlFileError`)."""

    def __init__(self, message: str, mark: yaml.Mark | None) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader that counts depth, aliases and expanded nodes while composing."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._aliases = 0
        self._expanded: dict[int, int] = {}     # id(node) -> its node count, aliases expanded

    def fetch_flow_collection_start(self, token_class: Any) -> None:
        # The scanner looks ahead over every open flow level for each token: refuse deep flow
        # nesting here, before that look-ahead grows quadratic.
        if self.flow_level >= MAX_DEPTH:
            msg = f'nested deeper than {MAX_DEPTH} levels'
            raise _Limit(msg, self.get_mark())
        super().fetch_flow_collection_start(token_class)

    def add_indent(self, column: int) -> bool:
        if len(self.indents) >= MAX_DEPTH:
            msg = f'nested deeper than {MAX_DEPTH} levels'
            raise _Limit(msg, self.get_mark())
        return bool(super().add_indent(column))

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        event = self.peek_event()
        if isinstance(event, AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                msg = f'more than {MAX_ALIASES} aliases'
                raise _Limit(msg, event.start_mark)
            return super().compose_node(parent, index)
        if isinstance(event, CollectionStartEvent):
            self._depth += 1
            if self._depth > MAX_DEPTH:
                msg = f'nested deeper than {MAX_DEPTH} levels'
                raise _Limit(msg, event.start_mark)
        try:
            node = super().compose_node(parent, index)
        finally:
            if isinstance(event, CollectionStartEvent):
                self._depth -= 1
        count = 1
        if isinstance(node, yaml.SequenceNode):
            count += sum(self._expanded.get(id(child), 1) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            count += sum(self._expanded.get(id(k), 1) + self._expanded.get(id(v), 1)
                         for k, v in node.value)
        if count > MAX_NODES:
            msg = f'more than {MAX_NODES} values once its aliases are expanded'
            raise _Limit(msg, event.start_mark)
        self._expanded[id(node)] = count
        return node


class _ReadableDumper(yaml.SafeDumper):
    """Block mappings, lists of numbers on one line."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in data)
    return dumper.represent_sequence('tag:yaml.org,2002:seq', data, flow_style=flow)


_ReadableDumper.add_representer(list, _represent_list)


def dump_yaml(data: Any) -> str:
    """`data` as YAML text that `parse_yaml` reads back to equal values: block mappings in
    their order, lists of numbers on one line, floats written exactly (PyYAML's repr)."""
    return yaml.dump(data, Dumper=_ReadableDumper, sort_keys=False, width=99,
                     default_flow_style=False, allow_unicode=False)


def _where(mark: yaml.Mark | None) -> str:
    return f' (line {mark.line + 1}, column {mark.column + 1})' if mark is not None else ''


def parse_yaml(text: str, *, origin: str = '<text>') -> Any:
    """Parse YAML text with the limits of this module; `YamlFileError` names `origin`."""
    if len(text) > MAX_BYTES:
        msg = f'{origin} is too large: {len(text)} characters (at most {MAX_BYTES})'
        raise YamlFileError(msg)
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_data()
    except _Limit as err:
        msg = f'{origin} is refused: {err.message}{_where(err.mark)}'
        raise YamlFileError(msg) from None
    except yaml.MarkedYAMLError as err:
        problem = ' '.join(str(err.problem or err.context or 'invalid YAML').split())
        msg = f'{origin} is not valid YAML: {problem}{_where(err.problem_mark)}'
        raise YamlFileError(msg) from None
    except yaml.YAMLError as err:
        msg = f'{origin} is not valid YAML: {" ".join(str(err).split())}'
        raise YamlFileError(msg) from None
    except RecursionError:          # a constructor path the depth limit does not cover
        msg = f'{origin} is refused: nested too deeply'
        raise YamlFileError(msg) from None
    finally:
        loader.dispose()


def read_yaml_file(path: str | Path, *, what: str = 'file') -> Any:
    """Read and parse a YAML file; `what` names it in errors ('battery file', 'flight plan')."""
    file = Path(path)
    origin = f'{what} {str(file)!r}'
    try:
        size = file.stat().st_size
        if size > MAX_BYTES:
            msg = f'{origin} is too large: {size} bytes (at most {MAX_BYTES})'
            raise YamlFileError(msg)
        text = file.read_text(encoding='utf-8')
    except OSError as err:
        msg = f'cannot read {origin}: {err.strerror or err}'
        raise YamlFileError(msg) from None
    except UnicodeDecodeError as err:
        msg = f'{origin} is not UTF-8 text: {err.reason} at byte {err.start}'
        raise YamlFileError(msg) from None
    return parse_yaml(text, origin=origin)
