"""Trained classifiers on disk, and the inference helpers the embedding service calls.

An artefact is one ``torch.save`` file holding ``{"meta": dict, "state_dict": ...}``; it is
written atomically (temp file in the same folder, fsync, ``os.replace``) so that a reader never
sees half a file. ``meta`` records what is needed to rebuild and to check the model:

- ``format`` (this module's ``ARTEFACT_FORMAT``), ``schema_version`` (``protocol.version``);
- ``kind`` ("fpv" or "lmd"), ``workspace``, ``backbone``, ``net_kwargs``, ``n_classes``,
  ``input_size`` (pixels);
- ``place_grid`` (``PlaceGrid.to_dict()``: free-space bbox and the 10 x 5 layout);
- ``rre_k`` (default top-K of the embedding), ``lmd_region`` (reference-region settings, LMD);
- ``compass`` (its training metrics), with the compass's weights beside the classifier's as
  ``compass_state_dict``, when the region's criterion is learned (``walls_compass``);
- ``seed``, ``run_name``, ``metrics`` (held-out accuracies, train seconds), ``config``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from protocol import keys
from protocol.limits import (
    MAX_ARTEFACT_BYTES,
    MAX_MODEL_CLASSES,
    MAX_MODEL_INPUT_SIDE,
    MAX_MODEL_WIDTH,
)
from protocol.version import SCHEMA_VERSION
from services.core.atomic import write_atomic
from services.core.rre import rre
from services.embedding import compass, nets
from services.embedding.lmd import DEFAULT_REGION, LEARNED_CRITERIA, ReferenceRegion, canonicalise
from services.embedding.places import PlaceGrid

ARTEFACT_FORMAT = 1
KINDS = ("fpv", "lmd")
_REQUIRED = ("format", "schema_version", "kind", "workspace", "backbone", "n_classes", "input_size", "place_grid", "rre_k")


class ArtefactError(Exception):
    """A model file that cannot be used: missing, corrupt, or for another workspace/version."""


@dataclass
class Artefact:
    model: nn.Module
    """The classifier, in eval mode."""
    meta: dict
    path: Path

    @property
    def grid(self) -> PlaceGrid:
        return PlaceGrid.from_dict(self.meta["place_grid"])

    @property
    def region(self) -> ReferenceRegion:
        return ReferenceRegion.from_dict(self.meta.get("lmd_region") or {})


def artefact_path(models_dir, workspace: str, kind: str) -> Path:
    """The conventional file of a workspace's classifier: ``{models_dir}/{workspace}/{kind}.pt``. A
    workspace that cannot go into a key (``..``, ``*``) raises ``KeyParamError``: no path is built
    from an unchecked wire value (``models/../fpv.pt``)."""
    return Path(models_dir) / keys.check_param("workspace", workspace) / f"{kind}.pt"


def save_artefact(path, model: nn.Module, meta: dict, extra: dict | None = None) -> Path:
    """Write ``model``'s state dict and ``meta`` (format and schema version added) atomically;
    ``extra``: more state dicts under their own keys (``compass_state_dict``)."""
    path = Path(path)
    meta = {**meta, "format": ARTEFACT_FORMAT, "schema_version": SCHEMA_VERSION,
            "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S")}
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise ValueError(f"artefact metadata lacks {missing}")
    blob = {"meta": meta, "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    for key, state in (extra or {}).items():
        blob[key] = {k: v.detach().cpu() for k, v in state.items()}
    return write_atomic(path, lambda f: torch.save(blob, f))


def load_artefact(path, expected_workspace: str, expected_kind: str | None = None) -> Artefact:
    """Load and check an artefact; raise :class:`ArtefactError` with a sentence that says why not."""
    path = Path(path)
    if not path.is_file():
        raise ArtefactError(f"model file {path} does not exist: train it first (train_fpv / train_lmd)")
    if path.stat().st_size > MAX_ARTEFACT_BYTES:
        raise ArtefactError(f"model file {path} is {path.stat().st_size} bytes, over the limit of {MAX_ARTEFACT_BYTES}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a damaged file
        raise ArtefactError(f"model file {path} is corrupt or not a torch file ({type(e).__name__}: {e})") from e
    if not isinstance(blob, dict) or not isinstance(blob.get("meta"), dict) or not isinstance(blob.get("state_dict"), dict):
        raise ArtefactError(f"model file {path} is not an lmd-pgn artefact (no meta / state_dict)")
    meta = blob["meta"]
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise ArtefactError(f"model file {path} lacks metadata {missing}")
    if meta["format"] != ARTEFACT_FORMAT or meta["schema_version"] != SCHEMA_VERSION:
        raise ArtefactError(
            f"model file {path} has format {meta['format']} / schema version {meta['schema_version']}, "
            f"this code expects {ARTEFACT_FORMAT} / {SCHEMA_VERSION}: retrain it")
    if meta["workspace"] != expected_workspace:
        raise ArtefactError(f"model file {path} was trained on workspace {meta['workspace']!r}, "
                            f"not {expected_workspace!r}")
    if expected_kind is not None and meta["kind"] != expected_kind:
        raise ArtefactError(f"model file {path} is a {meta['kind']!r} classifier, not {expected_kind!r}")
    _check_sizes(path, meta)
    try:
        model = nets.build(meta["backbone"], int(meta["n_classes"]), int(meta["input_size"]),
                           meta["kind"], **dict(meta.get("net_kwargs") or {}))
        model.load_state_dict(blob["state_dict"])
    except (RuntimeError, ValueError, TypeError, KeyError) as e:
        raise ArtefactError(f"model file {path} does not match its own metadata ({e})") from e
    model.eval()
    model.input_size = int(meta["input_size"])  # type: ignore[attr-defined]
    if meta["kind"] == "lmd":
        region = ReferenceRegion.from_dict(meta.get("lmd_region") or {})
        model.lmd_region = region  # type: ignore[attr-defined]
        model.lmd_compass = _load_compass(path, blob, region, int(meta["input_size"]))  # type: ignore[attr-defined]
    return Artefact(model, meta, path)


def _load_compass(path: Path, blob: dict, region: ReferenceRegion, size: int):
    """The compass a learned criterion needs, as find_phi takes it; None for the others."""
    if region.criterion not in LEARNED_CRITERIA:
        return None
    state = blob.get("compass_state_dict")
    if not isinstance(state, dict):
        raise ArtefactError(f"model file {path} uses criterion {region.criterion!r} but carries no compass: retrain it")
    try:
        return compass.phi_fn(compass.from_state_dict(state, size))
    except (RuntimeError, ValueError, TypeError, KeyError) as e:
        raise ArtefactError(f"model file {path} has a compass that does not fit its maps ({e})") from e


def _check_sizes(path: Path, meta: dict) -> None:
    """Refuse metadata whose sizes would make the network huge, before it is built."""
    kw = meta.get("net_kwargs") or {}
    for what, value, limit in (("input_size", meta["input_size"], MAX_MODEL_INPUT_SIDE),
                               ("n_classes", meta["n_classes"], MAX_MODEL_CLASSES),
                               ("width", kw.get("width", 1) if isinstance(kw, dict) else 1, MAX_MODEL_WIDTH)):
        if not isinstance(value, int) or not 1 <= value <= limit:
            raise ArtefactError(f"model file {path} claims {what} {value!r}, outside 1..{limit}")


def _resize(images: np.ndarray, size: int, interpolation: int) -> np.ndarray:
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be uint8 (N, H, W, 3), got {images.dtype} {images.shape}")
    if len(images) == 0:
        return np.zeros((0, size, size, 3), np.uint8)
    if images.shape[1] == size and images.shape[2] == size:
        return images
    return np.stack([cv2.resize(im, (size, size), interpolation=interpolation) for im in images])


def resample_local_maps(maps: np.ndarray, size: int) -> np.ndarray:
    """Local maps of any side covering the same disk, resampled to ``size`` pixels a side by the
    nearest pixel with the centres aligned: pixel j takes source pixel round(j (S - 1) / (size - 1)),
    so the robot's centre pixel stays the centre and no colour is invented (a 101 x 101 map at
    0.05 m gives exactly the 51 x 51 map at 0.1 m, every other pixel). cv2's nearest resize maps
    pixel edges, not centres, and moved the robot off its pixel."""
    _resize(maps[:0], size, cv2.INTER_NEAREST)  # the dtype and shape checks
    n, s = maps.shape[:2]
    if n == 0 or (s == size and maps.shape[2] == size):
        return maps
    idx = np.rint(np.arange(size) * ((s - 1) / (size - 1))).astype(np.intp)
    return np.ascontiguousarray(maps[:, idx][:, :, idx])


@torch.no_grad()
def predict_proba(model: nn.Module, images: np.ndarray, batch: int = 512) -> np.ndarray:
    """float32 (N, C) class probabilities of uint8 (N, S, S, 3) images."""
    model.eval()
    out = []
    for lo in range(0, len(images), batch):
        out.append(torch.softmax(model(nets.to_tensor(images[lo:lo + batch])), dim=1).numpy())
    if not out:
        n_out = [m for m in model.modules() if isinstance(m, nn.Linear)][-1].out_features
        return np.zeros((0, n_out), np.float32)
    return np.concatenate(out)


def embed_fpv(model: nn.Module, images: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """First-person images -> ``(rre float32 (N, 600), top1 int64 (N,))``.

    Images of another size are resized (area interpolation) to ``model.input_size``.
    """
    size = int(getattr(model, "input_size", images.shape[1]))
    p = predict_proba(model, _resize(np.asarray(images), size, cv2.INTER_AREA))
    return rre(p, k), np.argmax(p, axis=1).astype(np.int64)


def embed_lmd(model: nn.Module, maps: np.ndarray, k: int, region: ReferenceRegion | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local maps -> ``(phi_deg (N,), rre float32 (N, C), top1 int64 (N,))`` with C the model's classes.

    Maps of another size are resampled (``resample_local_maps``: nearest, centres aligned, no new
    colours) to ``model.input_size``, then
    canonicalised with ``region`` (default: the one the model was trained with, which
    :func:`load_artefact` attaches as ``model.lmd_region``, else ``DEFAULT_REGION``) and, for a
    learned criterion, the compass it attaches as ``model.lmd_compass``.
    """
    size = int(getattr(model, "input_size", maps.shape[1]))
    maps = resample_local_maps(np.asarray(maps), size)
    region = region or getattr(model, "lmd_region", DEFAULT_REGION)
    chooser = getattr(model, "lmd_compass", None) if region.criterion in LEARNED_CRITERIA else None
    phi, canon = canonicalise(maps, region, chooser)
    p = predict_proba(model, canon)
    return phi, rre(p, k), np.argmax(p, axis=1).astype(np.int64)
