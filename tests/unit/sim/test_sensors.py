"""A robot's own sensors in the renderers: local-map sensor and FPV camera (issue "step 12").

services/sim/localmap.py (section Sensor) and services/sim/render.py (section Camera).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.core.grid import FREE, OCCUPIED, Workspace
from services.sim.localmap import (
    LocalMapSensor,
    pixel_pitch_m,
    pixel_to_robot,
    render_local_map,
    sensor_pitch_m,
    sensor_side,
)
from services.sim.render import CAMERA_HEIGHT_M, HFOV_DEG, WALL_HEIGHT_M, render_fpv
from services.sim.workspaces import load_workspace

RED = (220, 20, 20)
FLOOR = np.uint8([[90, 60, 30], [30, 90, 60]])
CEILING = np.uint8([[200, 200, 240], [240, 200, 200]])
LIDAR_270 = LocalMapSensor(fov_deg=270.0, range_m=4.0, resolution_m=0.05, size=101)
"""The lidar_270 robot's sensor: 270 degrees, 4 m, 0.05 m per pixel, 101 x 101."""


def hall() -> Workspace:
    """An empty 10 x 6 m room, one-cell walls (the east one red), region 0 west of x = 5 m."""
    w, h = 100, 60
    occ = np.full((h, w), FREE, np.uint8)
    wall = np.full((h, w, 3), 100, np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    wall[:, -1] = RED
    region = np.zeros((h, w), np.int16)
    region[:, w // 2:] = 1
    return Workspace(name="hall", occupancy=occ, region=region, floor_rgb=FLOOR.copy(),
                     ceiling_rgb=CEILING.copy(), wall_rgb=wall, goal=(1.0, 1.0))


def free_poses(ws: Workspace, n: int, seed: int) -> np.ndarray:
    """n poses (x m, y m, psi deg) at random points of free cells, random headings."""
    rng = np.random.default_rng(seed)
    cells = np.argwhere(np.asarray(ws.occupancy) == FREE)[rng.integers(0, int((np.asarray(ws.occupancy) == FREE).sum()), n)]
    xy = (cells[:, ::-1] + rng.uniform(0.05, 0.95, (n, 2))) * ws.resolution + np.asarray(ws.origin)
    return np.c_[xy, rng.uniform(-360.0, 720.0, n)]


def known(m: np.ndarray) -> np.ndarray:
    return m.any(axis=-1)


def robot_frame(side: int, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance m, bearing deg) from the robot of every pixel centre of a side x side map."""
    r, c = np.indices((side, side))
    fwd, left = pixel_to_robot(side, r, c, pitch)
    return np.hypot(fwd, left), np.degrees(np.arctan2(left, fwd))


@pytest.mark.parametrize("size", [51, 33])
def test_no_sensor_and_the_default_sensor_give_todays_local_maps(size):
    ws = load_workspace("apartment")
    poses = free_poses(ws, 300, seed=size)
    poses[:60, :2] = np.round(poses[:60, :2], 1)  # pixel centres on cell boundaries, too
    today = render_local_map(ws, poses, size)
    assert np.array_equal(render_local_map(ws, poses, size, sensor=None), today)
    assert np.array_equal(render_local_map(ws, poses, size, sensor=LocalMapSensor()), today)
    assert np.array_equal(render_local_map(ws, poses, size, sensor=LocalMapSensor(fov_deg=360, range_m=2.7)), today)
    render_local_map(ws, poses[:4], sensor=LocalMapSensor(fov_deg=90.0, range_m=1.0, size=size))
    assert np.array_equal(render_local_map(ws, poses, size), today)  # the cache keys on the sensor


def test_the_default_camera_gives_todays_images():
    ws = load_workspace("apartment")
    poses = free_poses(ws, 64, seed=3)
    today = render_fpv(ws, poses)
    assert np.array_equal(render_fpv(ws, poses, camera_height_m=CAMERA_HEIGHT_M, hfov_deg=HFOV_DEG), today)
    render_fpv(ws, poses[:4], camera_height_m=0.3, hfov_deg=60.0)
    assert np.array_equal(render_fpv(ws, poses), today)  # the cache keys on the camera


def test_the_sensor_sets_the_rendered_side_and_pitch():
    assert (sensor_side(LIDAR_270, 51), sensor_pitch_m(LIDAR_270, 51)) == (101, 0.05)
    assert (sensor_side(None, 33), sensor_pitch_m(None, 33)) == (33, pixel_pitch_m(33))
    assert (sensor_side(LocalMapSensor(), 33), sensor_pitch_m(LocalMapSensor(), 33)) == (33, pixel_pitch_m(33))
    maps = render_local_map(hall(), [[5.03, 3.01, 10.0], [2.2, 2.2, 0.0]], size=51, sensor=LIDAR_270)
    assert maps.shape == (2, 101, 101, 3) and maps.dtype == np.uint8


def test_pixels_behind_a_270_degree_sensor_are_unknown():
    ws, poses = hall(), [[5.03, 3.01, 33.0], [2.47, 2.91, -120.0]]
    rho, bearing = robot_frame(101, 0.05)
    behind = np.abs(bearing) > 135.0 + 1e-6
    lidar = render_local_map(ws, poses, sensor=LIDAR_270)
    full = render_local_map(ws, poses, sensor=LocalMapSensor(range_m=4.0, resolution_m=0.05, size=101))
    for m, m_full in zip(lidar, full):
        assert not known(m[behind]).any()
        assert known(m_full[behind]).mean() > 0.5
        assert np.array_equal(m[~behind], m_full[~behind])  # an open hall: no wall at the wedge's edges


def test_no_pixel_farther_than_the_range_is_known():
    ws = hall()
    sensor = LocalMapSensor(range_m=1.5)
    m = render_local_map(ws, [[5.03, 3.01, 33.0]], sensor=sensor)[0]
    rho, _ = robot_frame(51, pixel_pitch_m(51))
    assert not known(m[rho > 1.5 + 1e-9]).any()
    assert known(m[rho <= 1.5]).all()  # open floor up to the range


def test_a_finer_sensor_shows_the_same_cells_on_the_pixels_it_shares():
    """Pixel (r, c) of the 51 x 51 map at 0.1 m and pixel (2r, 2c) of the 101 x 101 map at 0.05 m
    show the same robot-frame point. Here the two computations agree to the bit (0.05 is 0.1 / 2
    in binary too): measured 0 mismatches over these poses. The 1% allowance is for pitches that
    are not such exact ratios, where float32 rounding picks the other cell next to a wall."""
    ws = load_workspace("apartment")
    poses = free_poses(ws, 64, seed=7)
    coarse = render_local_map(ws, poses)
    fine = render_local_map(ws, poses, sensor=LocalMapSensor(resolution_m=0.05, size=101))[:, ::2, ::2]
    either = known(coarse) | known(fine)
    mismatch = (coarse != fine).any(axis=-1)
    assert either.sum() > 64 * 500
    assert mismatch.sum() <= 0.01 * either.sum()


@pytest.mark.parametrize(("height", "hfov"), [(0.3, 90.0), (0.5, 60.0), (CAMERA_HEIGHT_M, 90.0), (2.0, 120.0)])
def test_a_wall_at_known_depth_spans_the_rows_of_the_pinhole_model(height, hfov):
    """Rows whose centre lies in [cy - f (H - h) / D, cy + f h / D) show the wall, f = (S/2) / tan(hfov / 2):
    the horizon stays at cy, a lower camera sees the floor/wall boundary nearer the horizon."""
    size, depth = 64, 4.0  # camera 4 m from the east wall's face at x = 9.9 m, facing it
    img = render_fpv(hall(), [[9.9 - depth, 3.03, 0.0]], size=size, camera_height_m=height, hfov_deg=hfov)[0]
    f, cy = size / 2 / math.tan(math.radians(hfov / 2)), size / 2
    top, bottom = cy - f * (WALL_HEIGHT_M - height) / depth, cy + f * height / depth
    centres = np.arange(size) + 0.5
    assert np.abs(centres - top).min() > 0.05 and np.abs(centres - bottom).min() > 0.05  # no ties
    col = img[:, size // 2].astype(float)
    red = col @ np.asarray(RED, float) / (np.linalg.norm(col, axis=1) * np.linalg.norm(RED) + 1e-9) > 0.995
    assert np.array_equal(np.flatnonzero(red), np.flatnonzero((centres >= top) & (centres < bottom)))


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"camera_height_m": 0.0}, "camera_height_m"), ({"camera_height_m": WALL_HEIGHT_M}, "camera_height_m"),
    ({"camera_height_m": -0.3}, "camera_height_m"), ({"camera_height_m": math.nan}, "camera_height_m"),
    ({"hfov_deg": 9.0}, "hfov_deg"), ({"hfov_deg": 171.0}, "hfov_deg"), ({"hfov_deg": math.nan}, "hfov_deg"),
])
def test_a_camera_outside_the_walls_or_the_pinhole_range_is_refused(kwargs, name):
    with pytest.raises(ValueError, match=name):
        render_fpv(hall(), [[5.0, 3.0, 0.0]], **kwargs)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"fov_deg": 0.0}, "fov_deg"), ({"fov_deg": 361.0}, "fov_deg"), ({"range_m": 0.0}, "range_m"),
    ({"resolution_m": -0.05}, "resolution_m"), ({"size": 4}, "size"), ({"size": 50.5}, "size"),
])
def test_a_sensor_with_impossible_numbers_is_refused(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LocalMapSensor(**kwargs)
