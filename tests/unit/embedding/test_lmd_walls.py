"""The wall-aligned canonical frames of services/embedding/lmd.py (``criterion``, opt-in)."""

from __future__ import annotations

import numpy as np
import pytest

from services.core import motion
from services.embedding import lmd
from services.embedding.invariance import circular_diff, measure_invariance, measure_spatial_stability
from services.sim import localmap
from services.sim.workspaces import load_workspace

S = 51
C = (S - 1) / 2
WALLS = lmd.ReferenceRegion(criterion="walls_dipole")


def _world(n: int = 120) -> np.ndarray:
    """RGB image of a 12 x 12 m world at 0.1 m per pixel (row = y): four rooms, walls with a colour per cell."""
    rng = np.random.default_rng(0)
    img = np.zeros((n, n, 3), np.uint8)
    h = n // 2
    for q, (r0, c0) in enumerate([(0, 0), (0, h), (h, 0), (h, h)]):
        img[r0:r0 + h, c0:c0 + h] = [(200, 60, 60), (60, 160, 60), (70, 90, 200), (210, 190, 40)][q]
    wall = np.zeros((n, n), bool)
    wall[:2] = wall[-2:] = wall[:, :2] = wall[:, -2:] = True
    wall[h - 1:h + 1, :] = wall[:, h - 1:h + 1] = True
    wall[h - 1:h + 1, 20:32] = wall[70:82, h - 1:h + 1] = False
    wall[30:38, 30:34] = True
    img[wall] = rng.integers(30, 255, (int(wall.sum()), 3))
    return img


WORLD = _world()


def _maps(poses) -> np.ndarray:
    """Egocentric maps (robot at the centre, heading up) of poses (x px, y px, psi deg)."""
    rows, cols = np.mgrid[0:S, 0:S]
    fwd, left = (C - rows).ravel(), (C - cols).ravel()
    disk = np.hypot(fwd, left) <= C + 0.5
    out = np.zeros((len(poses), S * S, 3), np.uint8)
    for k, (x, y, psi) in enumerate(poses):
        p = np.radians(psi)
        wx = np.rint(x + np.cos(p) * fwd - np.sin(p) * left).astype(int)
        wy = np.rint(y + np.sin(p) * fwd + np.cos(p) * left).astype(int)
        ok = disk & (wx >= 0) & (wx < WORLD.shape[1]) & (wy >= 0) & (wy < WORLD.shape[0])
        out[k, ok] = WORLD[wy[ok], wx[ok]]
    return out.reshape(len(poses), S, S, 3)


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(15, 105, (n, 2)), rng.uniform(0, 360, n)]


def test_the_default_is_unchanged_and_settings_round_trip():
    assert lmd.DEFAULT_REGION.criterion == "entropy"
    assert "criterion" not in lmd.DEFAULT_REGION.to_dict()  # cache keys of existing regions unchanged
    for c in ("walls_entropy", "walls_dipole"):
        r = lmd.ReferenceRegion(criterion=c, sector_deg=180.0)
        assert lmd.ReferenceRegion.from_dict(r.to_dict()) == r
    with pytest.raises(ValueError):
        lmd.find_phi(np.zeros((1, S, S, 3), np.uint8), lmd.ReferenceRegion(criterion="compass"))


def test_a_learned_criterion_needs_its_model_and_the_others_refuse_one():
    maps = np.zeros((1, S, S, 3), np.uint8)
    with pytest.raises(ValueError, match="needs a trained compass"):
        lmd.find_phi(maps, lmd.ReferenceRegion(criterion="walls_compass"))
    with pytest.raises(ValueError, match="takes no compass"):
        lmd.find_phi(maps, lmd.DEFAULT_REGION, compass=lambda m, a0: np.zeros(len(m)))


