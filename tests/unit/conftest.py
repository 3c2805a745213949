"""Batteries shared by the unit tests of the predictors."""
from __future__ import annotations

from pathlib import Path

import pytest

from bhm_nodes.core.battery import Battery, load_battery

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture(scope='module')
def thevenin() -> Battery:
    """Paper 000's 6S pack (Thevenin 1RC)."""
    return load_battery(CONFIG / 'battery_paper000_6s.yaml')


@pytest.fixture(scope='module')
def edge() -> Battery:
    """Paper 002's Edge-540T battery (NASA circuit)."""
    return load_battery(CONFIG / 'battery_paper002_edge540t.yaml')
