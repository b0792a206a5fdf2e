"""Carrying a teacher's target into the canonical frame of the local map (docs/design.md §7).

The teacher ranks actions in the robot's frame (action k >= 1 turns by (k-1)*30 degrees). The
student's actions are subgoals in the canonical frame of its local map, whose forward axis lies
at phi degrees counter-clockwise from the robot's heading (``embed/{ws}/lmd``). With
``m = shift_steps(phi)`` canonical action j is robot action ``1 + ((j-1) + m) mod 12`` and theta_o
(0) stays: ``protocol/actions.py`` holds the convention, for foreign students too.
"""

from __future__ import annotations

import numpy as np

from protocol.actions import canonical_to_robot_actions, robot_to_canonical_actions, shift_steps


def to_canonical(targets, safe, phi_deg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(targets float32 (N, 13), safe bool (N, 13), shift int64 (N,)) in the canonical frame,
    from robot-frame targets and safe masks and each map's phi (degrees)."""
    phi = np.asarray(phi_deg, dtype=np.float64).reshape(-1)
    t = robot_to_canonical_actions(np.asarray(targets, dtype=np.float32), phi).astype(np.float32)
    s = robot_to_canonical_actions(np.asarray(safe, dtype=bool), phi).astype(bool)
    return t, s, shift_steps(phi)


def to_robot(values, phi_deg) -> np.ndarray:
    """Canonical-frame (N, 13) values (a student's probabilities) back in the robot's frame."""
    return canonical_to_robot_actions(np.asarray(values), np.asarray(phi_deg, dtype=np.float64).reshape(-1))
