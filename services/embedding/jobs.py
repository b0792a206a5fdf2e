"""Embedding jobs that run as mesh clients: training both classifiers, measuring invariance.

Images come from the simulator's batched ``render`` over the mesh; the workspace's facts
(free-space box for the place grid, the grid for where the robot fits) from ``sim/{ws}/info``.
The training itself is train_fpv.py and train_lmd.py, which know nothing of Zenoh.
"""

from __future__ import annotations

import time
from typing import TypedDict

import numpy as np

from protocol import keys
from protocol.common import Image, NDArray
from protocol.embedding import LmdEmbedRequest
from protocol.limits import MAX_LMD_EMBED_PIXELS
from protocol.sim import InfoReply, InfoRequest, ObserveSpec, RenderRequest
from services.core import motion
from services.core.grid import from_info
from services.embedding import train_fpv, train_lmd
from services.embedding.invariance import measure_frames
from services.embedding.lmd import find_phi
from services.embedding.places import PlaceGrid
from services.mesh.retry import retrying, service_label
from services.mesh.runtime import ask


def workspace_facts(session, workspace: str, prefix: str | None = None, seen: set[str] | None = None) -> InfoReply:
    """``sim/{ws}/info``; with ``seen`` (services/mesh/retry.py) a simulator lost after it answered is waited for."""
    return retrying(lambda: ask(session, keys.SIM_INFO, InfoRequest(), timeout=30.0, prefix=prefix, workspace=workspace),
                    service_label("sim", workspace), seen=seen if seen is not None else set())


def mesh_render(session, workspace: str, prefix: str | None = None, seen: set[str] | None = None):
    """A ``RenderFn`` (see dataset.py) backed by ``sim/{ws}/render``: a simulator lost in the middle
    of a job that has seen it (``seen``) is waited for with the mesh's back-off (rendering has no state)."""
    seen = seen if seen is not None else set()

    def render(poses: np.ndarray, kind: str, *, size: int, noise: bool = False, seed: int = 0) -> np.ndarray:
        fpv = kind == "fpv"
        spec = ObserveSpec(fpv=fpv, fpv_size=size if fpv else 64, local_map=not fpv,
                           local_map_size=51 if fpv else size, noise=noise)
        req = RenderRequest(poses=NDArray.of(np.asarray(poses, dtype=np.float64)), observe=spec, seed=seed)
        reply = retrying(lambda: ask(session, keys.SIM_RENDER, req, timeout=120.0, prefix=prefix, workspace=workspace),
                         service_label("sim", workspace), seen=seen)
        return np.array((reply.fpv if fpv else reply.local_map).array.to_numpy())

    return render


def place_inputs(info: InfoReply):
    """(PlaceGrid, fits) for a workspace: the 10 x 5 grid over free space and the bumper's
    own test of where the robot's disk fits."""
    ws = from_info(info)
    return PlaceGrid.from_bbox(info.free_bbox), (lambda x, y: motion.disk_fits(ws, x, y))


class EmbeddingResult(TypedDict, total=False):
    """What training the classifiers returns (``lmdpgn train embedding --json`` prints it): each
    trainer's metrics, prefixed ``fpv_`` and ``lmd_``; those of a classifier left out (``only``)
    are absent."""

    workspace: str
    fpv_top1: float
    """held-out place-class accuracy of the first-person classifier"""
    fpv_cell_top1: float
    """its held-out accuracy at the level of place cells"""
    lmd_top1: float
    """held-out class accuracy of the local map classifier"""
    train_seconds: float


