"""LMD classes refined by the world direction of the canonical axis (``train_lmd.Config.frame_bins``)."""

from __future__ import annotations

import numpy as np

from services.embedding import train_lmd
from services.embedding.artefacts import embed_lmd, load_artefact
from services.embedding.dataset import PlaceData
from services.embedding.places import PlaceGrid, fits_from_occupancy


def test_frame_bins_are_centred_on_multiples_of_their_width():
    axis = np.array([0.0, 14.9, 15.1, 344.9, 345.1, 359.0, 90.0, -30.0])
    np.testing.assert_array_equal(train_lmd.frame_bin(axis, np.zeros_like(axis), 12), [0, 0, 1, 11, 0, 0, 3, 11])
    np.testing.assert_array_equal(train_lmd.frame_bin(np.array([0.0, 44.0, 46.0, 300.0]), np.zeros(4), 4), [0, 0, 1, 3])


def test_a_robot_turned_in_place_keeps_its_class():
    # an invariant frame: phi undoes the heading, so psi + phi is one world direction
    psi = np.arange(12) * 30.0
    phi = (100.0 - psi) % 360.0
    assert len(set(train_lmd.frame_bin(psi, phi, 12))) == 1


def test_labels_become_cell_times_bins_plus_bin():
    d = PlaceData(images=np.zeros((3, 1, 1, 3), np.uint8), labels=np.array([0, 4, 49]),
                  poses=np.array([[0, 0, 0.0], [0, 0, 90.0], [0, 0, 180.0]]), phi=np.array([0.0, 0.0, 30.0]), empty=[])
    np.testing.assert_array_equal(train_lmd.with_frame_bins(d, 12).labels, [0, 4 * 12 + 3, 49 * 12 + 7])
    assert train_lmd.with_frame_bins(d, 1).labels.tolist() == [0, 4, 49]


def _render(poses, kind, *, size, noise=False, seed=0):
    """Local maps whose colour encodes the position."""
    out = np.zeros((len(poses), size, size, 3), np.uint8)
    for k, (x, y, _) in enumerate(np.asarray(poses)):
        out[k, :, :] = (int(20 * x) % 256, int(40 * y) % 256, 128)
    return out


def test_the_artefact_has_cells_times_bins_classes_and_the_descriptor_that_many_dims(tmp_path):
    free = np.ones((50, 100), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    fits = fits_from_occupancy(free, (0.0, 0.0), 0.1, 0.18)
    cfg = train_lmd.Config(workspace="toy", epochs=1, per_class=2, val_per_class=1, width=8, frame_bins=12,
                           data_dir=str(tmp_path))
    m = train_lmd.train(cfg, _render, PlaceGrid.from_bbox((0.0, 0.0, 10.0, 5.0)), fits)
    art = load_artefact(m["artefact"], "toy", "lmd")
    assert art.meta["n_classes"] == 600 and art.meta["frame_bins"] == 12
    assert 0.0 <= m["lmd_top1"] <= m["lmd_cell_top1"] <= 1.0
    _, rre, top1 = embed_lmd(art.model, _render(np.array([[1.0, 1.0, 0.0]]), "local_map", size=51), k=20)
    assert rre.shape == (1, 600) and 0 <= int(top1[0]) < 600
