"""Embeddings per second through the mesh (batched) beside in-process.

The embedding service's handlers (``Embedder``) run in a child process behind a real router on
a free loopback port; the client is this process. In-process means the same ``Embedder``
handler called directly here. Throughput does not depend on the weights, so when no trained
artefact is in ``--data-dir`` the benchmark writes one of the default architecture with
untrained weights into a temporary folder (and says so). Images: 64 x 64 first-person views
and 51 x 51 local maps rendered from random poses of the workspace.

    python -m benchmarks.timings.bench_embedding [--workspace apartment] [--data-dir data] [--seconds 3]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import harness

BATCHES = [1, 64, 256]
PREFIX = "bench"


def ensure_artefacts(data_dir: Path, workspace: str) -> tuple[Path, str]:
    from services.embedding import artefacts, nets
    from services.embedding.places import PlaceGrid
    from services.sim.workspaces import load_workspace

    models = data_dir / "models"
    if all(artefacts.artefact_path(models, workspace, k).is_file() for k in ("fpv", "lmd")):
        return data_dir, "trained artefacts"
    tmp = Path(tempfile.mkdtemp(prefix="bench_embedding_"))
    grid = PlaceGrid.from_bbox(load_workspace(workspace).free_bbox())
    for kind, n, size in (("fpv", 600, 64), ("lmd", 50, 51)):
        meta = {"kind": kind, "workspace": workspace, "backbone": "small", "n_classes": n, "input_size": size,
                "place_grid": grid.to_dict(), "rre_k": 20}
        artefacts.save_artefact(artefacts.artefact_path(tmp / "models", workspace, kind), nets.build("small", n, size, kind), meta)
    return tmp, "untrained weights of the default architecture (no trained artefact found)"


def _serve(cfg, data_dir: str) -> list:
    """In the child, beside the router: the embedding Service wired as its ``main`` wires it."""
    import torch

    from services.embedding.service import Embedder, serve_embedder
    from services.mesh.config import open_session
    from services.mesh.runtime import Service

    torch.set_num_threads(1)
    emb = Embedder(data_dir)
    svc = Service(open_session(cfg), "embedding", prefix=PREFIX)
    serve_embedder(svc, emb)
    return [svc]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--seconds", type=float, default=3.0, help="timed seconds per row and path (default 3)")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    data_dir, which = ensure_artefacts(Path(a.data_dir), a.workspace)
    try:
        run(a.workspace, data_dir, which, a.seconds)
    finally:
        if data_dir != Path(a.data_dir):  # the untrained artefacts written for this run
            shutil.rmtree(data_dir, ignore_errors=True)


def run(workspace: str, data_dir: Path, which: str, seconds: float) -> None:
    from protocol import keys
    from protocol.common import Image, NDArray
    from protocol.embedding import FpvEmbedReply, FpvEmbedRequest, LmdEmbedReply, LmdEmbedRequest
    from services.core import geodesic
    from services.embedding.service import Embedder
    from services.mesh.runtime import call
    from services.sim import localmap, render
    from services.sim.workspaces import load_workspace

    ws = load_workspace(workspace)
    poses = geodesic.StartSampler(ws, geodesic.distance_field(ws)).sample(max(BATCHES), np.random.default_rng(0))
    fpv = render.render_fpv(ws, poses, size=64)
    maps = localmap.render_local_map(ws, poses)
    print(f"bench_embedding: workspace {workspace}, models: {which}; torch threads 1 on both sides")
    with harness.router_in_child(_serve, str(data_dir), prefix=PREFIX, name="embedding server") as mesh, \
            mesh.session(["embedding"]) as session:
        local = Embedder(data_dir)
        print(f"{'kind':>4} {'batch':>5} {'in-proc/s':>10} {'mesh/s':>8} {'ratio':>6}")
        for kind in ("fpv", "lmd"):
            for b in BATCHES:
                img = Image(format="raw", array=NDArray.of((fpv if kind == "fpv" else maps)[:b]))
                if kind == "fpv":
                    req, handler, reply, key = FpvEmbedRequest(images=img), local.fpv, FpvEmbedReply, keys.EMBED_FPV
                else:
                    req, handler, reply, key = LmdEmbedRequest(maps=img), local.lmd, LmdEmbedReply, keys.EMBED_LMD
                k = key.key(PREFIX, workspace=workspace)
                inproc = harness.rate(lambda: handler(req, workspace=workspace), b, seconds)
                mesh_rate = harness.rate(lambda: call(session, k, req, reply, timeout=60.0), b, seconds)
                print(f"{kind:>4} {b:>5} {inproc:>10.0f} {mesh_rate:>8.0f} {harness.ratio(mesh_rate, inproc):>6.2f}")


if __name__ == "__main__":
    main()
