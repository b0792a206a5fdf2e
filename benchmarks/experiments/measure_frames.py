"""How still the LMD canonical frame holds: rotation agreement and spatial stability, per criterion.

    python -m benchmarks.experiments.measure_frames stability                 # all three workspaces
    python -m benchmarks.experiments.measure_frames stability --workspace office --places 100 --moves 300
    python -m benchmarks.experiments.measure_frames stability --clean-only --compass 30000   # + the learned compass
    python -m benchmarks.experiments.measure_frames cells                     # frames mixed in a place cell
    python -m benchmarks.experiments.measure_frames train --workspace apartment   # 10x5 / 20x10 ablation

In process, one thread, no mesh: local maps from ``services.sim.localmap.render_local_map`` on
``load_workspace(name)``, rendered once per workspace and noise setting and shared by every
criterion. For each reference region / criterion (``services.embedding.lmd.ReferenceRegion``):

- rotation agreement (``invariance.agreement``): the 12 headings ``30 k + u_k`` at each of
  ``--places`` random places where the robot fits; a place agrees when all 12 canonical axes
  (psi + phi) lie within 15 degrees of their circular median;
- spatial stability (``invariance.spatial_stability``): at ``--moves`` other places, a random
  heading, then a move of 0.25 m / 0.5 m in a random direction that the robot can make, with a
  new random heading; the fraction of moves whose canonical axis stays within 15 degrees, and
  the median absolute change;
- ms per map of ``find_phi`` (wall clock on a shared machine: expect spread).

``--compass N`` adds the row ``walls + learned compass`` (services/embedding/compass.py): a compass
trained here on N local maps at random poses of the workspace (its own seed, none of the measured
poses), one thread, then phi = a0 + 90 k of its choice.

The row ``wall axis only (mod 90)`` is a reference, not a criterion: ``lmd.wall_axis`` alone,
scored modulo 90 degrees (a frame known up to quarter turns).

``cells``: how many canonical frames a place cell mixes, for the paper's 10 x 5 grid and the
finer 20 x 10: ``--per-cell`` random poses (position and heading) in every cell, and the
fraction of same-cell pairs whose canonical axes lie within 15 degrees ("pair purity").

``train``: the LMD classifier trained (small budget, one thread) on the 10 x 5 and the 20 x 10
grid with the paper's criterion and with ``walls_dipole``; scored on one held-out set of poses
drawn per 10 x 5 cell: top-1 of the 10 x 5 cell (a 20 x 10 prediction counts by the coarse
cell that contains it) and, for 20 x 10, top-1 of the fine cell.

Results are printed as tables, written as a results page (``--out``, default
docs/results/measure_frames.md) and as JSON to ``--json-out`` (default run/bench/frames_{what}.json).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from benchmarks import page
from services.core import motion
from services.embedding import lmd
from services.embedding.dataset import render_batched
from services.embedding.invariance import (
    N_HEADINGS,
    agreement,
    circular_diff,
    circular_median,
    move_key,
    spatial_stability,
    stability_poses,
)

log = logging.getLogger("measure_frames")
TITLE = "How still the LMD canonical frame holds"
WORKSPACES = ("apartment", "office", "house")

CRITERIA: dict[str, lmd.ReferenceRegion] = {
    "entropy, cardioid (paper; DEFAULT_REGION)": lmd.DEFAULT_REGION,
    "entropy, cardioid, H smoothed +-10 deg": lmd.ReferenceRegion(smooth_deg=10.0),
    "entropy, soft half-disk (cos 180)": lmd.ReferenceRegion(sector_deg=180.0),
    "entropy, cardioid, ring r >= 0.5": lmd.ReferenceRegion(r_min=0.5),
    "entropy, cardioid, alpha 1000": lmd.ReferenceRegion(alpha=1000.0),
    "walls_entropy (wall axes, quadrant by entropy)": lmd.ReferenceRegion(criterion="walls_entropy"),
    "walls_dipole (wall axes, quadrant by chroma dipole)": lmd.ReferenceRegion(criterion="walls_dipole"),
}


def make_render(ws):
    from services.sim.localmap import render_local_map
    from services.sim.noise import LocalMapNoise

    def render(poses, kind, *, size, noise=False, seed=0):
        assert kind == "local_map"
        return render_local_map(ws, poses, size, LocalMapNoise() if noise else None, np.random.default_rng(seed))

    return render


def random_places(ws, n: int, seed: int) -> np.ndarray:
    """``n`` uniform places over the free-space box where the robot's disk fits."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = ws.free_bbox()
    pts: list = []
    while len(pts) < n:
        c = np.column_stack([rng.uniform(x0, x1, 4 * n), rng.uniform(y0, y1, 4 * n)])
        pts.extend(c[motion.disk_fits(ws, c[:, 0], c[:, 1])].tolist())
    return np.array(pts[:n])


