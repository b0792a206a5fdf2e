"""Where failed test episodes end: the final geodesic distance to the goal of every failure, for
any planners, through the running mesh (`make up`, or a mesh of the demo's data folder), by hand:

    python -m benchmarks.experiments.measure_failures --workspace office [--planners teacher student:mlp] [--episodes 200] [--json]

The test starts are the evaluator's (``--seed``, 0 as the demo's table); each planner is scored in
this process by the code ``lmdpgn eval`` uses. A failure that ends within a metre of the goal got
there and did not finish (each move is 0.5 m, success is within 0.25 m); one far away was lost,
either going round in one place (``looping``) or still on its way (``wandering``).
What it prints is also written as a results page (``--out``, default docs/results/measure_failures.md).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from benchmarks import page
from protocol import keys
from protocol.sim import InfoReply, InfoRequest
from services.evaluate.episodes import evaluate, make_planner
from services.evaluate.pictures import MapView, Panel, draw_panels
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import call

TITLE = "Where failed test episodes end"

BINS_M = (0.5, 1.0, 2.0)
"""upper edges of the final-distance bins, metres (the last bin is everything beyond)"""
PICTURE_FAILURES = 8
"""failed episodes drawn per planner with --picture"""
NEAR_M = 1.0
"""a failure that ends nearer than this got to the goal and did not finish"""
LOOP_STEPS, LOOP_RADIUS_M = 20, 1.0
"""a failure farther away whose last LOOP_STEPS positions all lie within LOOP_RADIUS_M of their mean
went round in one place (a loop or an oscillation); else it was still on its way (wandering)"""


def failure_kind(record: dict) -> str:
    """``near``, ``looping`` or ``wandering`` for a failed episode's record (its final geodesic distance,
    metres, and its trajectory, world frame)."""
    if record["final_distance_m"] < NEAR_M:
        return "near"
    xy = np.asarray(record["trajectory"], dtype=np.float64)[-LOOP_STEPS:, :2]
    if len(xy) >= LOOP_STEPS and np.hypot(*(xy - xy.mean(axis=0)).T).max() <= LOOP_RADIUS_M:
        return "looping"
    return "wandering"


def failure_kinds(failed: list[dict]) -> dict[str, int]:
    """How many of the failed records are of each kind (``failure_kind``)."""
    return {k: sum(failure_kind(r) == k for r in failed) for k in ("near", "looping", "wandering")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--planners", nargs="+", default=["teacher", "student:mlp"])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="seed of the test starts (default 0, the demo's)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--teacher-temperature", type=float, metavar="T",
                    help="the teacher's acting temperature (0: greedy, the paper's); default its own")
    ap.add_argument("--picture", metavar="PNG", help="draw up to 8 failed episodes of each planner, one row per "
                    "planner, in this file (the start dot red, the goal green)")
    page.add_out_option(ap, "measure_failures")
    a = ap.parse_args()
    cfg = MeshConfig.from_env()
    rows = []
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.measure_failures"):
        for name in a.planners:
            planner = make_planner(name, session, a.workspace, cfg.prefix, seed=a.seed, fpv_size=64, data_dir=None)
            if name == "teacher" and a.teacher_temperature is not None:
                planner.temperature = a.teacher_temperature
            summary, records = evaluate(session, a.workspace, planner, a.episodes, a.seed, prefix=cfg.prefix)
            d = np.array([r["final_distance_m"] for r in records if not r["success"]])
            edges = (0.0, *BINS_M, np.inf)
            counts = {f"{lo:g}-{hi:g} m": int(((d >= lo) & (d < hi)).sum()) for lo, hi in zip(edges, edges[1:])}
            failed = [r for r in records if not r["success"]]
            kinds = failure_kinds(failed)
            row = {"workspace": a.workspace, "planner": name, "success_rate": summary["success_rate"], "failures": int(len(d)),
                   "failures_by_final_distance": counts, "failure_median_m": float(np.median(d)) if len(d) else None,
                   "failures_by_kind": kinds,
                   "failure_start_median_m": float(np.median([r["shortest_path_m"] for r in failed])) if failed else None}
            print(json.dumps(row) if a.json else
                  f"{a.workspace} {name}: success {100 * row['success_rate']:.1f}%, {len(d)} failures ending at "
                  + ", ".join(f"{k}: {v}" for k, v in counts.items())
                  + "; " + ", ".join(f"{k} {v}" for k, v in kinds.items()), flush=True)
            rows.append([Panel(np.asarray(r["trajectory"]), f"{name}, {r['id'].rsplit('-', 1)[-1]}: {failure_kind(r)}, "
                               f"{r['final_distance_m']:.2f} m") for r in failed[:PICTURE_FAILURES]])
        if a.picture:
            info = call(session, keys.SIM_INFO.key(cfg.prefix, workspace=a.workspace), InfoRequest(include_grid=True),
                        InfoReply, timeout=10.0)
            draw_panels(a.picture, MapView.from_info(info), [r for r in rows if r] or [[None]],
                        title=f"failed test episodes on {a.workspace} (seed {a.seed})")
            print(f"drew {a.picture}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