def test_the_learned_criterion_takes_the_compass_phi_and_the_entropy_where_no_wall_is_seen():
    poses = _poses(6, 4)
    maps = np.concatenate([_maps(poses), np.full((1, S, S, 3), 120, np.uint8)])  # the last: one flat colour, no edge
    region = lmd.ReferenceRegion(criterion="walls_compass")
    phi = lmd.find_phi(maps, region, compass=lambda m, a0: np.full(len(m), 12.5))
    edges = lmd.wall_axis(maps)[1] > 0
    assert edges[:-1].sum() >= 3 and not edges[-1]
    assert np.allclose(phi[edges], 12.5)
    np.testing.assert_array_equal(phi[~edges], lmd.find_phi(maps[~edges], lmd.DEFAULT_REGION))


def test_the_wall_axis_is_the_world_axis_modulo_90():
    poses = _poses(40, 1)
    a0, strength = lmd.wall_axis(_maps(poses))
    assert np.all((a0 >= 0) & (a0 < 90))
    seen = strength > 0  # a place in mid-room may see floor only: no edges (the entropy decides there)
    assert seen.mean() > 0.8
    # the world's walls run along x and y: psi + a0 = 0 mod 90
    err = np.abs((poses[seen, 2] + a0[seen] + 45.0) % 90.0 - 45.0)
    assert np.median(err) < 3.0 and np.all(err < 12.0), err


@pytest.mark.parametrize("criterion", ["walls_entropy", "walls_dipole"])
def test_quarter_turns_are_exact_and_phi_sits_on_the_wall_axes(criterion):
    region = lmd.ReferenceRegion(criterion=criterion)
    maps = _maps(_poses(20, 2))
    phi = lmd.find_phi(maps, region)
    turned = np.ascontiguousarray(np.rot90(maps, k=1, axes=(1, 2)))  # content turned CCW by 90
    d = circular_diff(lmd.find_phi(turned, region), phi + 90.0)
    assert np.all(np.abs(d) <= 1.0), d
    a0, _ = lmd.wall_axis(maps)
    assert np.allclose(np.abs((phi - a0 + 45.0) % 90.0 - 45.0), 0.0, atol=1e-6)
    np.testing.assert_array_equal(phi, np.concatenate([lmd.find_phi(m[None], region) for m in maps]))


def test_fallbacks_are_deterministic():
    empty = np.zeros((2, S, S, 3), np.uint8)
    np.testing.assert_array_equal(lmd.find_phi(empty, WALLS), lmd.find_phi(empty))  # no edges: the entropy's
    one = np.zeros((1, S, S, 3), np.uint8)
    one[0, :, :20] = (60, 160, 60)  # one colour, one straight edge (to unknown: not counted)
    one[0, 5:45, 10:12] = (200, 200, 200)  # a grey wall: edges, and a zero dipole (no saturation)
    one[0][np.hypot(*(np.mgrid[0:S, 0:S] - C)) > C + 0.5] = 0
    np.testing.assert_array_equal(lmd.find_phi(one, WALLS), lmd.find_phi(one, WALLS))
    assert abs(lmd.chroma_dipole(np.zeros((1, S, S, 3), np.uint8))[0]) == 0.0


def _ws_render(ws):
    def render(poses, kind, *, size, noise=False, seed=0):
        return localmap.render_local_map(ws, poses, size)
    return render


def test_on_a_built_in_workspace_the_wall_frame_holds_still_under_small_moves():
    ws = load_workspace("office")
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = ws.free_bbox()
    pts = np.column_stack([rng.uniform(x0, x1, 4000), rng.uniform(y0, y1, 4000)])
    pts = pts[motion.disk_fits(ws, pts[:, 0], pts[:, 1])]
    fits = lambda x, y: motion.disk_fits(ws, x, y)  # noqa: E731
    base = measure_spatial_stability(_ws_render(ws), fits, pts[:400], False, seed=5)
    walls = measure_spatial_stability(_ws_render(ws), fits, pts[:400], False, seed=5, region=WALLS)
    assert walls["move_0_25_within_15"] >= base["move_0_25_within_15"] + 0.03, (walls, base)
    assert walls["move_0_25_median_deg"] < base["move_0_25_median_deg"]
    rot = measure_invariance(_ws_render(ws), pts[400:460], False, seed=5, region=WALLS)
    assert rot["agree_rate"] >= 0.7, rot
