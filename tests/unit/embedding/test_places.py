"""Place classes and the pose sampler (services/embedding/places.py; docs/design.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.embedding.places import (
    PlaceGrid,
    fits_from_occupancy,
    sample_poses_per_class,
)

WIDE = PlaceGrid.from_bbox((0.0, 0.0, 10.0, 5.0))


def test_ten_cells_along_the_longer_side():
    assert (WIDE.n_cols, WIDE.n_rows) == (10, 5)
    tall = PlaceGrid.from_bbox((1.0, 2.0, 4.0, 12.0))
    assert (tall.n_cols, tall.n_rows) == (5, 10)
    assert WIDE.n_cells == 50 and WIDE.n_fpv_classes == 600
    with pytest.raises(ValueError):
        PlaceGrid.from_bbox((0.0, 0.0, 0.0, 1.0))


def test_cell_numbering_x_fastest_and_clipped():
    e = 1e-6
    assert WIDE.cell_of(0.0 + e, 0.0 + e) == 0
    assert WIDE.cell_of(10.0 - e, 0.0 + e) == 9
    assert WIDE.cell_of(0.0 + e, 1.0 + e) == 10  # one row up: +n_cols
    assert WIDE.cell_of(10.0 - e, 5.0 - e) == 49
    assert WIDE.cell_of(10.0, 5.0) == 49  # the far border belongs to the last cell
    assert WIDE.cell_of(-3.0, 99.0) == 40  # outside: clipped to the nearest border cell
    np.testing.assert_array_equal(WIDE.cell_of(np.array([0.5, 1.5, 2.5]), np.array([0.5, 0.5, 4.5])), [0, 1, 42])
    x0, y0, x1, y1 = WIDE.cell_bounds(42)
    assert (x0, y0, x1, y1) == (2.0, 4.0, 3.0, 5.0)
    assert np.allclose(WIDE.cell_centres()[42], (2.5, 4.5))


@pytest.mark.parametrize("psi,h", [(0, 0), (14.9, 0), (15, 1), (-15, 0), (-15.1, 11), (345, 0), (359.9, 0),
                                   (29.9, 1), (180, 6), (750, 1), (-90, 9)])
def test_heading_bin(psi, h):
    assert PlaceGrid.heading_bin(psi) == h


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 10), st.floats(0, 5), st.floats(-720, 720))
def test_fpv_class_layout(x, y, psi):
    pose = np.array([[x, y, psi]])
    i = int(WIDE.fpv_class(pose)[0])
    assert 0 <= i < 600
    assert i == int(WIDE.cell_of(x, y)) * 12 + int(WIDE.heading_bin(psi))
    assert int(WIDE.fpv_to_cell(i)) == int(WIDE.lmd_class(pose)[0]) == i // 12


def test_dict_round_trip():
    assert PlaceGrid.from_dict(WIDE.to_dict()) == WIDE


def _world():
    """10 x 5 m of free space at 0.1 m, a wall around it, and cell 23 (col 3, row 2) blocked."""
    free = np.ones((50, 100), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[20:30, 30:40] = False  # exactly cell 23 of the 10 x 5 grid
    return free, fits_from_occupancy(free, (0.0, 0.0), 0.1, 0.18)


def test_sampler_fills_every_class_with_room():
    free, fits = _world()
    grid = PlaceGrid.from_bbox((0.0, 0.0, 10.0, 5.0))
    s = sample_poses_per_class(fits, grid, 3, np.random.default_rng(0))
    assert s.empty == [23 * 12 + k for k in range(12)]
    counts = np.bincount(s.labels, minlength=600)
    assert np.all(counts[[i for i in range(600) if i // 12 != 23]] == 3) and counts[23 * 12:24 * 12].sum() == 0
    np.testing.assert_array_equal(grid.fpv_class(s.poses), s.labels)
    assert fits(s.poses[:, 0], s.poses[:, 1]).all()
    # heading uniform within the bin's +-15 degrees
    off = (s.poses[:, 2] - (s.labels % 12) * 30.0 + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(off) <= 15.0) and off.std() > 5.0


def test_sampler_lmd_classes_and_determinism():
    free, fits = _world()
    grid = PlaceGrid.from_bbox((0.0, 0.0, 10.0, 5.0))
    a = sample_poses_per_class(fits, grid, 4, np.random.default_rng(7), classes="lmd")
    b = sample_poses_per_class(fits, grid, 4, np.random.default_rng(7), classes="lmd")
    c = sample_poses_per_class(fits, grid, 4, np.random.default_rng(8), classes="lmd")
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)
    assert a.empty == [23]
    assert np.all(np.bincount(a.labels, minlength=50)[[c for c in range(50) if c != 23]] == 4)
    np.testing.assert_array_equal(grid.lmd_class(a.poses), a.labels)
    with pytest.raises(ValueError):
        sample_poses_per_class(fits, grid, 4, np.random.default_rng(0), classes="both")
