"""Markers by folder: tests/unit -> unit, tests/integration -> integration.

Under pytest-xdist (`make test` runs two workers with `--dist loadgroup`) the integration tests
form one group, so they run one after another in one worker (each starts a graph of node
processes with its own timing) while the other worker takes the unit tests.
"""
from __future__ import annotations

from pathlib import Path

import pytest


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        parts = Path(str(item.fspath)).parts
        for marker in ('unit', 'integration'):
            if marker in parts:
                item.add_marker(getattr(pytest.mark, marker))
        if 'integration' in parts:
            item.add_marker(pytest.mark.xdist_group('integration'))
