"""The oracle: rewards, best actions, start poses (services.oracle.planner)."""

from __future__ import annotations

import numpy as np
import pytest

from services.core import geodesic, motion
from services.oracle import planner
from tests.unit.worlds import from_ascii, rooms_world

WS = rooms_world()
FIELD = geodesic.distance_field(WS)


def test_oracle_rollouts_succeed_at_least_95_percent_in_a_flat_with_rooms_and_doors():
    rng = np.random.default_rng(0)
    starts = planner.sample_starts(WS, FIELD, 200, rng)
    res = planner.rollout(WS, FIELD, starts, rng, step_limit=50)
    assert res["success"].mean() >= 0.95
    assert (res["final_distance_m"][res["success"]] <= motion.SUCCESS_RADIUS_M + 1e-9).all()


def test_oracle_path_is_close_to_the_shortest_path():
    rng = np.random.default_rng(1)
    starts = planner.sample_starts(WS, FIELD, 100, rng, dist_range=(3.0, 8.0))
    res = planner.rollout(WS, FIELD, starts, rng)
    ok = res["success"]
    spl = np.where(ok, res["shortest_path_m"] / np.maximum(res["path_length_m"], res["shortest_path_m"]), 0.0)
    assert spl.mean() > 0.75


def test_reward_is_geodesic_progress_and_telescopes_over_an_episode():
    rng = np.random.default_rng(2)
    pose = planner.sample_starts(WS, FIELD, 1, rng)[0]
    start = pose.copy()
    total = 0.0
    for _ in range(10):
        a = planner.best_action(WS, FIELD, pose, rng)
        new, _ = motion.apply_action(WS, pose, a, rng)
        r = planner.reward(WS, FIELD, pose[None], new[None])[0]
        d = planner.distances(WS, FIELD, np.stack([pose, new]))
        assert r == pytest.approx(d[0] - d[1])
        total += r
        pose = new
    d = planner.distances(WS, FIELD, np.stack([start, pose]))
    assert total == pytest.approx(d[0] - d[1])


def test_best_action_is_always_safe():
    rng = np.random.default_rng(3)
    poses = planner.sample_starts(WS, FIELD, 300, rng, dist_range=(0.3, 10.0))
    acts = planner.best_actions(WS, FIELD, poses, rng)
    safe = motion.safe_mask(WS, poses)
    assert safe[np.arange(len(poses)), acts].all()


def test_best_action_finishes_when_one_move_reaches_the_goal():
    gx, gy = WS.goal
    pose = np.array([gx - 0.5, gy, 90.0])  # the goal is straight to the right: turn -90 = action 10
    assert planner.best_action(WS, FIELD, pose, np.random.default_rng(0)) == 10


def test_theta_o_is_chosen_when_no_fixed_action_is_safe():
    closet = from_ascii(
        """
############
#..........#
#..........#
#......G...#
#..........#
#..........#
############
"""
    )
    field = geodesic.distance_field(closet)
    pose = np.array([0.32, 0.35, 45.0])  # the 12 fixed moves all hit a wall, a fine heading does not
    safe = motion.safe_mask(closet, pose)[0]
    assert not safe[1:].any() and safe[0]
    assert planner.best_action(closet, field, pose, np.random.default_rng(0)) == 0


def test_sampled_starts_fit_are_reachable_and_within_the_distance_range():
    rng = np.random.default_rng(4)
    starts = planner.sample_starts(WS, FIELD, 500, rng, dist_range=(2.0, 5.0))
    assert starts.shape == (500, 3)
    assert motion.disk_fits(WS, starts[:, 0], starts[:, 1]).all()
    d = planner.distances(WS, FIELD, starts)
    assert ((d >= 2.0) & (d <= 5.0)).all()
    assert ((starts[:, 2] >= 0) & (starts[:, 2] < 360)).all()


def test_sampled_starts_are_deterministic_per_seed():
    a = planner.sample_starts(WS, FIELD, 20, np.random.default_rng(5))
    b = planner.sample_starts(WS, FIELD, 20, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)


def test_an_empty_distance_range_is_a_clear_error():
    with pytest.raises(ValueError, match="no start"):
        planner.sample_starts(WS, FIELD, 5, np.random.default_rng(0), dist_range=(80.0, 90.0))


@pytest.mark.parametrize("name", ["apartment", "office", "house"])
def test_oracle_succeeds_at_least_95_percent_on_the_built_in_workspaces(name):
    from services.sim.workspaces import load_workspace

    ws = load_workspace(name)
    field = geodesic.distance_field(ws)
    rng = np.random.default_rng(7)
    res = planner.rollout(ws, field, planner.sample_starts(ws, field, 100, rng), rng, step_limit=50)
    assert res["success"].mean() >= 0.95