def train_embedding(session, fpv_config: train_fpv.Config, lmd_config: train_lmd.Config,
                    prefix: str | None = None, only: str | None = None) -> EmbeddingResult:
    """Train the FPV and the LMD classifier of a workspace (``fpv_config.workspace``); write both
    artefacts under ``{data_dir}/models/{workspace}/``, where the embedding service reads them.
    ``only`` ``fpv`` or ``lmd`` trains that one and leaves the other's artefact as it is (an LMD
    ablation keeps the FPV classifier, and so the teacher, that was measured)."""
    if only not in (None, "fpv", "lmd"):
        raise ValueError(f"only: want fpv or lmd, got {only!r}")
    workspace = fpv_config.workspace
    if lmd_config.workspace != workspace:
        raise ValueError(f"both configs must name one workspace, got {workspace!r} and {lmd_config.workspace!r}")
    seen: set[str] = set()
    info = workspace_facts(session, workspace, prefix, seen)
    grid, fits = place_inputs(info)
    render = mesh_render(session, workspace, prefix, seen)
    t0 = time.monotonic()
    fpv = train_fpv.train(fpv_config, render, grid, fits) if only != "lmd" else {}
    lmd = train_lmd.train(lmd_config, render, grid, fits) if only != "fpv" else {}
    return {"workspace": workspace, **{f"fpv_{k}" if not k.startswith("fpv") else k: v for k, v in fpv.items()},
            **{f"lmd_{k}" if not k.startswith("lmd") else k: v for k, v in lmd.items()},
            "train_seconds": time.monotonic() - t0}


def served_phi(session, workspace: str, prefix: str | None = None, seen: set[str] | None = None, models: set | None = None):
    """A ``PhiFn`` (invariance.py) backed by ``embed/{ws}/lmd``: the frame of the LMD classifier
    the embedding service serves, whatever its criterion; the run names that answered go into
    ``models``."""
    seen = seen if seen is not None else set()

    def phi_of(maps: np.ndarray) -> np.ndarray:
        per = max(1, MAX_LMD_EMBED_PIXELS // (maps.shape[1] * maps.shape[2]))
        out = []
        for lo in range(0, len(maps), per):
            req = LmdEmbedRequest(maps=Image(format="raw", array=NDArray.of(np.ascontiguousarray(maps[lo:lo + per]))))
            reply = retrying(lambda: ask(session, keys.EMBED_LMD, req, timeout=120.0, prefix=prefix, workspace=workspace),
                             service_label("embedding", workspace), seen=seen)
            if models is not None:
                models.add(reply.model)
            out.append(np.asarray(reply.phi_deg, dtype=np.float64))
        return np.concatenate(out) if out else np.zeros(0)

    return phi_of


def invariance(session, workspace: str, places: int, noise: bool, seed: int = 0, prefix: str | None = None) -> dict:
    """Agreement of the served LMD's canonical orientation (``embed/{ws}/lmd``) over 12 headings
    at random places, and its spatial stability (``move_0_25_within_15``,
    ``move_0_25_median_deg``, ``move_0_5_within_15``, ...: the canonical axis after 0.25 m /
    0.5 m moves); ``baseline``: the same fields for the paper's entropy criterion on the same
    maps (computed here), ``model``: the run name of the classifier that answered."""
    seen: set[str] = set()
    info = workspace_facts(session, workspace, prefix, seen)
    ws = from_info(info)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = info.free_bbox
    pts = []
    for _ in range(1000):  # bounded rejection sampling of places where the robot fits
        cand = np.column_stack([rng.uniform(x0, x1, 4 * places), rng.uniform(y0, y1, 4 * places)])
        pts.extend(cand[motion.disk_fits(ws, cand[:, 0], cand[:, 1])].tolist())
        if len(pts) >= places:
            break
    pts = np.array(pts[:places])
    render = mesh_render(session, workspace, prefix, seen)
    models: set = set()
    frames = measure_frames(render, lambda x, y: motion.disk_fits(ws, x, y), pts, noise, seed,
                            {"served": served_phi(session, workspace, prefix, seen, models), "entropy": find_phi})
    return {"workspace": workspace, **frames["served"], "model": ", ".join(sorted(str(m) for m in models)),
            "baseline": {"criterion": "entropy", **frames["entropy"]}}
