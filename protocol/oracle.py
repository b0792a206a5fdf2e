"""Oracle messages (training and evaluation only): geodesic distances, rewards, best actions."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Message, Pose, RobotName, Value
from protocol.limits import MAX_BATCH, MAX_BEST_ACTION_POSES, POSE_MARGIN_M

_BOUNDS = f"world frame; each within {POSE_MARGIN_M:g} m of the workspace's grid (InfoReply origin and grid shape)"


class DistanceRequest(Message):
    poses: list[Pose] = Field(min_length=1, max_length=MAX_BATCH, description=_BOUNDS)
    robot: RobotName = Field("paper", description="whose body the shortest paths keep clear (its radius)")


class DistanceReply(Message):
    distances_m: list[float | None] = Field(description="geodesic distance to the goal, metres; null where unreachable")


class Transition(Value):
    before: Pose
    after: Pose


class RewardRequest(Message):
    transitions: list[Transition] = Field(min_length=1, max_length=MAX_BATCH, description=f"poses {_BOUNDS}")


class RewardReply(Message):
    rewards_m: list[float] = Field(description="d(before) - d(after), metres of geodesic progress; 0 where either is unreachable")
    distances_m: list[float | None] = Field(description="d(after), metres")


class BestActionRequest(Message):
    poses: list[Pose] = Field(min_length=1, max_length=MAX_BEST_ACTION_POSES, description=_BOUNDS)
    robot: RobotName = Field("paper", description="the body and motion the best action is planned for")


class BestActionReply(Message):
    actions: list[int] = Field(description="best safe action per pose, robot frame, 0..12")
    distances_m: list[float | None] = Field(description="geodesic distance of each pose, metres")
