"""Student messages: any student, in any language, answers these."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_BATCH


class StudentActRequest(Message):
    local_maps: Image = Field(description="uint8 RGB (N, S, S, 3) egocentric local maps, heading up")
    safe: NDArray = Field(description=f"bool (N, 13) safe mask, robot frame; N <= {MAX_BATCH}")


class StudentActReply(Message):
    actions: list[int] = Field(description="chosen safe action per map, robot frame, 0..12")
    probs: NDArray | None = Field(None, description="float32 (N, 13) action probabilities, robot frame")
