"""The embedding service on the mesh: ``embed/{ws}/fpv`` and ``embed/{ws}/lmd``.

Artefacts are read from ``{data_dir}/models/{workspace}/{fpv,lmd}.pt`` on first use and again
whenever the file changes (so a model trained while the service runs is picked up). A missing
or unusable artefact is answered ``not_ready`` with the command that makes it. Wiring only.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import cv2
import numpy as np

from protocol import keys
from protocol.common import Image, NDArray
from protocol.embedding import (
    FpvEmbedReply,
    FpvEmbedRequest,
    LmdEmbedReply,
    LmdEmbedRequest,
)
from protocol.limits import (
    MAX_BATCH,
    MAX_FPV_EMBED_PIXELS,
    MAX_IMAGE_SIDE,
    MAX_LMD_EMBED_PIXELS,
)
from services.core.reloading import FileCache
from services.embedding import artefacts
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, ServiceError, wait_for_signal

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
"""the first 8 bytes of every PNG file"""


def image_count(img: Image, field: str) -> int:
    """How many images a wire Image holds, from the PNG header (IHDR) or the array's shape alone,
    before anything is decoded or copied; refused when a side is over ``MAX_IMAGE_SIDE`` (a
    764 KiB PNG of 16384 x 16384 decodes to 2.5 GB) or there are more than ``MAX_BATCH``."""
    if img.format == "png":
        png, where = img.png, f"{field}.png"
        if not png.startswith(PNG_SIGNATURE):
            raise ServiceError("bad_request", f"png is not a PNG file ({len(png)} bytes, without the PNG signature)", where)
        if len(png) < 24 or png[12:16] != b"IHDR":
            raise ServiceError("bad_request", "png has no IHDR header after its signature", where)
        n, (w, h) = 1, struct.unpack(">II", png[16:24])
    else:
        shape, where = img.array.shape, f"{field}.array.shape"
        n, h, w = (1, *shape[:2]) if len(shape) == 3 else shape[:3]
    if max(w, h) > MAX_IMAGE_SIDE:
        raise ServiceError("bad_request", f"an image of {w} x {h} pixels is over the limit of {MAX_IMAGE_SIDE} pixels a side", where)
    if not 1 <= n <= MAX_BATCH:
        raise ServiceError("bad_request", f"need 1..{MAX_BATCH} images, got {n}", where)
    return n


def check_cost(n: int, side: int, budget: int, what: str, field: str) -> None:
    """Refuse ``n`` images for a classifier of input ``side`` px when n x side^2 is over ``budget``."""
    if n * side * side > budget:
        raise ServiceError("bad_request", f"{n} {what} at this model's input of {side} x {side} px are over the limit of "
                           f"{budget} input pixels per request: send at most {budget // (side * side)} at a time", field)


def image_batch(img: Image, field: str) -> np.ndarray:
    """uint8 (N, H, W, 3) RGB from a wire Image (raw batch, raw single, or PNG)."""
    if img.format == "png":
        if not img.png.startswith(PNG_SIGNATURE):  # empty bytes make cv2.imdecode raise, not answer None
            raise ServiceError("bad_request", f"png is not a PNG file ({len(img.png)} bytes, without the PNG signature)",
                               f"{field}.png")
        try:
            buf = cv2.imdecode(np.frombuffer(img.png, dtype=np.uint8), cv2.IMREAD_COLOR)
        except cv2.error:
            buf = None
        if buf is None:
            raise ServiceError("bad_request", "png does not decode as an image", f"{field}.png")
        return cv2.cvtColor(buf, cv2.COLOR_BGR2RGB)[None]
    a = np.array(img.array.to_numpy())  # a writable copy: torch refuses to wrap read-only memory
    a = a[None] if a.ndim == 3 else a
    if not 1 <= a.shape[0] <= MAX_BATCH or min(a.shape[1:3]) < 8:
        raise ServiceError("bad_request", f"need 1..{MAX_BATCH} images of at least 8 x 8 pixels, got {a.shape}", f"{field}.array.shape")
    return a


class Embedder:
    def __init__(self, data_dir: str | Path):
        self.models_dir = Path(data_dir) / "models"
        self._files: FileCache[artefacts.Artefact] = FileCache()
        self.on_new_workspace = lambda name: None

    def artefact(self, workspace: str, kind: str) -> artefacts.Artefact:
        path = artefacts.artefact_path(self.models_dir, workspace, kind)
        try:
            art = self._files.get((workspace, kind), path, lambda p: artefacts.load_artefact(p, workspace, kind))
        except FileNotFoundError:
            raise ServiceError("not_ready", f"no {kind} model for {workspace!r} at {path}: run "
                               f"`lmdpgn train embedding --workspace {workspace}`") from None
        except artefacts.ArtefactError as exc:
            raise ServiceError("not_ready", f"{exc}; run `lmdpgn train embedding --workspace {workspace}`") from None
        if self._files.first_time(workspace):
            log.info("serving %s (%s)", path, art.meta.get("metrics"))
            self.on_new_workspace(workspace)
        return art

    def fpv(self, req: FpvEmbedRequest, workspace: str) -> FpvEmbedReply:
        n = image_count(req.images, "images")  # a client's mistake is named before a missing model
        art = self.artefact(workspace, "fpv")
        check_cost(n, art.model.input_size, MAX_FPV_EMBED_PIXELS, "first-person images", "images")
        k = req.k or int(art.meta["rre_k"])
        rre, top1 = artefacts.embed_fpv(art.model, image_batch(req.images, "images"), k)
        return FpvEmbedReply(rre=NDArray.of(rre.astype(np.float32)), top1=top1.tolist(), k=k, model=art.meta.get("run_name"))

    def lmd(self, req: LmdEmbedRequest, workspace: str) -> LmdEmbedReply:
        n = image_count(req.maps, "maps")
        art = self.artefact(workspace, "lmd")
        check_cost(n, art.model.input_size, MAX_LMD_EMBED_PIXELS, "local maps", "maps")
        k = req.k or int(art.meta["rre_k"])
        phi, rre, top1 = artefacts.embed_lmd(art.model, image_batch(req.maps, "maps"), k)
        return LmdEmbedReply(phi_deg=[float(p) for p in phi], rre=NDArray.of(rre.astype(np.float32)), top1=top1.tolist(), k=k,
                             model=art.meta.get("run_name"))


def serve_embedder(svc: Service, embedder: Embedder) -> None:
    """Declare the embedding endpoints (every workspace) on ``svc``."""
    embedder.on_new_workspace = lambda name: svc.workspaces.append(name)
    svc.serve(keys.EMBED_FPV, embedder.fpv)
    svc.serve(keys.EMBED_LMD, embedder.lmd)
    svc.ready()


def main(cfg: MeshConfig, data_dir: str = "data") -> int:
    import torch

    torch.set_num_threads(1)  # one request at a time per endpoint; leave a core to the others
    embedder = Embedder(data_dir)
    session = open_session(cfg)
    with Service(session, "embedding", prefix=cfg.prefix) as svc:
        serve_embedder(svc, embedder)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve embedding [--data-dir D]`` (services/mesh/table.py)."""
    return main(cfg, data_dir=args.data_dir)
