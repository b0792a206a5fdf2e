"""The foreign student's success, drawing and by argmax, through the running mesh (`make up`, or a
mesh of the demo's data folder with the transfer module and the embedding service), by hand:

    python -m benchmarks.experiments.measure_foreign_student [--workspace apartment office house] [--episodes 200] [--json]

For each workspace it starts ``examples/foreign_student/student.py`` as a subprocess (it downloads
``kd/{ws}/dataset`` and trains itself), waits for its liveliness token, and scores it on the fixed
test starts (``--test-seed``, 0 as the demo's table) with the evaluator's ``StudentPlanner``: once at
its own temperature and once at temperature 0 (argmax), beside the random planner. What it prints is
also written as a results page (``--out``, default docs/results/measure_foreign_student.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from benchmarks import page
from benchmarks.harness import ROOT
from services.evaluate.episodes import RandomPlanner, StudentPlanner, evaluate
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import alive

TITLE = "The foreign student, drawing and by argmax"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", nargs="+", default=["apartment", "office", "house"])
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=0, help="seed of the test starts (default 0, the demo's)")
    ap.add_argument("--wait", type=float, default=300.0, help="seconds to wait for the student to be live (default 300)")
    ap.add_argument("--json", action="store_true")
    page.add_out_option(ap, "measure_foreign_student")
    a = ap.parse_args()
    cfg = MeshConfig.from_env()
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.measure_foreign_student"):
        run(a, cfg, session)
    return 0


def run(a: argparse.Namespace, cfg: MeshConfig, session) -> None:
    for ws in a.workspace:
        name = f"numpy_softmax_{ws}"
        proc = subprocess.Popen([sys.executable, str(ROOT / "examples/foreign_student/student.py"), "--name", name,
                                 "--workspace", ws, "--connect", ",".join(cfg.connect), "--prefix", cfg.prefix],
                                stderr=subprocess.DEVNULL)
        try:
            t0 = time.monotonic()
            while ("student", name) not in alive(session, cfg.prefix, "student", timeout=0.5):
                if time.monotonic() - t0 > a.wait or proc.poll() is not None:
                    raise SystemExit(f"measure_foreign_student: the foreign student of {ws} did not come up")
                time.sleep(0.5)
            row = {"workspace": ws, "ready_seconds": time.monotonic() - t0}
            for label, t in (("drawing", None), ("argmax", 0.0)):
                sc, _ = evaluate(session, ws, StudentPlanner(session, ws, name, cfg.prefix, temperature=t), a.episodes,
                                 a.test_seed, prefix=cfg.prefix)
                row |= {f"{label}_success_rate": sc["success_rate"], f"{label}_success_ci95": sc["success_ci95"],
                        f"{label}_spl": sc["spl"]}
            row["random_success_rate"] = evaluate(session, ws, RandomPlanner(seed=a.test_seed), a.episodes, a.test_seed,
                                                  prefix=cfg.prefix)[0]["success_rate"]
        finally:
            proc.terminate()
            proc.wait(30)
        print(json.dumps(row) if a.json else
              f"{ws}: drawing {100 * row['drawing_success_rate']:.1f}% [{100 * row['drawing_success_ci95'][0]:.1f}, "
              f"{100 * row['drawing_success_ci95'][1]:.1f}], argmax {100 * row['argmax_success_rate']:.1f}%, "
              f"random {100 * row['random_success_rate']:.1f}%", flush=True)


if __name__ == "__main__":
    sys.exit(main())
