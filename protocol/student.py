"""Student messages: any student, in any language, answers these."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_BATCH, MAX_TEMPERATURE


class StudentActRequest(Message):
    local_maps: Image = Field(description="uint8 RGB (N, S, S, 3) egocentric local maps, heading up")
    safe: NDArray = Field(description=f"bool (N, 13) safe mask, robot frame; N <= {MAX_BATCH}")
    temperature: float | None = Field(
        None, ge=0.0, le=MAX_TEMPERATURE,
        description="how the action is chosen from the safe probabilities p: drawn with probability proportional to "
                    "p^(1/temperature), or the most probable (ties to the lowest index) at 0; omitted: the student's own "
                    "(ours: services/student/mlp.py ACT_TEMPERATURE)")
    draws: NDArray | None = Field(
        None, description="float64 (N,) uniform numbers in [0, 1), one per map: the action is the first whose cumulative "
                          "probability (in index order 0..12) exceeds draw times the total, so equal draws give equal "
                          "actions; omitted: the student draws its own")


class StudentActReply(Message):
    actions: list[int] = Field(description="chosen safe action per map, robot frame, 0..12")
    probs: NDArray | None = Field(None, description="float32 (N, 13) action probabilities over the safe actions, robot "
                                                    "frame, at temperature 1 (the model's own)")
