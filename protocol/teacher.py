"""Teacher messages: Q values, ranks and reciprocal-rank targets for first-person states."""

from __future__ import annotations

from pydantic import Field, model_validator

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_BATCH, MAX_TEACHER_PAIRS, MAX_TEMPERATURE
from protocol.student import ACT_TEMPERATURE

TEACHER_ACT_TEMPERATURE = ACT_TEMPERATURE
"""T of the teacher's acts when a request names none: the students' (chosen on the house and the office)"""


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
    """The teacher's action at each state: drawn from its rank targets t (``RanksReply.targets``) by
    the students' rule (protocol/student.py ``StudentActRequest``) with t in place of p: T = 0 is the
    safe action of highest Q (the paper's greedy NNQL policy); T > 0 draws with probability
    proportional to t^(1/T). A greedy memoryless policy repeats itself where nearby places look alike,
    and near the goal on open floor it went round the goal in a fixed cycle (docs/decisions.md)."""

    temperature: float | None = Field(
        None, ge=0.0, le=MAX_TEMPERATURE,
        description=f"T: 0 the greedy safe action, else drawn with probability proportional to t^(1/T); omitted: "
                    f"{TEACHER_ACT_TEMPERATURE}")
    draws: NDArray | None = Field(
        None, description="float64 (N,) uniform numbers in [0, 1), one per state, as StudentActRequest.draws; unused at "
                          "T = 0; omitted: the teacher draws its own")


class ActReply(Message):
    actions: list[int] = Field(description="safe action per state, robot frame, 0..12 (0 where no action is safe): the "
                                           "greedy one at T = 0, else drawn")
