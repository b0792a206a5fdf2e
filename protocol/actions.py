"""The 13 actions (docs/design.md §1), shared by every service and by foreign clients.

Index 0 is theta_o, a random turn among the collision-free headings, for fine adjustment in
narrow places. Index k = 1..12 turns by (k-1)*30 degrees counter-clockwise, relative to the
current heading (330 is -30). Every action is the turn followed by a straight move of
``STEP_M`` metres. This order makes a rotation of the frame by m*30 degrees a cyclic shift of
indices 1..12, with index 0 fixed.

Read as subgoals (docs/design.md §13): action k = 1..12 is the point ``STEP_M`` away at bearing
(k-1)*30 degrees in the robot's frame (``subgoals_m``), theta_o the same distance at a random
safe bearing of the robot's own choosing. The paper's robot reaches a subgoal by turning on the
spot and driving straight; a robot of any other make drives there with its own controller, and
its safe mask says which subgoals its own body reaches without touching anything.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

NUM_ACTIONS = 13
STEP_M = 0.5
"""Length of the straight move after every turn, metres."""
TURN_STEP_DEG = 30


class Action(IntEnum):
    THETA_O = 0
    TURN_0 = 1
    TURN_30 = 2
    TURN_60 = 3
    TURN_90 = 4
    TURN_120 = 5
    TURN_150 = 6
    TURN_180 = 7
    TURN_210 = 8
    TURN_240 = 9
    TURN_270 = 10
    TURN_300 = 11
    TURN_330 = 12


def turn_degrees(action: int) -> float:
    """Relative turn of a fixed-heading action, degrees counter-clockwise (robot frame).

    theta_o (0) has no fixed turn: the simulator draws it among the safe headings.
    """
    if action == Action.THETA_O:
        raise ValueError("theta_o has no fixed turn; the simulator draws it among safe headings")
    if not 1 <= action <= 12:
        raise ValueError(f"action must be in 0..12, got {action}")
    return float((action - 1) * TURN_STEP_DEG)

# -- the action frame: robot <-> canonical (docs/design.md §7) ---------------------------------
# phi (degrees, counter-clockwise, robot frame) is the direction, seen from the robot, of the
# canonical frame's forward axis: the local map descriptor's phi (embed/{ws}/lmd). A direction
# theta in the robot frame is theta - phi in the canonical frame. Rounding phi to whole
# 30-degree steps makes the change of frame a cyclic shift of actions 1..12; theta_o (0) stays.

N_TURNS = 12
# fixed-heading actions 1..12, one per 30-degree step


def shift_steps(phi_deg) -> np.ndarray:
    """``m = round(phi / 30) mod 12`` (halves up): phi in whole 30-degree action steps."""
    return np.mod(np.floor(np.asarray(phi_deg, dtype=np.float64) / 30.0 + 0.5), N_TURNS).astype(np.int64)


def robot_to_canonical_actions(v, phi_deg) -> np.ndarray:
    """Carry (..., 13) action vectors from the robot frame into the canonical frame.

    Action k >= 1 points at robot-frame angle (k-1)*30, i.e. canonical angle (k-1)*30 - phi;
    with ``m = shift_steps(phi)`` canonical action j takes robot action
    ``1 + ((j-1) + m) mod 12``. Index 0 (theta_o) stays. ``phi_deg`` broadcasts over the rows.
    """
    v = np.asarray(v)
    m = np.broadcast_to(shift_steps(phi_deg), v.shape[:-1])
    j = np.arange(N_TURNS)
    src = 1 + (j[None, :] + m.reshape(-1, 1)) % N_TURNS
    flat = v.reshape(-1, v.shape[-1])
    out = flat.copy()
    out[:, 1:] = np.take_along_axis(flat, src, axis=1)
    return out.reshape(v.shape)


def canonical_to_robot_actions(v, phi_deg) -> np.ndarray:
    """Inverse of :func:`robot_to_canonical_actions`: robot action k takes canonical
    ``1 + ((k-1) - m) mod 12``; index 0 stays."""
    v = np.asarray(v)
    m = np.broadcast_to(shift_steps(phi_deg), v.shape[:-1])
    k = np.arange(N_TURNS)
    src = 1 + (k[None, :] - m.reshape(-1, 1)) % N_TURNS
    flat = v.reshape(-1, v.shape[-1])
    out = flat.copy()
    out[:, 1:] = np.take_along_axis(flat, src, axis=1)
    return out.reshape(v.shape)


def subgoals_m(actions) -> np.ndarray:
    """float32 (N, 2): the subgoal of each action as (forward, left) metres in the robot's frame;
    NaN for theta_o, whose bearing the robot draws among its safe ones."""
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    if a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS):
        raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}, got {a.tolist()}")
    rad = np.deg2rad((a - 1) * float(TURN_STEP_DEG))
    out = np.stack([STEP_M * np.cos(rad), STEP_M * np.sin(rad)], axis=1).astype(np.float32)
    out[a == 0] = np.nan
    return out.reshape(-1, 2)