def mod90_scores(rposes, ra, sposes, pairs, sa, tol: float = 15.0) -> dict:
    """Rotation agreement and spatial stability of the wall axis alone, modulo 90 degrees
    (angles are scaled by 4 onto a full circle, differences scaled back)."""
    ax = ((rposes[:, 2] + ra) % 90.0 * 4.0).reshape(-1, N_HEADINGS)
    err = np.abs(circular_diff(ax, circular_median(ax)[:, None])) / 4.0
    out = {"agree_rate": float(np.mean(err.max(axis=1) <= tol)), "mean_abs_phi_error_deg": float(err.mean()),
           "within_tol_rate": float(np.mean(err <= tol))}
    sx = (sposes[:, 2] + sa) % 90.0 * 4.0
    for d, i0, i1 in pairs:
        e = np.abs(circular_diff(sx[i0], sx[i1])) / 4.0
        key = move_key(d)
        out[f"{key}_within_{tol:g}"] = float(np.mean(e <= tol))
        out[f"{key}_median_deg"] = float(np.median(e))
        out[f"{key}_pairs"] = int(len(e))
    return out


def run(name: str, places: int, moves: int, seed: int, noises=(False, True), compass_maps: int = 0,
        compass_epochs: int = 10) -> dict:
    from services.sim.workspaces import load_workspace

    ws = load_workspace(name)
    render = make_render(ws)
    fits = lambda x, y: motion.disk_fits(ws, x, y)  # noqa: E731
    P = random_places(ws, places, seed)
    rng = np.random.default_rng(seed)
    psi = (np.arange(N_HEADINGS)[None] * 30.0 + rng.uniform(-15.0, 15.0, (len(P), N_HEADINGS))) % 360.0
    rposes = np.concatenate([np.repeat(P, N_HEADINGS, axis=0), psi.reshape(-1, 1)], axis=1)
    sposes, pairs = stability_poses(fits, random_places(ws, moves, seed + 1), seed + 1)
    res: dict = {}
    learned = None
    if compass_maps:
        from services.embedding import compass

        crng = np.random.default_rng(seed + 2)
        cposes = np.column_stack([random_places(ws, compass_maps, seed + 2), crng.uniform(0.0, 360.0, compass_maps)])
        cmaps = render_batched(render, cposes, "local_map", 51, False, seed + 2)
        learned, info = compass.train_compass(cmaps, cposes[:, 2], compass.Config(epochs=compass_epochs),
                                              progress=lambda e, acc: log.info("%s compass epoch %d: held-out %.3f", name, e, acc))
        log.info("%s compass: %s", name, {k: v for k, v in info.items() if k != "val_curve"})
    for noise in noises:
        tag = "noise" if noise else "clean"
        rmaps = render_batched(render, rposes, "local_map", 51, noise, seed)
        smaps = render_batched(render, sposes, "local_map", 51, noise, seed + 1)
        rows = {}
        for label, region in CRITERIA.items():
            t = time.perf_counter()
            rphi = lmd.find_phi(rmaps, region)
            sphi = lmd.find_phi(smaps, region)
            ms = (time.perf_counter() - t) * 1e3 / (len(rmaps) + len(smaps))
            rows[label] = {**agreement(psi, rphi.reshape(-1, N_HEADINGS)), **spatial_stability(sposes, pairs, sphi),
                           "ms_per_map": ms, "region": region.to_dict()}
        if learned is not None:
            t = time.perf_counter()
            rphi = compass.find_phi(learned, rmaps)
            sphi = compass.find_phi(learned, smaps)
            ms = (time.perf_counter() - t) * 1e3 / (len(rmaps) + len(smaps))
            rows["walls + learned compass (quadrant by a CNN)"] = {**agreement(psi, rphi.reshape(-1, N_HEADINGS)),
                                                                  **spatial_stability(sposes, pairs, sphi), "ms_per_map": ms,
                                                                  "compass": dict(info)}
        # reference: the wall axis alone, scored modulo 90 degrees
        t = time.perf_counter()
        ra, _ = lmd.wall_axis(rmaps)
        sa, _ = lmd.wall_axis(smaps)
        ms = (time.perf_counter() - t) * 1e3 / (len(rmaps) + len(smaps))
        rows["wall axis only (mod 90; reference)"] = {**mod90_scores(rposes, ra, sposes, pairs, sa), "ms_per_map": ms}
        res[tag] = rows
    return res


