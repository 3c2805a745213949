"""Nodes made in the test process, on a private ROS graph."""
from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import Iterator

import pytest

from tests.integration.conftest import Probe

from .checkout_nodes import Processes

_domains = itertools.count()


@pytest.fixture
def private_ros(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A ROS domain of this test's own (100..199), its own ROS_HOME, localhost discovery."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(100 + (os.getpid() + next(_domains)) % 100))
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture
def procs(private_ros: None, tmp_path: Path) -> Iterator[Processes]:
    p = Processes(tmp_path)
    yield p
    p.stop_all()


@pytest.fixture
def probe(private_ros: None) -> Iterator[Probe]:
    p = Probe()
    yield p
    p.close()
