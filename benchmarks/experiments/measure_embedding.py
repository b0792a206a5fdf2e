"""Measure the embedding on the built-in workspaces, with the simulator wired in-process.

    python -m benchmarks.experiments.measure_embedding invariance --workspace apartment
    python -m benchmarks.experiments.measure_embedding regions --workspace apartment
    python -m benchmarks.experiments.measure_embedding train --workspace apartment
    python -m benchmarks.experiments.measure_embedding all

``invariance``: agree rate of the LMD canonical frame over the 12 headings, with and without
SLAM noise. ``regions``: the same for several reference regions (how the default was chosen).
``train``: both classifiers with the default configs, timed from an empty data cache, plus the
held-out retrieval of the RRE for K in 5, 20, 600 (FPV) and 5, 20, 50 (LMD).
Results are logged, written as JSON to ``--json-out`` (default run/bench/embedding.json), and
printed and written as a results page (``--out``, default docs/results/measure_embedding.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import page
from services.core import motion
from services.embedding import lmd, nets, train_fpv, train_lmd
from services.embedding.artefacts import embed_fpv, load_artefact
from services.embedding.dataset import build_fpv_dataset, build_lmd_dataset, held_out_seed
from services.embedding.invariance import measure_invariance
from services.embedding.places import PlaceGrid, sample_poses_per_class

log = logging.getLogger("measure_embedding")
TITLE = "The embedding on the built-in workspaces, in process"
WORKSPACES = ("apartment", "office", "house")


def load_ws(name: str):
    try:
        from services.sim.workspaces import load_workspace  # the simulator's public loader
    except ImportError:
        from services.sim.generate import generate as load_workspace
    return load_workspace(name)


def make_render(ws):
    """The data-set render callable, in-process (the mesh wires the same signature)."""
    from services.sim.localmap import render_local_map
    from services.sim.noise import FpvNoise, LocalMapNoise
    from services.sim.render import render_fpv

    def render(poses, kind, *, size, noise=False, seed=0):
        rng = np.random.default_rng(seed)
        if kind == "fpv":
            return render_fpv(ws, poses, size, FpvNoise() if noise else None, rng)
        if kind == "local_map":
            return render_local_map(ws, poses, size, LocalMapNoise() if noise else None, rng)
        raise ValueError(kind)

    return render


def setup(name: str):
    ws = load_ws(name)
    raster = motion.fit_raster(ws)
    return ws, make_render(ws), PlaceGrid.from_workspace(ws), raster.lookup


def places_for(grid, fits, n_per_cell: int, seed: int) -> np.ndarray:
    s = sample_poses_per_class(fits, grid, n_per_cell, np.random.default_rng(seed), classes="lmd")
    return s.poses[:, :2]


def cmd_invariance(name: str, region=lmd.DEFAULT_REGION, per_cell: int = 4, seed: int = 7) -> dict:
    ws, render, grid, fits = setup(name)
    places = places_for(grid, fits, per_cell, seed)
    out = {}
    for noise in (False, True):
        t = time.perf_counter()
        r = measure_invariance(render, places, noise, seed, region=region)
        r["seconds"] = time.perf_counter() - t
        out["noise" if noise else "clean"] = r
        log.info("%s invariance %s: %s", name, "noise" if noise else "clean", r)
    return out


def cmd_regions(name: str, per_cell: int = 4, seed: int = 7) -> dict:
    ws, render, grid, fits = setup(name)
    places = places_for(grid, fits, per_cell, seed)
    from services.embedding.dataset import render_batched
    from services.embedding.invariance import agreement
    rng = np.random.default_rng(seed)
    p = len(places)
    psi = (np.arange(12)[None, :] * 30.0 + rng.uniform(-15.0, 15.0, (p, 12))) % 360.0
    poses = np.concatenate([np.repeat(places, 12, axis=0), psi.reshape(-1, 1)], axis=1)
    maps = {nz: render_batched(render, poses, "local_map", 51, nz, seed) for nz in (False, True)}
    variants = [dict(window="box", sector_deg=w, r_min=r, smooth_deg=sm, alpha=0.0)
                for w in (60, 90, 120, 180, 240) for r in (0.0, 0.3) for sm in (0.0, 10.0)]
    variants += [dict(window="cos", sector_deg=w, alpha=a) for w in (90, 120, 180, 240, 360)
                 for a in (0.0, 5.0, 50.0, 300.0)]
    res = {}
    for v in variants:
        reg = lmd.ReferenceRegion(**v)
        key = " ".join(f"{k}={x}" for k, x in v.items())
        row = {}
        for nz, m in maps.items():
            phi = lmd.find_phi(m, reg).reshape(p, 12)
            row["noise" if nz else "clean"] = agreement(psi, phi)
        res[key] = row
        log.info("%s %s clean %.3f noise %.3f", name, key, row["clean"]["agree_rate"], row["noise"]["agree_rate"])
    return res


def retrieval(train_emb, train_cells, test_emb, test_cells) -> float:
    """Top-1 nearest-neighbour (cosine) retrieval: the neighbour's cell equals the query's."""
    a = train_emb / np.maximum(np.linalg.norm(train_emb, axis=1, keepdims=True), 1e-12)
    b = test_emb / np.maximum(np.linalg.norm(test_emb, axis=1, keepdims=True), 1e-12)
    hits = []
    for lo in range(0, len(b), 512):
        nn_idx = np.argmax(b[lo:lo + 512] @ a.T, axis=1)
        hits.append(train_cells[nn_idx] == test_cells[lo:lo + 512])
    return float(np.mean(np.concatenate(hits)))


def cmd_train(name: str, fresh: bool = True, threads: int = 2, fpv_over: dict | None = None,
              lmd_over: dict | None = None) -> dict:
    ws, render, grid, fits = setup(name)
    tmp = tempfile.mkdtemp(prefix="lmdpgn-bench-")
    data_dir = tmp  # artefacts go to {tmp}/models: a measurement never replaces the served models
    if not fresh:  # reuse the cached data sets of data/ without writing there
        for cached in Path("data").glob("*.npz"):
            (Path(tmp) / cached.name).symlink_to(cached.resolve())
    t0 = time.perf_counter()
    fc = train_fpv.Config(workspace=name, data_dir=data_dir, threads=threads, **(fpv_over or {}))
    mf = train_fpv.train(fc, render, grid, fits)
    lc = train_lmd.Config(workspace=name, data_dir=data_dir, threads=threads, **(lmd_over or {}))
    ml = train_lmd.train(lc, render, grid, fits)
    total = time.perf_counter() - t0
    out = {"fpv": mf, "lmd": ml, "both_seconds": total}
    # RRE retrieval for several K: held-out queries against the training set's embeddings
    fa = load_artefact(mf["artefact"], name, "fpv")
    la = load_artefact(ml["artefact"], name, "lmd")
    tr = build_fpv_dataset(render, grid, fits, fc.per_class, fc.seed, fc.image_size, workspace=name, data_dir=data_dir)
    va = build_fpv_dataset(render, grid, fits, fc.val_per_class, held_out_seed(fc.seed), fc.image_size,
                           workspace=name, data_dir=data_dir)
    ltr = build_lmd_dataset(render, grid, fits, lc.per_class, lc.seed, lc.map_size, workspace=name,
                            data_dir=data_dir, region=lc.region)
    lva = build_lmd_dataset(render, grid, fits, lc.val_per_class, held_out_seed(lc.seed), lc.map_size,
                            workspace=name, data_dir=data_dir, region=lc.region)
    ret = {}
    for k in (5, 20, 600):
        e_tr, _ = embed_fpv(fa.model, tr.images, k)
        e_va, _ = embed_fpv(fa.model, va.images, k)
        ret[f"fpv_k{k}"] = retrieval(e_tr, tr.labels // 12, e_va, va.labels // 12)
        # the teacher's view: 600 -> 50 folding, as used by the KD (docs/design.md §4)
    from services.core.rre import rre
    from services.embedding.artefacts import predict_proba
    p_tr, p_va = predict_proba(la.model, ltr.images), predict_proba(la.model, lva.images)
    for k in (5, 20, 50):
        ret[f"lmd_k{k}"] = retrieval(rre(p_tr, k), ltr.labels, rre(p_va, k), lva.labels)
    # noisy held-out maps (rendered with SLAM noise, canonicalised by the data-set builder)
    lnz = build_lmd_dataset(render, grid, fits, lc.val_per_class, held_out_seed(lc.seed) + 1, lc.map_size,
                            workspace=name, data_dir=data_dir, region=lc.region, noise=True)
    out["lmd_top1_noisy_heldout"] = float(np.mean(nets.predict(la.model, lnz.images) == lnz.labels))
    fnz = build_fpv_dataset(render, grid, fits, fc.val_per_class, held_out_seed(fc.seed) + 1, fc.image_size,
                            workspace=name, data_dir=data_dir, noise=True)
    _, ftop = embed_fpv(fa.model, fnz.images, 20)
    out["fpv_cell_top1_noisy_heldout"] = float(np.mean(ftop // 12 == fnz.labels // 12))
    out["retrieval"] = ret
    log.info("%s: %s", name, json.dumps(out, default=float))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("invariance", "regions", "train", "all"))
    ap.add_argument("--workspace", default=None, help="one workspace (default: all three)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cached", action="store_true", help="use ./data instead of a fresh cache")
    ap.add_argument("--json-out", default="run/bench/embedding.json", metavar="PATH", help="the results as JSON")
    ap.add_argument("--fpv", default="{}", help="JSON overrides of train_fpv.Config")
    ap.add_argument("--lmd", default="{}", help="JSON overrides of train_lmd.Config")
    page.add_out_option(ap, "measure_embedding")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_embedding", argv):
        run(a)


def run(a: argparse.Namespace) -> None:
    torch.set_num_threads(a.threads)
    names = [a.workspace] if a.workspace else list(WORKSPACES)
    res: dict = {}
    for n in names:
        r: dict = {}
        if a.what in ("invariance", "all"):
            r["invariance"] = cmd_invariance(n)
        if a.what == "regions":
            r["regions"] = cmd_regions(n)
        if a.what in ("train", "all"):
            r["train"] = cmd_train(n, fresh=not a.cached, threads=a.threads,
                                   fpv_over=json.loads(a.fpv), lmd_over=json.loads(a.lmd))
        res[n] = r
    out = Path(a.json_out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=float))
    log.info("wrote %s", out)
    print(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()
