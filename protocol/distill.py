"""Transfer-module messages: distillation samples and the data set they form."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_DATASET_PAGE


class KdSample(Message):
    """One distillation sample, in the canonical frame of its local map."""

    workspace: str
    episode: str
    step: int
    lmd: NDArray = Field(description="float32 (50,) local map descriptor (RRE over place cells)")
    phi_deg: float = Field(description="canonicalising rotation of the local map, degrees counter-clockwise")
    shift: int = Field(description="cyclic shift of actions 1..12 that phi implies (round(phi/30) mod 12)")
    target: NDArray = Field(description="float32 (13,) teacher target in the canonical frame")
    safe: NDArray = Field(description="bool (13,) safe mask in the canonical frame")
    merged: int = Field(1, ge=1, description="how many raw samples this one stands for")
    local_map: Image | None = None


class DatasetRequest(Message):
    offset: int = Field(0, ge=0)
    limit: int = Field(256, ge=1, le=MAX_DATASET_PAGE, description="samples per page")
    merged: bool = Field(True, description="the merged data set (sampling-efficient KD) or every raw sample")


class DatasetReply(Message):
    samples: list[KdSample]
    total: int
    next_offset: int | None = Field(description="offset of the next page; null at the end")
