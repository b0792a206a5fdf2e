"""The action frame of the wire contract (protocol/actions.py): robot <-> canonical actions."""

import numpy as np

from protocol.actions import canonical_to_robot_actions, robot_to_canonical_actions, shift_steps


def test_action_frames():
    """phi = 30: the canonical axis is 30 degrees to the robot's left, i.e. the robot's action 2."""
    v = np.arange(13, dtype=float)[None]  # value k at robot action k
    c = robot_to_canonical_actions(v, 30.0)
    assert c[0, 0] == 0  # theta_o stays
    assert c[0, 1] == 2  # canonical "ahead" is robot action 2 (turn 30 CCW)
    assert c[0, 12] == 1  # canonical -30 is the robot's ahead
    np.testing.assert_array_equal(canonical_to_robot_actions(c, 30.0), v)
    rng = np.random.default_rng(0)
    vs, phis = rng.random((20, 13)), rng.uniform(0, 360, 20)
    np.testing.assert_array_equal(canonical_to_robot_actions(robot_to_canonical_actions(vs, phis), phis), vs)
    np.testing.assert_array_equal(shift_steps([0, 14.9, 15, 345, 359, 180]), [0, 0, 1, 0, 0, 6])
