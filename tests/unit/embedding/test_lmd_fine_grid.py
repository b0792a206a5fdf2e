"""The LMD place cells: the paper's 10 x 5 cut finer where its cells are large (the local-map classifier only)."""

from __future__ import annotations

import numpy as np
import pytest

from services.embedding import train_lmd
from services.embedding.artefacts import embed_lmd, load_artefact
from services.embedding.places import PlaceGrid, fits_from_occupancy

BBOX = (0.0, 0.0, 10.0, 5.0)
COARSE = PlaceGrid.from_bbox(BBOX)
FINE = PlaceGrid.from_bbox(BBOX, 20, 10)


def test_fine_layout_and_its_two_by_two_containment():
    assert (FINE.n_cols, FINE.n_rows, FINE.n_cells) == (20, 10, 200)
    assert FINE.cell_size == (0.5, 0.5)
    tall = PlaceGrid.from_bbox((0.0, 0.0, 3.0, 9.0), 20, 10)
    assert (tall.n_cols, tall.n_rows) == (10, 20)
    assert PlaceGrid.from_bbox(BBOX) == PlaceGrid.from_bbox(BBOX, 10, 5)  # the default is the paper's
    coarse_of = FINE.coarse_cell(np.arange(200), COARSE)
    assert np.all(np.bincount(coarse_of, minlength=50) == 4)
    # a point's fine cell lies in its coarse cell
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 10, 500), rng.uniform(0, 5, 500)
    np.testing.assert_array_equal(FINE.coarse_cell(FINE.cell_of(x, y), COARSE), COARSE.cell_of(x, y))
    assert PlaceGrid.from_dict(FINE.to_dict()) == FINE
    with pytest.raises(ValueError):
        PlaceGrid.from_bbox(BBOX, 5, 10)
    with pytest.raises(ValueError):
        FINE.coarse_cell(0, PlaceGrid.from_bbox((0.0, 0.0, 9.0, 5.0)))


def test_the_paper_cells_stay_where_no_side_exceeds_cell_max_m():
    small = PlaceGrid.from_bbox((0.0, 0.0, 12.5, 6.25))  # cells of 1.25 x 1.25 m
    assert train_lmd.lmd_grid(train_lmd.Config(), small) == small


def test_a_side_longer_than_cell_max_m_is_cut_in_two():
    assert train_lmd.lmd_grid(train_lmd.Config(cell_max_m=0.5), COARSE) == FINE  # cells of 1 x 1 m
    wide = PlaceGrid.from_bbox((0.0, 0.0, 20.0, 5.0))  # cells of 2 x 1 m: only x is cut
    got = train_lmd.lmd_grid(train_lmd.Config(cell_max_m=1.25), wide)
    assert (got.n_cols, got.n_rows, got.bbox) == (20, 5, wide.bbox)
    assert max(got.cell_size) <= 1.25


def test_no_side_is_cut_in_more_than_max_split_parts():
    big = PlaceGrid.from_bbox((0.0, 0.0, 100.0, 50.0))  # cells of 10 x 10 m
    got = train_lmd.lmd_grid(train_lmd.Config(), big)
    assert (got.n_cols, got.n_rows) == (20, 10)
    got3 = train_lmd.lmd_grid(train_lmd.Config(max_split=3), big)
    assert (got3.n_cols, got3.n_rows) == (30, 15)


def test_cell_max_m_zero_keeps_the_paper_cells():
    big = PlaceGrid.from_bbox((0.0, 0.0, 100.0, 50.0))
    assert train_lmd.lmd_grid(train_lmd.Config(cell_max_m=0), big) == big


def test_explicit_counts_override_cell_max_m():
    assert train_lmd.lmd_grid(train_lmd.Config(grid_long=20, grid_short=10, cell_max_m=100), COARSE) == FINE
    assert train_lmd.lmd_grid(train_lmd.Config(grid_long=10, grid_short=5, cell_max_m=0.1), COARSE) == COARSE
    with pytest.raises(ValueError, match="go together"):
        train_lmd.lmd_grid(train_lmd.Config(grid_long=20), COARSE)


def _render(poses, kind, *, size, noise=False, seed=0):
    """Local maps whose colour encodes the position (a disk of one colour, a wedge for the heading)."""
    assert kind == "local_map"
    c = (size - 1) / 2
    rows, cols = np.mgrid[0:size, 0:size]
    disk = np.hypot(rows - c, cols - c) <= c + 0.5
    out = np.zeros((len(poses), size, size, 3), np.uint8)
    for k, (x, y, _) in enumerate(np.asarray(poses)):
        out[k][disk] = (int(20 * x) % 256, int(40 * y) % 256, 128)
    return out


def test_lmd_trainer_with_the_fine_grid(tmp_path):
    free = np.ones((50, 100), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    fits = fits_from_occupancy(free, (0.0, 0.0), 0.1, 0.18)
    cfg = train_lmd.Config(workspace="toy", epochs=1, per_class=1, val_per_class=1, width=8,
                           grid_long=20, grid_short=10, frame_bins=1, data_dir=str(tmp_path))
    m = train_lmd.train(cfg, _render, COARSE, fits)
    art = load_artefact(m["artefact"], "toy", "lmd")
    assert art.grid == FINE and art.meta["n_classes"] == 200
    _, rre, _ = embed_lmd(art.model, _render(np.array([[2.0, 2.0, 0.0]]), "local_map", size=51), 5)
    assert rre.shape == (1, 200)
    assert any("g20x10" in p.name for p in tmp_path.glob("*.npz"))  # its own data cache
