"""Markers by folder (tests/unit -> unit, tests/integration -> integration), and how
pytest-xdist shares the tests out (`make test` runs two workers, `-n 2`).

The integration tests are one work unit: one worker runs them one after another (each starts a
graph of node processes with its own timing) while the other takes the unit tests, a module at
a time. (xdist's own `--dist loadgroup` does not group under pytest 9.2: pytest-xdist issue
1386.)
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        parts = Path(str(item.fspath)).parts
        for marker in ('unit', 'integration'):
            if marker in parts:
                item.add_marker(getattr(pytest.mark, marker))


@pytest.hookimpl(optionalhook=True)   # a hook of pytest-xdist: unknown without it
def pytest_xdist_make_scheduler(config: pytest.Config, log: Any) -> Any:
    """Scopes: all of tests/integration as one, else each test module (whatever `--dist`)."""
    from xdist.scheduler import LoadScopeScheduling

    class IntegrationTogether(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            if nodeid.startswith('tests/integration/'):
                return 'tests/integration'
            return super()._split_scope(nodeid)

    return IntegrationTogether(config, log)
