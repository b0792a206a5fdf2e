"""Fakes that stand in for a service in more than one test file.

``FakeLmd`` is an ``embed/{ws}/lmd`` handler with no torch classifier: it reads each local map's
corner pixel, red = the place (its descriptor is ``desc[place]``), green = m and blue = 14 + j, so
that ``phi = 30*m + j`` degrees with j in -14..14 (``round(phi / 30) = m``). ``corner_maps`` draws
such local maps; ``raw`` wraps an array as a raw ``Image``.
"""

from __future__ import annotations

import numpy as np

from protocol.common import Image, NDArray
from protocol.embedding import LmdEmbedReply
from services.mesh.runtime import ServiceError

MAP_SIDE = 16
"""local map side, pixels (the fake reads only the corner)"""


class FakeLmd:
    """``embed/{ws}/lmd`` over the corner pixels: phi and top-1 from them, the RRE ``desc[place]``.

    It refuses with ``bad_request`` what the real service refuses and the tests send: maps that are
    not raw (``maps.format``), maps under ``min_side`` pixels a side (``maps.array.shape``), and a
    place it has no descriptor for (``maps.array``).
    """

    def __init__(self, desc: np.ndarray, min_side: int = 8):
        self.desc, self.min_side = np.asarray(desc, np.float32), min_side

    def __call__(self, req, workspace: str) -> LmdEmbedReply:
        if req.maps.format != "raw":
            raise ServiceError("bad_request", "this fake reads raw maps only", "maps.format")
        a = req.maps.array.to_numpy()
        a = a[None] if a.ndim == 3 else a
        if min(a.shape[1:3]) < self.min_side:
            raise ServiceError("bad_request", f"local maps of at least {self.min_side} x {self.min_side} pixels, got {list(a.shape)}",
                               "maps.array.shape")
        place = a[:, 0, 0, 0].astype(int)
        if (place >= len(self.desc)).any():
            raise ServiceError("bad_request", f"no place {place.max()}", "maps.array")
        phi = 30.0 * a[:, 0, 0, 1].astype(float) + (a[:, 0, 0, 2].astype(float) - 14.0)
        return LmdEmbedReply(phi_deg=phi.tolist(), rre=NDArray.of(self.desc[place]), top1=place.tolist(), k=5, model="fake-lmd")


def corner_maps(places, m, jitter=None, side: int = MAP_SIDE) -> np.ndarray:
    """uint8 (N, side, side, 3) local maps ``FakeLmd`` reads as places ``places`` at phi = 30*m + jitter degrees."""
    places, m = np.asarray(places), np.asarray(m)
    jitter = np.zeros(len(places), int) if jitter is None else np.asarray(jitter)
    out = np.full((len(places), side, side, 3), 90, np.uint8)
    out[:, 0, 0] = np.c_[places, m % 12, 14 + jitter]
    return out


def raw(a: np.ndarray) -> Image:
    return Image(format="raw", array=NDArray.of(a))
