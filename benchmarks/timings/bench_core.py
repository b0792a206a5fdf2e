"""Timings of the pure modules that the tests do not time: workspace generation and loading,
Dijkstra, the bumper's safe mask. Printed only (the machine is shared and noisy), best of 3 or 5.

    python -m benchmarks.timings.bench_core [--workspaces apartment office ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.harness import best_of
from services.core import geodesic, motion
from services.core.grid import OCCUPIED, Workspace
from services.sim import generate, workspaces


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--workspaces", nargs="+", default=None, help="workspaces to time (default: every known one)")
    a = ap.parse_args()
    print(f"{'workspace':<16} {'load_s':>7} {'dijkstra_s':>10} {'safe_mask_us/pose (batch 256)':>30}")
    for name in a.workspaces or [n for n, _ in workspaces.list_workspaces()]:
        def load():
            workspaces._load_cached.cache_clear()
            return workspaces.load_workspace(name)
        load_s = best_of(load, 3)
        ws = workspaces.load_workspace(name)
        dij_s = best_of(lambda: geodesic.compute_field(ws), 3)
        field = geodesic.distance_field(ws)
        poses = geodesic.StartSampler(ws, field).sample(256, np.random.default_rng(0))
        motion.safe_mask(ws, poses)
        mask_us = best_of(lambda: motion.safe_mask(ws, poses), 5) / len(poses) * 1e6
        print(f"{name:<16} {load_s:>7.3f} {dij_s:>10.3f} {mask_us:>30.1f}")
    for name in generate.BUILTINS:
        print(f"generate {name}: {best_of(lambda: generate.generate(name), 3):.3f} s")
    occ = np.zeros((500, 600), dtype=np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    occ[100:400:50, 50:550] = OCCUPIED
    blank = np.zeros((1, 3), np.uint8)
    big = Workspace("grid600x500", occ, np.zeros(occ.shape, np.int16), blank, blank, np.zeros(occ.shape + (3,), np.uint8),
                    goal=(30.05, 27.55))
    print(f"dijkstra on an open 600 x 500 grid: {best_of(lambda: geodesic.compute_field(big), 3):.2f} s")


if __name__ == "__main__":
    main()
