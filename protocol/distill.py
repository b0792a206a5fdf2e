"""Transfer-module messages: distillation samples and the data set they form."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.embedding import LMD_CLASSES
from protocol.limits import MAX_DATASET_PAGE


class KdSample(Message):
    """One distillation sample, in the canonical frame of its local map."""

    workspace: str
    episode: str
    step: int
    lmd: NDArray = Field(description="float32 (C,) local map descriptor: the L1-normalised reciprocal-rank embedding "
                                     "over the LMD classifier's C classes (embed/{ws}/lmd's rre row); " + LMD_CLASSES)
    phi_deg: float = Field(description="canonicalising rotation of the local map, degrees counter-clockwise")
    shift: int = Field(description="cyclic shift of actions 1..12 that phi implies (round(phi/30) mod 12)")
    target: NDArray = Field(description="float32 (13,) teacher target in the canonical frame")
    safe: NDArray = Field(description="bool (13,) safe mask in the canonical frame")
    merged: int = Field(1, ge=1, description="how many raw samples this one stands for")
    local_map: Image | None = None


class DatasetRequest(Message):
    """One page of the data set: the samples ``offset`` to ``offset + limit - 1``, in the data set's order.

    An offset at or past the end is not an error: it answers an empty page (``samples`` []),
    the ``total`` and ``next_offset`` null.
    """

    offset: int = Field(0, ge=0, description="index of the page's first sample; at or past the end: an empty page")
    limit: int = Field(256, ge=1, le=MAX_DATASET_PAGE, description="samples per page")
    merged: bool = Field(True, description="the merged data set (sampling-efficient KD) or every raw sample")


class DatasetReply(Message):
    """A page of samples. Page from offset 0, each next request at ``next_offset``, until it is null."""

    samples: list[KdSample] = Field(description="up to limit samples from offset; [] when offset is at or past the end")
    total: int = Field(description="samples in the whole data set (merged or raw, as asked)")
    next_offset: int | None = Field(description="offset of the next page, offset + len(samples), while samples remain "
                                                "after this page; null on the last page and on an empty page past the end")
