"""Robot bodies: the disk and how a subgoal is executed (services.core.body)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.core import body, geodesic, motion
from services.core.body import PAPER, Body
from tests.unit.worlds import rooms_world

WS = rooms_world()
FIELD = geodesic.distance_field(WS)
WIDE = Body(radius_m=0.30, motion="diff_drive")
SMALL = Body(radius_m=0.12, motion="holonomic", tick_m=0.25)


def _starts(n: int, seed: int = 0, bod: Body = PAPER) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = geodesic.StartSampler(WS, FIELD).sample(4 * n, rng)
    return poses[body.disk_fits(WS, bod, poses[:, 0], poses[:, 1])][:n]


def test_the_paper_body_moves_exactly_as_motion_does():
    poses = _starts(64)
    actions = np.arange(64) % 13
    a, ca = body.apply_actions(WS, PAPER, poses, actions, np.random.default_rng(3))
    b, cb = motion.apply_actions(WS, poses, actions, np.random.default_rng(3))
    assert np.array_equal(a, b) and np.array_equal(ca, cb)
    assert np.array_equal(body.safe_mask(WS, PAPER, poses), motion.safe_mask(WS, poses))


def test_a_diff_drive_subgoal_takes_several_ticks_and_bends():
    assert WIDE.ticks(0.0) > 5
    assert WIDE.ticks(180.0) > WIDE.ticks(30.0) > WIDE.ticks(0.0)
    end = body.ends(WIDE, np.zeros((1, 3)), np.array([30.0]))[0, 0]
    assert math.hypot(end[0] - 0.5 * math.cos(math.radians(30)), end[1] - 0.5 * math.sin(math.radians(30))) <= body.REACHED_M + 1e-9
    assert abs(end[2] - 30.0) > 5.0  # pure pursuit arrives along its arc, not at the bearing


def test_a_holonomic_body_keeps_its_heading_and_takes_two_ticks():
    assert SMALL.ticks(90.0) == 2
    end = body.ends(SMALL, np.array([[0.0, 0.0, 45.0]]), np.array([90.0]))[0, 0]
    assert end[2] == pytest.approx(45.0)
    assert np.hypot(end[0], end[1]) == pytest.approx(0.5)


def test_a_wider_body_has_no_more_safe_subgoals_than_the_paper_robot():
    poses = _starts(200, bod=WIDE)
    wide = body.safe_mask(WS, Body(radius_m=0.30), poses)
    paper = body.safe_mask(WS, PAPER, poses)
    assert not (wide[:, 1:] & ~paper[:, 1:]).any()
    assert (paper[:, 1:] & ~wide[:, 1:]).any()


@pytest.mark.parametrize("bod", [WIDE, SMALL], ids=["diff_drive", "holonomic"])
def test_safe_subgoals_never_collide_and_unsafe_ones_stop_at_contact(bod):
    poses = _starts(100, bod=bod)
    safe = body.safe_mask(WS, bod, poses)
    for k in range(1, 13):
        new, hit = body.apply_actions(WS, bod, poses, np.full(len(poses), k), np.random.default_rng(0))
        assert not hit[safe[:, k]].any()
        assert hit[~safe[:, k]].all()
        assert body.disk_fits(WS, bod, new[:, 0], new[:, 1]).all()


def test_theta_o_goes_to_a_safe_fine_bearing_drawn_from_the_episodes_generator():
    poses = _starts(20, bod=SMALL)
    zero = np.zeros(len(poses), dtype=int)
    a, hit_a = body.apply_actions(WS, SMALL, poses, zero, [np.random.default_rng([7, i]) for i in range(len(poses))])
    b, _ = body.apply_actions(WS, SMALL, poses, zero, [np.random.default_rng([7, i]) for i in range(len(poses))])
    assert np.array_equal(a, b)
    fine = body.fine_safe(WS, SMALL, poses)
    has = fine.any(axis=1)
    assert not hit_a[has].any()
    moved = np.hypot(a[:, 0] - poses[:, 0], a[:, 1] - poses[:, 1])
    assert np.allclose(moved[has], 0.5)


def test_a_diff_drive_too_fast_for_its_bumper_samples_is_refused():
    with pytest.raises(ValueError, match="per tick"):
        Body(motion="diff_drive", max_v_mps=2.0, rate_hz=10.0)
