"""The robot's disk, its actions and the bumper (services.core.motion)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from services.core import geodesic, motion
from services.core.grid import FREE, ROBOT_RADIUS_M, cell_to_world
from services.embedding.places import fits_from_occupancy
from services.sim import maps
from tests.unit.worlds import from_ascii

ROOM = from_ascii(
    """
######################
#....................#
#..##........?.......#
#..##....#...........#
#........#.....###...#
#........#...........#
#....................#
#...####.......#.....#
#..............#.....#
######################
""",
    scale=3,
    name="room",
)


def _squares(ws):
    """(M, 4) boxes x0, y0, x1, y1 of every non-free cell."""
    rows, cols = np.nonzero(ws.occupancy != FREE)
    r = ws.resolution
    x0 = ws.origin[0] + cols * r
    y0 = ws.origin[1] + rows * r
    return np.column_stack([x0, y0, x0 + r, y0 + r])


SQUARES = _squares(ROOM)


def overlaps_brute(ws, pts: np.ndarray, radius: float = ROBOT_RADIUS_M) -> np.ndarray:
    """bool (N,): the disk at each point overlaps a non-free square or leaves the grid."""
    x, y = pts[:, 0, None], pts[:, 1, None]
    gx = np.maximum(0.0, np.maximum(SQUARES[:, 0] - x, x - SQUARES[:, 2]))
    gy = np.maximum(0.0, np.maximum(SQUARES[:, 1] - y, y - SQUARES[:, 3]))
    hit = (gx * gx + gy * gy < radius * radius - 1e-12).any(axis=1)
    h, w = ws.shape
    r = ws.resolution
    out = (pts[:, 0] - radius < 0) | (pts[:, 1] - radius < 0)
    out |= (pts[:, 0] + radius > w * r) | (pts[:, 1] + radius > h * r)
    return hit | out


def _fitting_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    h, w = ROOM.shape
    p = np.column_stack([rng.uniform(0, w * 0.1, 20 * n), rng.uniform(0, h * 0.1, 20 * n), rng.uniform(0, 360, 20 * n)])
    return p[motion.disk_fits(ROOM, p[:, 0], p[:, 1])][:n]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    x=st.floats(0.0, 6.6), y=st.floats(0.0, 3.0), psi=st.floats(0.0, 360.0, exclude_max=True),
    actions=st.lists(st.integers(0, 12), min_size=1, max_size=8), seed=st.integers(0, 2**32 - 1),
)
def test_bumper_never_lets_the_disk_overlap_a_non_free_cell(x, y, psi, actions, seed):
    start = np.array([x, y, psi])
    assume(not overlaps_brute(ROOM, start[None, :2])[0])
    rng = np.random.default_rng(seed)
    pose = start
    for a in actions:
        new, _ = motion.apply_action(ROOM, pose, a, rng)
        t = np.linspace(0.0, 1.0, 201)[:, None]
        path = pose[None, :2] * (1 - t) + new[None, :2] * t  # every 2.5 mm along the straight move
        assert not overlaps_brute(ROOM, path).any(), (pose, a, new)
        assert not overlaps_brute(ROOM, new[None, :2])[0]
        pose = new


def test_every_clearance_rule_of_the_disk_agrees_with_the_brute_force_distance_to_obstacle_squares():
    """One truth (distance to the nearest non-free cell square), five rules that must agree:
    motion.clearance_m and maps.point_clearance_m are exact; motion.disk_fits (the bumper's raster)
    never lets the disk overlap and is at most 5 cm conservative; places.fits_from_occupancy is
    exact; geodesic.traversable is free cells whose centres have the robot's clearance."""
    rng = np.random.default_rng(2)
    h, w = ROOM.shape
    pts = np.column_stack([rng.uniform(0.3, 6.3, 4000), rng.uniform(0.3, 2.7, 4000)])
    x, y = pts[:, 0, None], pts[:, 1, None]
    gx = np.maximum(0.0, np.maximum(SQUARES[:, 0] - x, x - SQUARES[:, 2]))
    gy = np.maximum(0.0, np.maximum(SQUARES[:, 1] - y, y - SQUARES[:, 3]))
    brute = np.hypot(gx, gy).min(axis=1)

    np.testing.assert_allclose(motion.clearance_m(ROOM, pts[:, 0], pts[:, 1]), np.minimum(brute, 0.5), atol=1e-12)
    scalar = [maps.point_clearance_m(ROOM, float(px), float(py)) for px, py in pts[:300]]
    np.testing.assert_allclose(scalar, np.minimum(brute[:300], 2.0), atol=1e-9)

    fits = motion.disk_fits(ROOM, pts[:, 0], pts[:, 1])
    assert (brute[fits] >= ROBOT_RADIUS_M).all() and fits[brute >= ROBOT_RADIUS_M + 0.05].all()
    assert not overlaps_brute(ROOM, pts[fits]).any()
    outside = np.array([[-1.0, 1.0], [1.0, -1.0], [w * 0.1 + 1.0, 1.0]])
    assert not motion.disk_fits(ROOM, outside[:, 0], outside[:, 1]).any()

    exact = fits_from_occupancy(ROOM.free, ROOM.origin, ROOM.resolution, ROBOT_RADIUS_M)
    np.testing.assert_array_equal(exact(pts[:, 0], pts[:, 1]), brute > ROBOT_RADIUS_M)
    assert not exact(outside[:, 0], outside[:, 1]).any()

    rows, cols = np.mgrid[0:h, 0:w]
    cx, cy = cell_to_world(ROOM, rows.ravel(), cols.ravel())
    centre_clear = motion.clearance_m(ROOM, cx, cy).reshape(h, w)
    np.testing.assert_array_equal(geodesic.traversable(ROOM), ROOM.free & (centre_clear >= ROBOT_RADIUS_M))


def test_safe_action_moves_the_full_half_metre_without_collision():
    pose = np.array([1.5, 1.5, 0.0])  # open floor, facing +x
    new, collided = motion.apply_action(ROOM, pose, 1, np.random.default_rng(0))
    assert not collided
    np.testing.assert_allclose(new, [2.0, 1.5, 0.0], atol=1e-12)


def test_turn_is_counter_clockwise_before_the_move():
    pose = np.array([2.1, 1.5, 0.0])
    new, collided = motion.apply_action(ROOM, pose, 4, np.random.default_rng(0))  # +90 degrees
    assert not collided
    np.testing.assert_allclose(new, [2.1, 2.0, 90.0], atol=1e-12)


def test_unsafe_move_stops_at_contact_and_reports_collision():
    # the east wall's inner face is x = 6.3 m; the robot faces it 0.3 m away from contact
    pose = np.array([6.3 - ROBOT_RADIUS_M - 0.3, 1.5, 0.0])
    assert not motion.safe_mask(ROOM, pose)[0, 1]
    new, collided = motion.apply_action(ROOM, pose, 1, np.random.default_rng(0))
    assert collided
    assert 0.2 < new[0] - pose[0] < 0.3
    assert 6.3 - new[0] - ROBOT_RADIUS_M < 0.06  # stopped within a few cm of the wall
    assert new[1] == pytest.approx(1.5) and new[2] == 0.0


def test_safe_mask_agrees_with_the_bumper_for_every_fixed_action():
    poses = _fitting_poses(300)
    mask = motion.safe_mask(ROOM, poses)
    for k in range(1, 13):
        _, collided = motion.apply_actions(ROOM, poses, np.full(len(poses), k), np.random.default_rng(0))
        np.testing.assert_array_equal(mask[:, k], ~collided)


def test_theta_o_is_safe_exactly_when_some_fine_heading_is_safe():
    poses = _fitting_poses(300)
    np.testing.assert_array_equal(motion.safe_mask(ROOM, poses)[:, 0], motion.fine_safe(ROOM, poses).any(axis=1))


def test_theta_o_turns_by_a_multiple_of_5_degrees_and_never_collides_when_safe():
    poses = _fitting_poses(200)
    ok = motion.safe_mask(ROOM, poses)[:, 0]
    new, collided = motion.apply_actions(ROOM, poses, np.zeros(len(poses), int), np.random.default_rng(3))
    assert not collided[ok].any()
    turn = np.mod(new[:, 2] - poses[:, 2], 360.0)
    assert np.allclose(np.mod(turn + 1e-9, 5.0), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.hypot(*(new[ok, :2] - poses[ok, :2]).T), 0.5, atol=1e-12)


def test_theta_o_in_a_closet_turns_in_place_and_reports_collision():
    closet = from_ascii(
        """
########
#......#
#......#
#......#
#......#
#......#
#......#
########
"""
    )  # 0.6 m square: the disk fits at the centre but cannot move 0.5 m anywhere
    pose = np.array([0.4, 0.4, 10.0])
    assert motion.disk_fits(closet, [0.4], [0.4])[0]
    assert not motion.safe_mask(closet, pose).any()
    new, collided = motion.apply_action(closet, pose, 0, np.random.default_rng(0))
    assert collided
    assert new[:2].tolist() == pose[:2].tolist()
    assert np.isclose(np.mod(new[2] - 10.0, 5.0), 0.0) or np.isclose(np.mod(new[2] - 10.0, 5.0), 5.0)


def test_same_generator_seed_gives_the_same_theta_o_draws():
    poses = _fitting_poses(50)
    a = motion.apply_actions(ROOM, poses, np.zeros(50, int), np.random.default_rng(9))[0]
    b = motion.apply_actions(ROOM, poses, np.zeros(50, int), np.random.default_rng(9))[0]
    np.testing.assert_array_equal(a, b)


def test_per_pose_generators_make_each_pose_independent_of_the_batch():
    poses = _fitting_poses(10)
    rngs = [np.random.default_rng(k) for k in range(10)]
    batch = motion.apply_actions(ROOM, poses, np.zeros(10, int), rngs)[0]
    alone = motion.apply_actions(ROOM, poses[3:4], [0], [np.random.default_rng(3)])[0]
    np.testing.assert_array_equal(batch[3], alone[0])


def test_headings_are_normalised_to_0_360():
    pose = np.array([1.5, 1.5, 359.9999999999])
    new, _ = motion.apply_action(ROOM, pose, 12, np.random.default_rng(0))  # +330
    assert 0.0 <= new[2] < 360.0
    assert new[2] == pytest.approx(329.9999999999)
    assert motion.normalise_deg(-1e-17) == 0.0
    assert motion.normalise_deg(-30.0) == 330.0


def test_bad_actions_are_refused():
    with pytest.raises(ValueError):
        motion.apply_action(ROOM, [1.5, 1.5, 0.0], 13, np.random.default_rng(0))


def test_safe_mask_of_a_batch_equals_pose_by_pose():
    poses = _fitting_poses(64)
    batch = motion.safe_mask(ROOM, poses)
    assert np.array_equal(batch, np.concatenate([motion.safe_mask(ROOM, p[None]) for p in poses]))


def test_fit_raster_is_cached_per_workspace_object():
    assert motion.fit_raster(ROOM) is motion.fit_raster(ROOM)
    assert math.isclose(motion.fit_raster(ROOM).fine_m, 0.025)
