"""The 13 actions (DESIGN section 1), shared by every service and by foreign clients.

Index 0 is theta_o, a random turn among the collision-free headings, for fine adjustment in
narrow places. Index k = 1..12 turns by (k-1)*30 degrees counter-clockwise, relative to the
current heading (330 is -30). Every action is the turn followed by a straight move of
``STEP_M`` metres. This order makes a rotation of the frame by m*30 degrees a cyclic shift of
indices 1..12, with index 0 fixed.
"""

from __future__ import annotations

from enum import IntEnum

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
