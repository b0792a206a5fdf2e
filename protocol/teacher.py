"""Teacher messages: Q values, ranks and reciprocal-rank targets for first-person states."""

from __future__ import annotations

from pydantic import Field, model_validator

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_BATCH, MAX_TEACHER_PAIRS


class RanksRequest(Message):
    """States as 600-dim FPV embeddings, or first-person images (the teacher embeds them)."""

    states: NDArray | None = Field(None, description=f"float32 (N, 600) FPV RRE; N <= {MAX_BATCH}, and N x the teacher's "
                                                      f"centres <= {MAX_TEACHER_PAIRS}")
    images: Image | None = Field(None, description="uint8 RGB (N, H, W, 3) first-person images")
    safe: NDArray = Field(description=f"bool (N, 13) safe mask, robot frame; N <= {MAX_BATCH}")

    @model_validator(mode="after")
    def _one_input(self) -> "RanksRequest":
        if (self.states is None) == (self.images is None):
            raise ValueError("give exactly one of 'states' and 'images'")
        return self


class RanksReply(Message):
    q: NDArray = Field(description="float32 (N, 13) Q values, robot frame")
    ranks: NDArray = Field(description="int16 (N, 13): 1 = best safe action, 0 = unsafe")
    targets: NDArray = Field(description="float32 (N, 13): 1/rank over safe actions, L1-normalised, robot frame")


class ActRequest(RanksRequest):
    pass


class ActReply(Message):
    actions: list[int] = Field(description="greedy safe action per state, robot frame")
