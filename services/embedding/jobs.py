"""Embedding jobs that run as mesh clients: training both classifiers, measuring invariance.

Images come from the simulator's batched ``render`` over the mesh; the workspace's facts
(free-space box for the place grid, the grid for where the robot fits) from ``sim/{ws}/info``.
The training itself is train_fpv.py and train_lmd.py, which know nothing of Zenoh.
"""

from __future__ import annotations

import time

import numpy as np

from protocol import keys
from protocol.common import NDArray
from protocol.sim import InfoReply, InfoRequest, ObserveSpec, RenderReply, RenderRequest
from services.core import motion
from services.core.grid import geometry_only
from services.embedding import train_fpv, train_lmd
from services.embedding.invariance import measure_invariance
from services.embedding.places import PlaceGrid
from services.mesh.runtime import call


def workspace_facts(session, workspace: str, prefix: str | None = None) -> InfoReply:
    return call(session, keys.SIM_INFO.key(prefix, workspace=workspace), InfoRequest(), InfoReply, timeout=30.0)


def mesh_render(session, workspace: str, prefix: str | None = None):
    """A ``RenderFn`` (see dataset.py) backed by ``sim/{ws}/render``."""
    key = keys.SIM_RENDER.key(prefix, workspace=workspace)

    def render(poses: np.ndarray, kind: str, *, size: int, noise: bool = False, seed: int = 0) -> np.ndarray:
        fpv = kind == "fpv"
        spec = ObserveSpec(fpv=fpv, fpv_size=size if fpv else 64, local_map=not fpv,
                           local_map_size=51 if fpv else size, noise=noise)
        reply = call(session, key, RenderRequest(poses=NDArray.of(np.asarray(poses, dtype=np.float64)), observe=spec, seed=seed),
                     RenderReply, timeout=120.0)
        return np.array((reply.fpv if fpv else reply.local_map).array.to_numpy())

    return render


def place_inputs(info: InfoReply):
    """(PlaceGrid, fits) for a workspace: the 10 x 5 grid over free space and the bumper's
    own test of where the robot's disk fits."""
    ws = geometry_only(info.workspace, np.array(info.grid.to_numpy()), info.goal, info.origin, info.resolution_m)
    return PlaceGrid.from_bbox(info.free_bbox), (lambda x, y: motion.disk_fits(ws, x, y))


def train_embedding(session, workspace: str, prefix: str | None = None, data_dir: str = "data",
                    fpv_args: list[str] | None = None, lmd_args: list[str] | None = None) -> dict:
    """Train the FPV and the LMD classifier of a workspace; write both artefacts."""
    info = workspace_facts(session, workspace, prefix)
    grid, fits = place_inputs(info)
    render = mesh_render(session, workspace, prefix)
    common = ["--workspace", workspace, "--data-dir", data_dir, "--models-dir", f"{data_dir}/models"]
    t0 = time.monotonic()
    fpv = train_fpv.train(train_fpv.parse_config(common + (fpv_args or [])), render, grid, fits)
    lmd = train_lmd.train(train_lmd.parse_config(common + (lmd_args or [])), render, grid, fits)
    return {"workspace": workspace, **{f"fpv_{k}" if not k.startswith("fpv") else k: v for k, v in fpv.items()},
            **{f"lmd_{k}" if not k.startswith("lmd") else k: v for k, v in lmd.items()},
            "train_seconds": time.monotonic() - t0}


def invariance(session, workspace: str, places: int, noise: bool, seed: int = 0, prefix: str | None = None) -> dict:
    """Agreement of the recovered canonical orientation over 12 headings at random places."""
    info = workspace_facts(session, workspace, prefix)
    ws = geometry_only(info.workspace, np.array(info.grid.to_numpy()), info.goal, info.origin, info.resolution_m)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = info.free_bbox
    pts = []
    for _ in range(1000):  # bounded rejection sampling of places where the robot fits
        cand = np.column_stack([rng.uniform(x0, x1, 4 * places), rng.uniform(y0, y1, 4 * places)])
        pts.extend(cand[motion.disk_fits(ws, cand[:, 0], cand[:, 1])].tolist())
        if len(pts) >= places:
            break
    result = measure_invariance(mesh_render(session, workspace, prefix), np.array(pts[:places]), noise, seed)
    return {"workspace": workspace, **result}
