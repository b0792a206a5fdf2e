"""The learned compass of the canonical frame (services/embedding/compass.py)."""

from __future__ import annotations

import numpy as np
import torch

from services.core import motion
from services.embedding import compass, lmd
from services.embedding.invariance import circular_diff
from services.sim import localmap
from services.sim.workspaces import load_workspace


def _poses(ws, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = ws.free_bbox()
    pts = np.column_stack([rng.uniform(x0, x1, 20 * n), rng.uniform(y0, y1, 20 * n)])
    pts = pts[motion.disk_fits(ws, pts[:, 0], pts[:, 1])][:n]
    return np.column_stack([pts, rng.uniform(0, 360, len(pts))])


def test_the_label_is_the_quadrant_whose_world_direction_is_nearest_to_0_degrees():
    assert compass.world_quadrant([100.0, 0.0, 0.0, 350.0], [0.0, 10.0, 50.0, 20.0]).tolist() == [3, 0, 3, 0]


def test_candidate_k_is_the_map_in_the_frame_a0_plus_90_k():
    ws = load_workspace("apartment")
    maps = localmap.render_local_map(ws, _poses(ws, 4, 1), 51)
    a0, cands = compass.candidates(maps)
    assert cands.shape == (4, 4, 51, 51, 3)
    for k in range(4):
        np.testing.assert_array_equal(cands[:, k], lmd.rotate_frame(maps, a0 + 90.0 * k))


def test_phi_lies_on_the_wall_axes_and_turns_with_the_map_whatever_the_weights():
    ws = load_workspace("apartment")
    maps = localmap.render_local_map(ws, _poses(ws, 24, 2), 51)
    torch.manual_seed(0)
    model = compass.build_compass()  # untrained: the covariance must not depend on what it learned
    phi = compass.find_phi(model, maps)
    a0, _ = lmd.wall_axis(maps)
    assert np.allclose(np.abs((phi - a0 + 45.0) % 90.0 - 45.0), 0.0, atol=1e-6)
    turned = np.ascontiguousarray(np.rot90(maps, k=1, axes=(1, 2)))  # content turned CCW by 90
    d = np.abs(circular_diff(compass.find_phi(model, turned), phi + 90.0))
    assert np.mean(d <= 1.0) >= 0.95, d


def test_a_short_training_on_a_workspace_learns_its_world_quadrant_above_chance():
    ws = load_workspace("apartment")
    poses = _poses(ws, 1500, 3)
    maps = localmap.render_local_map(ws, poses, 51)
    model, metrics = compass.train_compass(maps, poses[:, 2], compass.Config(epochs=3))
    assert metrics["val_accuracy"] > 0.5  # chance is 0.25
    assert len(metrics["val_curve"]) == 3 and metrics["train_maps"] == len(poses) - 150