def table(name: str, res: dict) -> str:
    lines = [f"### {name}", "",
             ("| criterion | noise | rotation agree (places) | maps within 15 | mean abs err | 0.25 m within 15 | 0.25 m median "
              "| 0.5 m within 15 | 0.5 m median | ms/map |"),
             "|---|---|---|---|---|---|---|---|---|---|"]
    for tag, rows in res.items():
        for label, r in rows.items():
            per_map = f"{100 * r['within_tol_rate']:.1f}%" if "within_tol_rate" in r else "-"
            lines.append(f"| {label} | {tag} | {100 * r['agree_rate']:.1f}% | {per_map} | {r['mean_abs_phi_error_deg']:.1f}° | "
                         f"{100 * r['move_0_25_within_15']:.1f}% | {r['move_0_25_median_deg']:.1f}° | "
                         f"{100 * r['move_0_5_within_15']:.1f}% | {r['move_0_5_median_deg']:.1f}° | {r['ms_per_map']:.2f} |")
    return "\n".join(lines)


PURITY_CRITERIA = ("entropy, cardioid (paper; DEFAULT_REGION)", "walls_entropy (wall axes, quadrant by entropy)",
                   "walls_dipole (wall axes, quadrant by chroma dipole)")
GRIDS = ((10, 5), (20, 10))


def cells(name: str, per_cell: int, seed: int) -> dict:
    from services.embedding.places import PlaceGrid, sample_poses_per_class
    from services.sim.workspaces import load_workspace

    ws = load_workspace(name)
    render = make_render(ws)
    fits = motion.fit_raster(ws).lookup
    out: dict = {}
    for g in GRIDS:
        grid = PlaceGrid.from_bbox(ws.free_bbox(), *g)
        smp = sample_poses_per_class(fits, grid, per_cell, np.random.default_rng(seed), classes="lmd")
        maps = render_batched(render, smp.poses, "local_map", 51, False, seed)
        row = {"cells": int(grid.n_cells - len(smp.empty)), "cell_m": list(grid.cell_size)}
        for label in PURITY_CRITERIA:
            ax = (smp.poses[:, 2] + lmd.find_phi(maps, CRITERIA[label])) % 360.0
            a = ax.reshape(-1, per_cell)  # poses come grouped by cell, per_cell each
            d = np.abs(circular_diff(a[:, :, None], a[:, None, :]))
            iu = np.triu_indices(per_cell, 1)
            row[label] = float(np.mean(d[:, iu[0], iu[1]] <= 15.0))
        out[f"{g[0]}x{g[1]}"] = row
    return out


