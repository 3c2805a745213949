"""Grids over SOC x |current| x temperature (`bhm_nodes.models.tables.grid_*`), against scipy's
RegularGridInterpolator (an independent multilinear interpolation) with clamped arguments."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from bhm_nodes.models import tables


def block(axes: list[np.ndarray], values: np.ndarray, offset: int = 5) -> np.ndarray:
    """A parameter vector with padding before the grid block, as a model vector has."""
    sizes = [len(a) for a in axes]
    p = np.concatenate([np.full(offset, -7.0), np.array(sizes, dtype=float), *axes,
                        values.ravel()])
    assert len(p) == offset + tables.grid_size(*sizes)
    return p


AXES = [np.array([0.0, 0.2, 0.5, 1.0]), np.array([0.0, 5.0, 20.0, 60.0]),
        np.array([-10.0, 5.0, 25.0, 45.0])]


@pytest.mark.parametrize('shape', [(4, 4, 4), (4, 1, 1), (1, 4, 1), (4, 4, 1), (1, 1, 1),
                                   (4, 1, 4)])
def test_grid_matches_a_multilinear_reference(shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(3)
    axes = [a if n > 1 else a[1:2] for a, n in zip(AXES, shape)]
    values = rng.uniform(0.01, 0.05, size=shape)
    p = block(axes, values)
    # scipy needs >= 2 points per axis: a one-point axis is repeated (a constant along it).
    ref_axes = [a if len(a) > 1 else np.array([a[0], a[0] + 1.0]) for a in axes]
    ref_vals = values
    for k, a in enumerate(axes):
        if len(a) == 1:
            ref_vals = np.repeat(ref_vals, 2, axis=k)
    ref = RegularGridInterpolator(ref_axes, ref_vals)
    for s, i, t in rng.uniform([-0.2, -5.0, -30.0], [1.2, 80.0, 60.0], size=(200, 3)):
        point = [min(max(x, a[0]), a[-1]) for x, a in zip((s, i, t), ref_axes)]
        assert tables.grid_value(p, 5, s, i, t) == pytest.approx(float(ref(point)[0]),
                                                                rel=1e-12, abs=1e-15)


def test_soc_slope_is_the_segment_slope_and_zero_outside() -> None:
    rng = np.random.default_rng(4)
    values = rng.uniform(0.01, 0.05, size=(4, 4, 4))
    p = block(AXES, values)
    for s, i, t in rng.uniform([0.01, 0.0, -10.0], [0.99, 60.0, 45.0], size=(100, 3)):
        h = 1e-6
        numeric = (tables.grid_value(p, 5, s + h, i, t)
                   - tables.grid_value(p, 5, s - h, i, t)) / (2 * h)
        if not any(abs(s - b) < 2 * h for b in AXES[0]):
            assert tables.grid_slope_soc(p, 5, s, i, t) == pytest.approx(numeric, rel=1e-5)
    assert tables.grid_slope_soc(p, 5, 1.5, 10.0, 20.0) == 0.0
    assert tables.grid_slope_soc(p, 5, -0.1, 10.0, 20.0) == 0.0


def test_a_soc_only_grid_is_the_soc_table() -> None:
    xs, fs = AXES[0], np.array([0.03, 0.025, 0.02, 0.021])
    grid = block([xs, np.array([0.0]), np.array([25.0])], fs.reshape(4, 1, 1), offset=0)
    table = np.concatenate([xs, fs])
    for s in np.linspace(-0.1, 1.1, 37):
        assert tables.grid_value(grid, 0, s, 12.0, -3.0) == pytest.approx(
            tables.value(table, 0, 4, 4, s), rel=1e-14)
        assert tables.grid_slope_soc(grid, 0, s, 12.0, -3.0) == pytest.approx(
            tables.slope(table, 0, 4, 4, s), rel=1e-14)
