"""Embedding messages: first-person RRE (600 classes) and the local map descriptor (C classes:
the LMD artefact's place cells times its frame bins; see LMD_CLASSES; 50 in the paper)."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_FPV_EMBED_PIXELS, MAX_IMAGE_SIDE, MAX_LMD_EMBED_PIXELS

LMD_CLASSES = ("C = place cells x frame bins of the LMD artefact: 600 (the paper's 50 cells x 12 bins) where those "
               "cells are at most 1.25 m a side, as in the apartment; where a side is longer each cell is cut in "
               "up to 2 x 2, so C is 600, 1,200 or 2,400 with the defaults (2,400 in the house and the office)")
"""How long the local map descriptor is, in the words the schema carries."""


class FpvEmbedRequest(Message):
    images: Image = Field(description="uint8 RGB (N, H, W, 3) raw, or one PNG; sides up to "
                                      f"{MAX_IMAGE_SIDE} px, resized to the model's input side S; N x S^2 <= {MAX_FPV_EMBED_PIXELS}")
    k: int | None = Field(None, ge=1, le=600, description="top-K of the reciprocal-rank embedding; default: the artefact's")


class FpvEmbedReply(Message):
    rre: NDArray = Field(description="float32 (N, 600), L1-normalised reciprocal-rank embedding")
    top1: list[int] = Field(description="most probable place class i = cell*12 + heading bin")
    k: int
    model: str | None = Field(None, description="run name of the classifier that answered (a teacher records what it was trained on)")


class LmdEmbedRequest(Message):
    maps: Image = Field(description="uint8 RGB local maps (N, S, S, 3), egocentric, heading up, black = unknown; sides up "
                                    f"to {MAX_IMAGE_SIDE} px, resized to the model's input side S; N x S^2 <= {MAX_LMD_EMBED_PIXELS}")
    k: int | None = Field(None, ge=1, le=50)


class LmdEmbedReply(Message):
    phi_deg: list[float] = Field(description="rotation, degrees counter-clockwise, that takes each map into its canonical frame")
    rre: NDArray = Field(description="float32 (N, C), L1-normalised reciprocal-rank embedding over the LMD classes "
                                     "(class = cell * bins + bin of the canonical axis's world direction); " + LMD_CLASSES)
    top1: list[int] = Field(description="most probable LMD class 0..C-1 (its place cell: class // frame bins)")
    k: int
    model: str | None = Field(None, description="run name of the classifier that answered")
