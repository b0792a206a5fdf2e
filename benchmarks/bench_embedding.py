"""Embeddings per second through the mesh (batched) beside in-process.

The embedding service's handlers (``Embedder``) run in a child process behind a real router on
a free loopback port; the client is this process. In-process means the same ``Embedder``
handler called directly here. Throughput does not depend on the weights, so when no trained
artefact is in ``--data-dir`` the benchmark writes one of the default architecture with
untrained weights into a temporary folder (and says so). Images: 64 x 64 first-person views
and 51 x 51 local maps rendered from random poses of the workspace.

    .venv/bin/python benchmarks/bench_embedding.py [--workspace apartment] [--data-dir data]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

BATCHES = [1, 64, 256]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def _server(endpoint: str, data_dir: str, ready, stop) -> None:
    import torch

    from services.embedding.service import Embedder, serve_embedder
    from services.mesh.config import MeshConfig, open_session
    from services.mesh.runtime import Service

    torch.set_num_threads(1)
    router = open_session(MeshConfig(listen=[endpoint]), mode="router")
    emb = Embedder(data_dir)
    svc = Service(open_session(MeshConfig(connect=[endpoint], prefix="bench")), "embedding", prefix="bench")
    serve_embedder(svc, emb)
    ready.set()
    stop.wait(900)
    svc.close()
    router.close()


def _rate(fn, n_items: int, seconds: float = 3.0) -> float:
    fn()  # warm
    t0 = time.perf_counter()
    done = 0
    while time.perf_counter() - t0 < seconds:
        fn()
        done += n_items
    return done / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--data-dir", default="data")
    a = ap.parse_args()
    import torch

    from protocol import keys
    from protocol.common import Image, NDArray
    from protocol.embedding import FpvEmbedReply, FpvEmbedRequest, LmdEmbedReply, LmdEmbedRequest
    from services.core import geodesic
    from services.embedding.service import Embedder
    from services.mesh.config import MeshConfig, open_session
    from services.mesh.runtime import call
    from services.sim import localmap, render
    from services.sim.workspaces import load_workspace

    torch.set_num_threads(1)
    data_dir, which = ensure_artefacts(Path(a.data_dir), a.workspace)
    ws = load_workspace(a.workspace)
    poses = geodesic.StartSampler(ws, geodesic.distance_field(ws)).sample(max(BATCHES), np.random.default_rng(0))
    fpv = render.render_fpv(ws, poses, size=64)
    maps = localmap.render_local_map(ws, poses)
    print(f"bench_embedding: workspace {a.workspace}, models: {which}; torch threads 1 on both sides")

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_server, args=(endpoint, str(data_dir), ready, stop), daemon=True)
    proc.start()
    if not ready.wait(120):
        raise SystemExit("embedding server did not start")
    session = open_session(MeshConfig(connect=[endpoint], prefix="bench"))
    local = Embedder(data_dir)
    print(f"{'kind':>4} {'batch':>5} {'in-proc/s':>10} {'mesh/s':>8} {'ratio':>6}")
    for kind in ("fpv", "lmd"):
        for b in BATCHES:
            img = Image(format="raw", array=NDArray.of((fpv if kind == "fpv" else maps)[:b]))
            if kind == "fpv":
                req, handler, reply, key = FpvEmbedRequest(images=img), local.fpv, FpvEmbedReply, keys.EMBED_FPV
            else:
                req, handler, reply, key = LmdEmbedRequest(maps=img), local.lmd, LmdEmbedReply, keys.EMBED_LMD
            k = key.key("bench", workspace=a.workspace)
            inproc = _rate(lambda: handler(req, workspace=a.workspace), b)
            mesh = _rate(lambda: call(session, k, req, reply, timeout=60.0), b)
            print(f"{kind:>4} {b:>5} {inproc:>10.0f} {mesh:>8.0f} {mesh / inproc:>6.2f}")
    session.close()
    stop.set()
    proc.join(10)


if __name__ == "__main__":
    main()
