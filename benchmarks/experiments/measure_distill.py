"""Ablation of sampling-efficient distillation, through the running mesh (`make up`), by hand:

    python -m benchmarks.experiments.measure_distill --workspace apartment [--fractions 0.125 0.25 0.5 1] [--seeds 0 1 2] [--json]

It reads the workspace's collected data set (`lmdpgn distill` first), and for the first fraction f
of its rounds (so that the teacher queries are counted exactly: every sample of those rounds cost
one) trains two students, on the merged set and on every raw sample, and scores both through the
mesh on the fixed test starts (the students are served in this process, on the live router). It
prints the samples before and after merging, success with intervals against teacher queries for
both (CSV and PNG in data/runs/), and the teacher queries at which the merged student first reaches
the raw student's final success. With several ``--seeds`` every point is trained once per seed (the
weights, held-out tenth and batch order) and the curve and the comparison use the mean over seeds:
one student per point measures its seed as much as the data. What it prints is also written as a
results page (``--out``, default docs/results/measure_distill.md).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from benchmarks import page
from benchmarks.experiments.measure_student_seeds import train_and_score
from services.distill.merge import merge
from services.distill.store import KdStore
from services.mesh.config import MeshConfig, open_session
from services.student import train

TITLE = "Merging against raw samples, at equal teacher queries"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--fractions", nargs="+", type=float, default=[0.125, 0.25, 0.5, 1.0])
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=40, help="student epochs (default 40, as lmdpgn train student)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="student seeds per point (default 0)")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--json", action="store_true")
    page.add_out_option(ap, "measure_distill")
    a = ap.parse_args()
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_distill"):
        run(a)


def run(a: argparse.Namespace) -> None:
    ws = a.workspace
    store = KdStore.open(a.data_dir, ws)
    arr = store.arrays()
    rounds = np.array([int(e.split("-")[-2]) for e in arr["episode"]])  # kd-{seed}-{k}: the reset seed encodes the round
    order = np.unique(rounds)
    cfg = MeshConfig.from_env()
    session = open_session(cfg)
    out_dir = Path(a.data_dir) / "runs" / f"{ws}__kd_ablation__{int(time.time())}"
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for f in a.fractions:
        use = np.isin(rounds, order[: max(1, int(round(f * len(order))))])
        sub = {k: v[use] for k, v in arr.items()}
        m = merge(sub["lmd"], sub["target"], sub["safe"])
        for kind, (x, t, s) in {"merged": (m.lmd, m.target, m.safe), "raw": (sub["lmd"], sub["target"], sub["safe"])}.items():
            for seed in a.seeds:
                name = f"abl-{kind}-{int(f * 1000)}-{seed}"
                config = train.Config(workspace=ws, name=name, seed=seed, epochs=a.epochs, raw=kind == "raw", data_dir=a.data_dir)
                r, (score,) = train_and_score(session, cfg, config, x, t, s, a.episodes, a.test_seed)
                row = {"workspace": ws, "fraction": f, "kind": kind, "seed": seed, "teacher_queries": int(use.sum()),
                       "raw_samples": int(use.sum()), "merged_samples": int(len(m.merged)), "train_samples": int(len(x)),
                       "success_rate": score["success_rate"], "success_ci95": score["success_ci95"], "spl": score["spl"],
                       "train_seconds": r["train_seconds"]}
                rows.append(row)
                print(json.dumps(row) if a.json else
                      f"{kind:<6} f={f:<6} seed {seed} queries {row['teacher_queries']:>6} samples {row['train_samples']:>6}  "
                      f"success {100 * row['success_rate']:5.1f}% [{100 * row['success_ci95'][0]:.1f}, "
                      f"{100 * row['success_ci95'][1]:.1f}]  SPL {row['spl']:.3f}  ({row['train_seconds']:.0f} s)", flush=True)
    session.close()
    with open(out_dir / "curve.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=[k for k in rows[0] if k != "success_ci95"] + ["ci_low", "ci_high"])
        w.writeheader()
        for r in rows:
            w.writerow({**{k: v for k, v in r.items() if k != "success_ci95"},
                        "ci_low": r["success_ci95"][0], "ci_high": r["success_ci95"][1]})
    from services.core.plot import line_plot

    q = sorted({r["teacher_queries"] for r in rows})
    by = {k: [float(np.mean([r["success_rate"] for r in rows if r["kind"] == k and r["teacher_queries"] == x])) for x in q]
          for k in ("merged", "raw")}
    seeds = f" (mean of {len(a.seeds)} seeds)" if len(a.seeds) > 1 else ""
    line_plot(out_dir / "curve.png", q, {f"merged student{seeds}": by["merged"], f"raw student{seeds}": by["raw"]},
              xlabel="teacher queries", ylabel="test success rate", title=f"student success against teacher queries, {ws}")
    final_raw = by["raw"][-1]
    reach = next((x for x, s in zip(q, by["merged"]) if s >= final_raw), None)
    summary = {"workspace": ws, "raw_samples": int(len(arr["step"])),
               "merged_samples": int(len(merge(arr["lmd"], arr["target"], arr["safe"]).merged)),
               "raw_final_success": final_raw, "merged_reaches_raw_final_at_queries": reach,
               "query_saving": (q[-1] / reach) if reach else None, "seeds": a.seeds,
               "mean_success": {k: dict(zip(q, v)) for k, v in by.items()}, "curve": str(out_dir / "curve.png")}
    print(json.dumps(summary) if a.json else f"\n{summary}")


if __name__ == "__main__":
    main()
