"""FPV rendering: the pinhole camera, ray casting, colours, noise (services/sim/render.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.core.grid import FREE, OCCUPIED, UNKNOWN, Workspace
from services.sim.noise import FpvNoise
from services.sim.render import (
    CAMERA_HEIGHT_M,
    UNKNOWN_WALL_RGB,
    WALL_HEIGHT_M,
    cast_rays,
    render_fpv,
    tables,
)

RED, GREEN, BLUE, YELLOW = (220, 20, 20), (20, 200, 20), (20, 20, 220), (210, 210, 20)
FLOOR = np.uint8([[90, 60, 30], [30, 90, 60]])
CEILING = np.uint8([[200, 200, 240], [240, 200, 200]])


def room(w_m: float = 10.0, h_m: float = 6.0, east=RED) -> Workspace:
    """A w x h metre room, one-cell walls: east (max x) ``east``, west green, south blue, north
    yellow; region 0 west of x = w/2, region 1 east of it; no inner walls."""
    w, h = int(round(w_m * 10)), int(round(h_m * 10))
    occ = np.full((h, w), FREE, np.uint8)
    wall = np.zeros((h, w, 3), np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    wall[0, :], wall[-1, :], wall[:, 0], wall[:, -1] = BLUE, YELLOW, GREEN, east
    region = np.zeros((h, w), np.int16)
    region[:, w // 2:] = 1
    return Workspace(name="room", occupancy=occ, region=region, floor_rgb=FLOOR.copy(),
                     ceiling_rgb=CEILING.copy(), wall_rgb=wall, goal=(1.0, 1.0))


def wall_rows(img: np.ndarray, u: int, colour) -> np.ndarray:
    """Rows of column u whose pixel is a shade of ``colour`` (cosine similarity > 0.995)."""
    col = img[:, u].astype(float) + 1e-9
    ref = np.asarray(colour, float)
    cos = col @ ref / (np.linalg.norm(col, axis=1) * np.linalg.norm(ref))
    return np.flatnonzero(cos > 0.995)


def is_dark_grey(pixel) -> bool:
    p = np.asarray(pixel, int)
    return p.max() <= max(UNKNOWN_WALL_RGB) and p.max() - p.min() <= 1


def test_same_input_gives_identical_images():
    ws = room()
    rng = np.random.default_rng(3)
    poses = np.c_[rng.uniform(0.5, 9.5, 16), rng.uniform(0.5, 5.5, 16), rng.uniform(-400, 400, 16)]
    assert np.array_equal(render_fpv(ws, poses), render_fpv(ws, poses))


def test_an_image_does_not_depend_on_the_rest_of_its_batch():
    ws = room()
    rng = np.random.default_rng(4)
    poses = np.c_[rng.uniform(0.5, 9.5, 40), rng.uniform(0.5, 5.5, 40), rng.uniform(0, 360, 40)]
    one_by_one = np.concatenate([render_fpv(ws, p[None], size=48) for p in poses])
    assert np.array_equal(render_fpv(ws, poses, size=48), one_by_one)


@pytest.mark.parametrize("size", [32, 33, 64, 224])
def test_sizes_give_right_shapes(size):
    img = render_fpv(room(), [[2.0, 3.0, 10.0], [5.0, 2.0, 200.0]], size=size)
    assert img.shape == (2, size, size, 3) and img.dtype == np.uint8


@pytest.mark.parametrize("d", [0.8, 1.0, 2.0, 3.7, 6.0])
def test_wall_pixel_height_matches_pinhole_formula(d):
    # East wall face at x = 9.9 m; camera d metres in front of it, facing +x.
    size = 64
    img = render_fpv(room(), [[9.9 - d, 3.03, 0.0]], size=size)[0]
    f, cy = size / 2, size / 2  # 90 degree FOV: f = (S/2) / tan(45 deg)
    rows = wall_rows(img, size // 2, RED)
    top = max(cy - f * (WALL_HEIGHT_M - CAMERA_HEIGHT_M) / d, 0.0)
    bottom = min(cy + f * CAMERA_HEIGHT_M / d, size)
    assert abs(rows.size - (bottom - top)) <= 1.0
    assert abs(rows.min() - top) <= 1.0 and abs(rows.max() + 1 - bottom) <= 1.0


def test_flat_wall_has_the_same_height_in_every_column():
    # Perpendicular depth, not distance along the ray: no fisheye bulge.
    img = render_fpv(room(), [[7.4, 3.03, 0.0]], size=64)[0]
    heights = [wall_rows(img, u, RED).size for u in range(64)]
    assert max(heights) - min(heights) <= 1


def test_columns_follow_pinhole_angles():
    # The east wall turns blue for y > 3.5: 1 m to the robot's left at 2 m depth, which the
    # pinhole model puts at u = cx - f * (1 / 2) = 16 for S = 64 (atan(0.5) = 26.6 deg).
    ws = room()
    ws.wall_rgb[35:, -1] = BLUE
    img = render_fpv(ws, [[7.9, 2.5, 0.0]], size=64)[0]
    assert wall_rows(img, 15, BLUE).size > 0 and wall_rows(img, 15, RED).size == 0
    assert wall_rows(img, 16, RED).size > 0 and wall_rows(img, 16, BLUE).size == 0


def test_wall_straight_ahead_shows_its_colour_in_the_centre_column():
    img = render_fpv(room(), [[8.0, 3.05, 0.0]], size=64)[0]
    centre = img[32, 32].astype(int)
    assert np.abs(centre - np.array(RED)).max() < 40


def test_left_of_the_image_is_the_robots_left():
    # Facing +x, the robot's left is +y: the north (yellow) wall shows on the left edge only.
    img = render_fpv(room(), [[5.0, 5.0, 0.0]], size=64)[0]
    assert wall_rows(img, 0, YELLOW).size > 0 and wall_rows(img, 63, YELLOW).size == 0


def test_floor_and_ceiling_show_the_region_colours():
    img = render_fpv(room(), [[2.0, 3.0, 0.0], [8.0, 3.0, 180.0]], size=64)
    for i, region in enumerate([0, 1]):
        bottom, top = img[i, -1, 32].astype(float), img[i, 0, 32].astype(float)
        floor = FLOOR[region].astype(float)
        assert np.allclose(bottom, floor, atol=1) or np.allclose(bottom, floor * 0.92, atol=1.5)
        assert np.allclose(top, CEILING[region], atol=1)


def test_unknown_cells_draw_as_dark_walls():
    ws = room()
    ws.occupancy[20:40, 80] = UNKNOWN
    img = render_fpv(ws, [[6.0, 3.0, 0.0]], size=64)[0]
    assert is_dark_grey(img[32, 32])


def test_grid_border_stops_rays_like_a_wall():
    ws = room()
    ws.occupancy[:] = FREE
    img = render_fpv(ws, [[5.0, 3.0, 90.0]], size=64)[0]
    assert is_dark_grey(img[32, 32])


def test_ray_casting_matches_dense_sampling():
    ws = room()
    ws.occupancy[10:20, 30:33] = OCCUPIED
    ws.occupancy[35, 60:70] = UNKNOWN
    tab = tables(ws)
    rng = np.random.default_rng(0)
    m = 200
    x0, y0 = rng.uniform(1.2, 100.8, m), rng.uniform(1.2, 60.8, m)
    ang = rng.uniform(0, 2 * math.pi, m)
    ang[:8] = np.arange(8) * math.pi / 4  # axis-aligned and diagonal rays
    t, cell, _ = cast_rays(tab, x0, y0, np.cos(ang), np.sin(ang))
    # Reference: march at 0.004 cells.
    s = np.arange(0, 130, 0.004)
    xs, ys = x0[:, None] + s * np.cos(ang)[:, None], y0[:, None] + s * np.sin(ang)[:, None]
    flat = np.floor(ys).astype(int) * tab.wp + np.floor(xs).astype(int)
    blocked = tab.blocked[np.clip(flat, 0, tab.blocked.size - 1)]
    first = blocked.argmax(axis=1)
    start_free = ~blocked[:, 0]
    assert np.all(np.abs(t - s[first])[start_free] <= 0.005)
    assert np.mean(cell == flat[np.arange(m), first]) > 0.99  # ties at exact corners may differ


def test_rays_from_cell_corners_along_the_axes_terminate():
    # cos(90 deg) is 6e-17, not 0: a ray on a cell boundary, running along it, must not stall.
    tab = tables(room())
    ang = np.radians(np.repeat([0.0, 90.0, 180.0, 270.0, 45.0, 135.0], 20))
    x0 = np.tile(np.arange(20.0, 40.0), 6)
    t, cell, _ = cast_rays(tab, x0, np.full(x0.size, 31.0), np.cos(ang), np.sin(ang))
    assert np.all(np.isfinite(t)) and np.all(t > 0) and tab.blocked[cell].all()


def test_noise_with_the_same_seed_reproduces_and_none_is_exact():
    ws = room()
    poses = [[2.0, 3.0, 10.0], [6.0, 2.0, 250.0]]
    clean = render_fpv(ws, poses)
    a = render_fpv(ws, poses, noise=FpvNoise(), rng=np.random.default_rng(7))
    b = render_fpv(ws, poses, noise=FpvNoise(), rng=np.random.default_rng(7))
    c = render_fpv(ws, poses, noise=FpvNoise(), rng=np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, clean)
    assert np.array_equal(render_fpv(ws, poses, noise=None), clean)
    with pytest.raises(ValueError):
        render_fpv(ws, poses, noise=FpvNoise())


def test_robot_inside_a_wall_sees_the_wall():
    img = render_fpv(room(), [[9.95, 3.0, 180.0]], size=32)[0]
    assert wall_rows(img, 16, RED).size == 32
