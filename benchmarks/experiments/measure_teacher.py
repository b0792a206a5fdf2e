"""The teacher's success over training seeds, through the running mesh (`make up`), run by hand:

    python -m benchmarks.experiments.measure_teacher --workspaces apartment office house --seeds 1 2 0 --episodes 200

For each workspace and seed: `lmdpgn train teacher --workspace W --seed S --json` (default budget),
then `lmdpgn eval --planner teacher --workspace W --episodes N --seed 1 --json` on the fixed test
starts. The model of the last seed stays in data/models/{W}/teacher.npz (the one served); the
others are kept beside it as teacher.seed{S}.npz. Prints one JSON line per run and a table, and
writes them as a results page (``--out``, default docs/results/measure_teacher.md); ``--jsonl``
appends the JSON lines to a file as well, run by run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import page

LMDPGN = [sys.executable, "-m", "services.cli"]
TITLE = "The teacher's success over training seeds"


def _json(argv: list[str]) -> dict:
    out = subprocess.run(LMDPGN + argv + ["--json"], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({out.returncode}): {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    ap.add_argument("--workspaces", nargs="+", default=["apartment", "office", "house"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 0], help="training seeds; the last one stays served")
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=1, help="seed of the test starts (default 1, as the README)")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--jsonl", default=None, metavar="PATH", help="append the JSON lines to this file too, run by run")
    page.add_out_option(ap, "measure_teacher")
    a = ap.parse_args()
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_teacher"):
        run(a)


def run(a: argparse.Namespace) -> None:
    rows = []
    for ws in a.workspaces:
        model = Path(a.data_dir) / "models" / ws / "teacher.npz"
        fpv = Path(a.data_dir) / "models" / ws / "fpv.pt"
        for _ in range(1200):  # the embedding of this workspace may still be training: wait, bounded (20 min)
            if fpv.is_file():
                break
            time.sleep(1.0)
        for seed in a.seeds:
            tr = _json(["train", "teacher", "--workspace", ws, "--seed", str(seed), "--data-dir", a.data_dir])
            time.sleep(1.5)  # the service reloads a model whose mtime changed; give it a fresh mtime tick
            ev = _json(["eval", "--planner", "teacher", "--workspace", ws, "--episodes", str(a.episodes), "--seed", str(a.test_seed)])
            shutil.copy2(model, model.with_name(f"teacher.seed{seed}.npz"))
            row = {"workspace": ws, "train_seed": seed,
                   **{k: tr[k] for k in ("episodes", "transitions", "centres", "train_seconds", "time_s")},
                   **{k: ev[k] for k in ("success_rate", "success_ci95", "spl", "mean_final_distance_m", "collisions_per_episode")}}
            print(json.dumps(row), flush=True)
            if a.jsonl:
                with open(a.jsonl, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
            rows.append(row)
    print(f"\n{'workspace':<10} {'seed':>4} {'success [95% CI]':>22} {'SPL':>6} "
          f"{'episodes':>8} {'centres':>7} {'train s':>7}  where the time went")
    for r in rows:
        lo, hi = r["success_ci95"]
        where = ", ".join(f"{k} {v:.0f}" for k, v in r["time_s"].items())
        print(f"{r['workspace']:<10} {r['train_seed']:>4} {100 * r['success_rate']:>7.1f}% [{100 * lo:5.1f}, {100 * hi:5.1f}] "
              f"{r['spl']:>6.3f} {r['episodes']:>8} {r['centres']:>7} {r['train_seconds']:>7.0f}  {where}")


if __name__ == "__main__":
    main()