def train_ablation(name: str, budget: dict, seed: int) -> dict:
    import tempfile

    from services.embedding import train_lmd
    from services.embedding.artefacts import load_artefact, predict_proba
    from services.embedding.places import PlaceGrid, sample_poses_per_class
    from services.sim.workspaces import load_workspace

    ws = load_workspace(name)
    render = make_render(ws)
    fits = motion.fit_raster(ws).lookup
    coarse = PlaceGrid.from_workspace(ws)
    test = sample_poses_per_class(fits, coarse, budget["test_per_cell"], np.random.default_rng(seed + 99), classes="lmd")
    test_maps = render_batched(render, test.poses, "local_map", 51, False, seed + 99)
    out: dict = {}
    for g in GRIDS:
        for crit in ("entropy", "walls_dipole"):
            fine = g != (10, 5)
            per_class = budget["per_class"] // (4 if fine else 1)  # the same number of maps either way
            t = time.perf_counter()
            with tempfile.TemporaryDirectory(prefix="lmdpgn-frames-") as tmp:  # never data/models
                cfg = train_lmd.Config(workspace=name, data_dir=tmp, threads=1, epochs=budget["epochs"],
                                       per_class=per_class, val_per_class=max(1, per_class // 5),
                                       grid_long=g[0], grid_short=g[1], criterion=crit, seed=seed)
                m = train_lmd.train(cfg, render, coarse, fits)
                art = load_artefact(m["artefact"], name, "lmd")
            canon = lmd.canonicalise(test_maps, art.region)[1]
            pred = np.argmax(predict_proba(art.model, canon), axis=1)
            row = {"seconds": time.perf_counter() - t, "n_train": m["n_train"], "own_grid_heldout_top1": m["lmd_top1"]}
            if fine:
                row["coarse_top1"] = float(np.mean(art.grid.coarse_cell(pred, coarse) == test.labels))
                row["fine_top1"] = float(np.mean(pred == art.grid.cell_of(test.poses[:, 0], test.poses[:, 1])))
            else:
                row["coarse_top1"] = float(np.mean(pred == test.labels))
            out[f"{g[0]}x{g[1]} {crit}"] = row
            log.info("%s %s: %s", name, f"{g[0]}x{g[1]} {crit}", row)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("stability", "cells", "train"), nargs="?", default="stability")
    ap.add_argument("--workspace", default=None, help="one workspace (default: all three)")
    ap.add_argument("--per-cell", type=int, default=16, help="cells: poses per place cell")
    ap.add_argument("--per-class", type=int, default=40, help="train: maps per 10 x 5 cell (20 x 10: a quarter)")
    ap.add_argument("--epochs", type=int, default=8, help="train: epochs")
    ap.add_argument("--test-per-cell", type=int, default=10, help="train: held-out poses per 10 x 5 cell")
    ap.add_argument("--places", type=int, default=200, help="places for the rotation agreement (x12 maps)")
    ap.add_argument("--moves", type=int, default=600, help="places for the spatial stability (x3 maps)")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--clean-only", action="store_true", help="skip the SLAM-noise maps")
    ap.add_argument("--compass", type=int, default=0, metavar="N",
                    help="stability: also train a learned compass on N maps and add its row (default 0: no)")
    ap.add_argument("--compass-epochs", type=int, default=10, help="stability: the compass's epochs (default 10)")
    ap.add_argument("--json-out", default=None, metavar="PATH", help="JSON results (default run/bench/frames_{what}.json)")
    page.add_out_option(ap, "measure_frames")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_frames", argv) as shown:
        measure(a, shown)


def measure(a: argparse.Namespace, shown: page.Page) -> None:
    names = [a.workspace] if a.workspace else list(WORKSPACES)
    out = {}
    for n in names:
        t = time.perf_counter()
        if a.what == "stability":
            out[n] = run(n, a.places, a.moves, a.seed, (False,) if a.clean_only else (False, True), a.compass, a.compass_epochs)
            shown.markdown(table(n, out[n]))
        elif a.what == "cells":
            out[n] = cells(n, a.per_cell, a.seed)
            lines = [f"### {n}: fraction of same-cell pose pairs whose canonical axes agree within 15 deg", "",
                     "| grid | cells with room | cell (m) | " + " | ".join(PURITY_CRITERIA) + " |",
                     "|---|---|---|" + "---|" * len(PURITY_CRITERIA)]
            for g, r in out[n].items():
                lines.append(f"| {g} | {r['cells']} | {r['cell_m'][0]:.2f} x {r['cell_m'][1]:.2f} | "
                             + " | ".join(f"{100 * r[c]:.1f}%" for c in PURITY_CRITERIA) + " |")
            shown.markdown("\n".join(lines))
        else:
            out[n] = train_ablation(n, {"per_class": a.per_class, "epochs": a.epochs, "test_per_cell": a.test_per_cell}, a.seed)
            lines = [f"### {n}: LMD classifier, {a.per_class} maps per 10 x 5 cell, {a.epochs} epochs, one thread", "",
                     "| grid, criterion | 10 x 5 cell top-1 (common held-out) | 20 x 10 cell top-1 | own held-out top-1 | s |",
                     "|---|---|---|---|---|"]
            for k, r in out[n].items():
                fine = f"{100 * r['fine_top1']:.1f}%" if "fine_top1" in r else "-"
                lines.append(f"| {k} | {100 * r['coarse_top1']:.1f}% | {fine} | {100 * r['own_grid_heldout_top1']:.1f}% | "
                             f"{r['seconds']:.0f} |")
            shown.markdown("\n".join(lines))
        log.info("%s: %.1f s", n, time.perf_counter() - t)
    p = Path(a.json_out or f"run/bench/frames_{a.what}.json")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=1))
    log.info("wrote %s", p)


if __name__ == "__main__":
    main()
