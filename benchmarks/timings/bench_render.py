"""Timings of FPV and local-map rendering (services/sim/render.py, localmap.py).

    python -m benchmarks.timings.bench_render [--workspace apartment] [--batch 64] [--repeats 7]

Prints microseconds per image in a batch, the best of ``repeats`` runs, as wall-clock time and
as this process's CPU time (the latter is steadier on a shared machine). OpenCV is limited to
one thread so that the numbers are for one core. Poses are random free cells of the workspace
(uniform position inside the cell, uniform heading), seeded.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from services.core.grid import FREE, OCCUPIED, Workspace
from services.sim.localmap import render_local_map
from services.sim.render import render_fpv, tables


def synthetic_room() -> Workspace:
    """A 10 x 6 m room with a partition and a door, for when no generator is available."""
    occ = np.zeros((60, 100), np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    occ[:, 50] = OCCUPIED
    occ[25:35, 50] = FREE
    wall = np.random.default_rng(0).integers(0, 256, (60, 100, 3), dtype=np.uint8)
    region = np.zeros((60, 100), np.int16)
    region[:, 50:] = 1
    return Workspace(name="synthetic_room", occupancy=occ, region=region,
                     floor_rgb=np.uint8([[120, 90, 60], [60, 120, 90]]),
                     ceiling_rgb=np.uint8([[230, 230, 230], [210, 220, 240]]), wall_rgb=wall, goal=(2.0, 3.0))


def load(name: str) -> Workspace:
    try:
        from services.sim.workspaces import load_workspace
    except ImportError:
        return synthetic_room()
    return load_workspace(name)


def random_poses(ws: Workspace, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    free = np.argwhere(ws.free)
    cells = free[rng.integers(0, len(free), n)]
    x = ws.origin[0] + (cells[:, 1] + rng.random(n)) * ws.resolution
    y = ws.origin[1] + (cells[:, 0] + rng.random(n)) * ws.resolution
    return np.c_[x, y, rng.uniform(0.0, 360.0, n)]


def best_us(fn, n_items: int, repeats: int, inner: int) -> tuple[float, float]:
    """Best (wall, cpu) microseconds per item over ``repeats`` runs of ``inner`` calls."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(inner):
            fn()
        wall.append((time.perf_counter() - t0) / inner / n_items * 1e6)
        cpu.append((time.process_time() - c0) / inner / n_items * 1e6)
    return min(wall), min(cpu)


def main(workspace: str, batch: int, repeats: int) -> None:
    cv2.setNumThreads(1)
    ws = load(workspace)
    poses = random_poses(ws, batch)
    t0 = time.perf_counter()
    tables(ws)
    print(f"workspace {ws.name} {ws.shape[1]}x{ws.shape[0]} cells; tables {1e3 * (time.perf_counter() - t0):.1f} ms "
          f"(once); batch {batch}; best of {repeats}")
    rows = [
        ("fpv 64x64", lambda: render_fpv(ws, poses, 64), 10),
        ("fpv 224x224", lambda: render_fpv(ws, poses, 224), 2),
        ("local map 51x51", lambda: render_local_map(ws, poses, 51), 10),
        ("fpv 64 + local map 51", lambda: (render_fpv(ws, poses, 64), render_local_map(ws, poses, 51)), 5),
    ]
    for label, fn, inner in rows:
        wall, cpu = best_us(fn, batch, repeats, inner)
        print(f"{label:24s} {wall:8.1f} us/image wall   {cpu:8.1f} us/image cpu")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    main(a.workspace, a.batch, a.repeats)
