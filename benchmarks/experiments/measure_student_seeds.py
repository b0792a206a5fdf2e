"""The student's success across training seeds on one data set, through the running mesh
(`make up`, or `lmdpgn demo` left up), by hand:

    python -m benchmarks.experiments.measure_student_seeds --workspace house [--seeds 0 1 2 3 4] [--episodes 200] [--json]

For each seed it trains the student exactly as ``lmdpgn train student`` does (the merged set of
the workspace's collected data, in the data set's order; the seed draws the weights, the held-out
tenth and the batch order), serves it in this process on the live router under the name
``seed{S}``, and scores it on the fixed test starts (``--test-seed``, 0 as the demo's table). The
teacher, its data set and the LMD classifier stay fixed, so the spread printed at the end is the
student's own run-to-run spread: what one student per workspace cannot show. What it prints is also
written as a results page (``--out``, default docs/results/measure_student_seeds.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from benchmarks import page
from services.distill.merge import merge
from services.distill.store import KdStore
from services.evaluate.episodes import StudentPlanner, evaluate
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service
from services.student import train
from services.student.service import Student, serve_student

TITLE = "The student's success across training seeds"


def train_and_score(session, cfg: MeshConfig, config: train.Config, lmd, target, safe, episodes: int, test_seed: int,
                    keep: bool = False, temperatures: tuple = (None,)) -> tuple[dict, list[dict]]:
    """Train a student on (lmd, target, safe) as ``lmdpgn train student`` does, serve it in this
    process under ``config.name``, score it on the test starts of ``test_seed`` once per acting
    temperature (None: the student's own, services/student/mlp.py ACT_TEMPERATURE; 0: argmax):
    (training result, one ``lmdpgn eval`` summary per temperature). The model file is deleted
    afterwards unless ``keep``."""
    r = train.train(config, lmd, target, safe)
    scores = []
    with Service(open_session(cfg), "student", instance=config.name, prefix=cfg.prefix) as svc:
        serve_student(svc, Student(session, config.name, config.data_dir, cfg.prefix))
        for t in temperatures:
            planner = StudentPlanner(session, config.workspace, config.name, cfg.prefix, temperature=t)
            scores.append(evaluate(session, config.workspace, planner, episodes, test_seed, prefix=cfg.prefix)[0])
    if not keep:
        Path(config.model_path).unlink(missing_ok=True)
    return r, scores


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=0, help="seed of the test starts (default 0, the demo's)")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--keep", action="store_true", help="keep the seed{S} students (default: delete them after scoring)")
    ap.add_argument("--greedy-too", action="store_true",
                    help="score each seed also at temperature 0 (argmax), beside the student's own drawing")
    ap.add_argument("--temperatures", nargs="+", type=float, default=[],
                    help="score each seed also at these acting temperatures (fields t{T}_success_rate, t{T}_spl)")
    ap.add_argument("--json", action="store_true")
    page.add_out_option(ap, "measure_student_seeds")
    a = ap.parse_args()
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_student_seeds"):
        run(a)
    return 0


def run(a: argparse.Namespace) -> None:
    ws = a.workspace
    arr = KdStore.open(a.data_dir, ws).arrays()
    m = merge(arr["lmd"], arr["target"], arr["safe"])
    cfg = MeshConfig.from_env()
    session = open_session(cfg)
    rows = []
    for seed in a.seeds:
        name = f"seed{seed}"
        config = train.Config(workspace=ws, name=name, seed=seed, data_dir=a.data_dir)
        r, scores = train_and_score(session, cfg, config, m.lmd, m.target, m.safe, a.episodes, a.test_seed, keep=a.keep,
                                    temperatures=(None, *([0.0] if a.greedy_too else []), *a.temperatures))
        score = scores[0]
        row = {"workspace": ws, "seed": seed, "samples": int(len(m.lmd)), "val_kl": r["val_kl"],
               "val_agreement": r["val_agreement"], "best_epoch": r["best_epoch"], "success_rate": score["success_rate"],
               "success_ci95": score["success_ci95"], "spl": score["spl"], "train_seconds": r["train_seconds"]}
        if a.greedy_too:
            row |= {"greedy_success_rate": scores[1]["success_rate"], "greedy_success_ci95": scores[1]["success_ci95"],
                    "greedy_spl": scores[1]["spl"]}
        for t, sc in zip(a.temperatures, scores[1 + a.greedy_too:]):
            row |= {f"t{t:g}_success_rate": sc["success_rate"], f"t{t:g}_spl": sc["spl"]}
        rows.append(row)
        print(json.dumps(row) if a.json else
              f"seed {seed}: success {100 * row['success_rate']:5.1f}% [{100 * row['success_ci95'][0]:.1f}, "
              f"{100 * row['success_ci95'][1]:.1f}]  SPL {row['spl']:.3f}  held-out KL {row['val_kl']:.4f}  "
              f"agreement {row['val_agreement']:.3f}  best epoch {row['best_epoch']}  ({row['train_seconds']:.0f} s)"
              + (f"  argmax {100 * row['greedy_success_rate']:5.1f}% SPL {row['greedy_spl']:.3f}" if a.greedy_too else ""),
              flush=True)
    session.close()
    s = np.array([r["success_rate"] for r in rows])
    summary = {"workspace": ws, "seeds": a.seeds, "episodes": a.episodes, "test_seed": a.test_seed,
               "success_mean": float(s.mean()), "success_sd": float(s.std(ddof=1)) if len(s) > 1 else 0.0,
               "success_min": float(s.min()), "success_max": float(s.max())}
    if a.greedy_too:
        g = np.array([r["greedy_success_rate"] for r in rows])
        summary |= {"greedy_success_mean": float(g.mean()), "greedy_success_sd": float(g.std(ddof=1)) if len(g) > 1 else 0.0}
    for t in a.temperatures:
        summary[f"t{t:g}_success_mean"] = float(np.mean([r[f"t{t:g}_success_rate"] for r in rows]))
        summary[f"t{t:g}_spl_mean"] = float(np.mean([r[f"t{t:g}_spl"] for r in rows]))
    print(json.dumps(summary) if a.json else
          f"\n{ws}: success over {len(s)} seeds mean {100 * s.mean():.1f}%, sd {100 * summary['success_sd']:.1f}, "
          f"range {100 * s.min():.1f}-{100 * s.max():.1f}%"
          + (f"; argmax mean {100 * summary['greedy_success_mean']:.1f}%, sd {100 * summary['greedy_success_sd']:.1f}"
             if a.greedy_too else ""))


if __name__ == "__main__":
    sys.exit(main())
