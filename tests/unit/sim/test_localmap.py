"""Egocentric local maps: frame, visibility, rotation, noise (services/sim/localmap.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.core.grid import FREE, OCCUPIED, UNKNOWN, Workspace
from services.sim.localmap import pixel_to_robot, render_local_map, robot_to_pixel
from services.sim.noise import LocalMapNoise

RED, GREEN, BLUE, YELLOW, PURPLE = (220, 20, 20), (20, 200, 20), (20, 20, 220), (210, 210, 20), (150, 60, 200)
FLOOR = np.uint8([[90, 60, 30], [30, 90, 60], [60, 30, 90]])
BLACK = (0, 0, 0)


def room() -> Workspace:
    """A 10 x 6 m room with one-cell walls of four colours, a purple partition at x = 5 m with a
    door at y in [2.5, 3.5), a grey pillar, and three floor regions."""
    w, h = 100, 60
    occ = np.full((h, w), FREE, np.uint8)
    wall = np.zeros((h, w, 3), np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    wall[0, :], wall[-1, :], wall[:, 0], wall[:, -1] = BLUE, YELLOW, GREEN, RED
    occ[:, 50] = OCCUPIED
    occ[25:35, 50] = FREE
    wall[:, 50] = PURPLE
    occ[40:44, 20:24] = OCCUPIED
    wall[40:44, 20:24] = (120, 120, 120)
    # Colour variation along the walls (as the generator paints panels), so rotations show.
    for i in range(0, w, 7):
        wall[0, i:i + 3] = (20, 120, 220)
        wall[-1, i:i + 3] = (230, 150, 20)
    region = np.zeros((h, w), np.int16)
    region[:, 50:] = 1
    region[:20, :30] = 2
    return Workspace(name="room", occupancy=occ, region=region, floor_rgb=FLOOR.copy(),
                     ceiling_rgb=FLOOR.copy(), wall_rgb=wall, goal=(1.0, 1.0))


def known(m: np.ndarray) -> np.ndarray:
    return m.any(axis=-1)


def test_centre_pixel_is_the_robots_cell_colour():
    ws = room()
    maps = render_local_map(ws, [[2.03, 3.07, 17.0], [7.21, 4.4, -100.0], [1.55, 1.55, 0.0]])
    assert tuple(maps[0, 25, 25]) == tuple(FLOOR[0])
    assert tuple(maps[1, 25, 25]) == tuple(FLOOR[1])
    assert tuple(maps[2, 25, 25]) == tuple(FLOOR[2])


def test_a_wall_one_metre_ahead_appears_ten_pixels_above_the_centre():
    # East wall cells span x in [9.9, 10.0): 1 m ahead of a robot at x = 8.93 facing +x.
    m = render_local_map(room(), [[8.93, 3.02, 0.0]])[0]
    col = m[:, 25]
    assert tuple(col[15]) == RED and tuple(col[16]) == tuple(FLOOR[1])
    assert not known(col[:15]).any()  # behind the wall (and the border): unknown


def test_columns_left_of_centre_are_the_robots_left():
    # Facing +x, the north wall (cells y in [5.9, 6.0)) is 1.0 m to the left: column 25 - 10.
    m = render_local_map(room(), [[2.53, 4.93, 0.0]])[0]
    row = m[25]
    assert known(row[15]) and tuple(row[16]) == tuple(FLOOR[0]) and not known(row[:15]).any()
    assert tuple(row[35]) == tuple(FLOOR[0])


def test_a_wall_occludes_the_cells_behind_it():
    # The partition at x = 5.0..5.1 m hides region 1 except through the door.
    ws = room()
    m = render_local_map(ws, [[4.23, 1.52, 0.0]])[0]
    r, c = np.indices(m.shape[:2])
    fwd, left = pixel_to_robot(51, r, c)
    # East of the partition (x > 5.23) and south of the door's sight lines (y < 2.42).
    behind = (fwd > 1.0) & (left < 0.9)
    assert not known(m[behind]).any()
    # ... while the partition itself is seen, in its own colour.
    purple = (m == PURPLE).all(axis=-1)
    assert purple.sum() >= 20 and (fwd[purple] > 0.7).all() and (fwd[purple] < 0.9).all()
    # Through the door (y in [2.5, 3.5)) a robot next to it sees region 1.
    m2 = render_local_map(ws, [[4.63, 3.02, 0.0]])[0]
    assert (m2 == FLOOR[1]).all(axis=-1).sum() > 50


def test_outside_the_2_5_m_disk_is_black():
    ws = room()
    ws.occupancy[1:-1, 1:-1] = FREE  # open 10 x 6 m hall: the whole disk is visible
    m = render_local_map(ws, [[5.03, 3.01, 33.0]])[0]
    r, c = np.indices(m.shape[:2])
    fwd, left = pixel_to_robot(51, r, c)
    rho = np.hypot(fwd, left)
    assert not known(m[rho > 2.5 + 1e-9]).any()
    assert known(m[rho <= 2.5]).all()


def test_visible_cells_carry_floor_and_wall_colours_only():
    ws = room()
    m = render_local_map(ws, [[4.43, 2.11, 71.0], [6.3, 4.1, 200.0]])
    palette = {tuple(x) for x in FLOOR} | {tuple(x) for x in ws.wall_rgb.reshape(-1, 3)} | {BLACK}
    assert {tuple(x) for x in m.reshape(-1, 3)} <= palette


def test_unknown_cells_stay_black():
    ws = room()
    ws.occupancy[30:32, 30:32] = UNKNOWN
    m = render_local_map(ws, [[2.53, 3.05, 0.0]])[0]
    # Cell (row 30, col 30) = x 3.0..3.1, y 3.0..3.1: 0.5 m ahead -> rows ~20, column ~25.
    assert not known(m[19:21, 24:26]).any()
    assert known(m[22:25, 25]).all()


def test_turning_30_degrees_rotates_the_map_clockwise_by_30_degrees():
    """map(psi + 30) ~ warpAffine(map(psi), getRotationMatrix2D(centre, -30)): a +30 degree
    (counter-clockwise) turn of the robot turns the map content 30 degrees clockwise on screen.

    Agreement = matching pixels / pixels known in both maps. Measured on this room over 40 random
    poses: 0.976 minimum, 0.987 mean for -30; the known masks overlap with IoU >= 0.959. The
    opposite sign gives 0.85 mean agreement (large one-colour floors agree anyway) at IoU 0.65, so
    the sign is asserted on matching pixels / pixels known in either map (0.96 vs about 0.55).
    """
    ws = room()
    rng = np.random.default_rng(11)
    scores = {-30.0: [], 30.0: []}
    n = 0
    while n < 12:
        x, y, psi = rng.uniform(0.5, 9.5), rng.uniform(0.5, 5.5), rng.uniform(0, 360)
        if ws.occupancy[int(y * 10), int(x * 10)] != FREE:
            continue
        n += 1
        a, b = render_local_map(ws, [[x, y, psi], [x, y, psi + 30.0]])
        for angle in scores:
            turned = cv2.warpAffine(a, cv2.getRotationMatrix2D((25.0, 25.0), angle, 1.0), (51, 51),
                                    flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            both, either = known(turned) & known(b), known(turned) | known(b)
            match = (turned[both] == b[both]).all(axis=-1)
            if angle == -30.0:
                assert both.sum() > 300 and match.mean() >= 0.9, (x, y, psi, match.mean())
            scores[angle].append(match.sum() / either.sum())
    assert np.mean(scores[-30.0]) >= 0.9
    assert np.mean(scores[30.0]) < np.mean(scores[-30.0]) - 0.2


def test_other_sizes_resample_the_same_disk():
    # Size 101: 0.05 m per pixel, so the wall 1 m ahead is 20 pixels above the centre (50, 50).
    m = render_local_map(room(), [[8.93, 3.02, 0.0]], size=101)[0]
    assert tuple(m[30, 50]) == RED and tuple(m[32, 50]) == tuple(FLOOR[1])
    assert not known(m[:29, 50]).any()
    assert m.shape == (101, 101, 3)


def test_pixel_and_robot_frames_are_inverse():
    r, c = robot_to_pixel(51, 1.0, -0.3)
    assert (r, c) == pytest.approx((15.0, 28.0))
    assert pixel_to_robot(51, r, c) == pytest.approx((1.0, -0.3))


def test_same_input_gives_identical_maps():
    ws = room()
    rng = np.random.default_rng(1)
    poses = np.c_[rng.uniform(0.3, 9.7, 32), rng.uniform(0.3, 5.7, 32), rng.uniform(-360, 720, 32)]
    assert np.array_equal(render_local_map(ws, poses), render_local_map(ws, poses))


def test_a_map_does_not_depend_on_the_rest_of_its_batch():
    ws = room()
    rng = np.random.default_rng(2)
    poses = np.c_[rng.uniform(0.3, 9.7, 40), rng.uniform(0.3, 5.7, 40), rng.uniform(0, 360, 40)]
    one_by_one = np.concatenate([render_local_map(ws, p[None]) for p in poses])
    assert np.array_equal(render_local_map(ws, poses), one_by_one)


def test_noise_with_the_same_seed_reproduces_and_none_is_exact():
    ws = room()
    poses = [[4.23, 1.52, 0.0], [6.71, 3.33, 47.0]]
    clean = render_local_map(ws, poses)
    a = render_local_map(ws, poses, noise=LocalMapNoise(), rng=np.random.default_rng(5))
    b = render_local_map(ws, poses, noise=LocalMapNoise(), rng=np.random.default_rng(5))
    c = render_local_map(ws, poses, noise=LocalMapNoise(), rng=np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, clean)
    assert np.array_equal(render_local_map(ws, poses, noise=None), clean)
    # Dropout alone removes about 5% of the known pixels and adds none.
    d = render_local_map(ws, poses, noise=LocalMapNoise(0.0, 0.0, 0.05), rng=np.random.default_rng(5))
    assert not (known(d) & ~known(clean)).any()
    lost = (known(clean) & ~known(d)).sum() / known(clean).sum()
    assert 0.03 < lost < 0.07
    with pytest.raises(ValueError):
        render_local_map(ws, poses, noise=LocalMapNoise())
