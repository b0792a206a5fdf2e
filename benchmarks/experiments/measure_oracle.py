"""Oracle success per workspace, in process (50-step episodes from seeded starts).

A measurement run by hand, not a test: ``python -m benchmarks.experiments.measure_oracle [NAMES]
--episodes 500``; what it prints is also written as a results page (``--out``, default
docs/results/measure_oracle.md). It lives here, not in services/oracle/, so that the oracle
service never imports the simulator.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks import page
from services.core import geodesic
from services.oracle.planner import rollout, sample_starts
from services.sim.workspaces import list_workspaces, load_workspace

TITLE = "Oracle success per workspace, in process"


def main() -> None:
    ap = argparse.ArgumentParser(description="Oracle success per workspace (50-step episodes)", allow_abbrev=False)
    ap.add_argument("workspaces", nargs="*", help="names (default: every known workspace)")
    ap.add_argument("--episodes", type=int, default=500, help="episodes per workspace (default 500)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the starts (default 0)")
    ap.add_argument("--steps", type=int, default=50, help="step limit (default 50)")
    page.add_out_option(ap, "measure_oracle")
    args = ap.parse_args()
    with page.results_page(args.out, TITLE, "benchmarks.experiments.measure_oracle"):
        run(args)


def run(args: argparse.Namespace) -> None:
    names = args.workspaces or [n for n, _ in list_workspaces()]
    for name in names:
        ws = load_workspace(name)
        t = time.perf_counter()
        field = geodesic.compute_field(ws)
        t_field = time.perf_counter() - t
        rng = np.random.default_rng(args.seed)
        starts = sample_starts(ws, field, args.episodes, rng)
        t = time.perf_counter()
        res = rollout(ws, field, starts, rng, args.steps)
        t_roll = time.perf_counter() - t
        s = res["success"]
        spl = np.where(s, res["shortest_path_m"] / np.maximum(res["path_length_m"], res["shortest_path_m"]), 0).mean()
        print(f"{name:15s} grid {ws.shape} dijkstra {t_field:.2f}s  success {s.mean():.3f} "
              f"({s.sum()}/{s.size})  SPL {spl:.3f}  steps {res['steps'].mean():.1f}  "
              f"collisions/ep {res['collisions'].mean():.2f}  starts {ws.start_distance} m  "
              f"rollout {t_roll:.1f}s", flush=True)


if __name__ == "__main__":
    main()
