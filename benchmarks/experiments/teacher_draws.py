"""Does the teacher loop near the goal because it acts greedily? The NNQL teacher's greedy action
against actions drawn from its own rank targets, through the running mesh, by hand:

    python -m benchmarks.experiments.teacher_draws --workspace house [--temperatures 0 0.2 0.5] [--episodes 200] [--json]

Each temperature T is one score of ``teacher/{ws}/act`` (protocol/teacher.py ``ActRequest``): T = 0
the greedy safe action (the paper's), T > 0 an action drawn with probability proportional to
t^(1/T) from its rank targets t, by the students' rule, with draws derived from each episode and
step. The default T = 0.2 is the students' acting temperature, chosen for them on the house and
the office. Failures are named as ``measure_failures`` names them.
"""

from __future__ import annotations

import argparse
import json
import sys

from benchmarks import page
from benchmarks.experiments.measure_failures import failure_kinds
from services.evaluate.episodes import TeacherPlanner, evaluate
from services.mesh.config import MeshConfig, open_session

TITLE = "The teacher, greedy and drawn"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="house")
    ap.add_argument("--temperatures", nargs="+", type=float, default=[0.0, 0.2])
    page.add_test_options(ap)
    page.add_out_option(ap, "teacher-draws")
    a = ap.parse_args()
    cfg = MeshConfig.from_env()
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.teacher_draws"):
        for t in a.temperatures:
            planner = TeacherPlanner(session, a.workspace, cfg.prefix, temperature=t)
            summary, records = evaluate(session, a.workspace, planner, a.episodes, a.seed, prefix=cfg.prefix)
            failed = [r for r in records if not r["success"]]
            kinds = failure_kinds(failed)
            row = {"workspace": a.workspace, "temperature": t, "success_rate": summary["success_rate"],
                   "spl": summary["spl"], "failures": len(failed), "failures_by_kind": kinds}
            print(json.dumps(row) if a.json else
                  f"{a.workspace} teacher at T = {t:g}: success {100 * row['success_rate']:.1f}%, SPL {row['spl']:.3f}, "
                  f"{len(failed)} failures: " + ", ".join(f"{k} {v}" for k, v in kinds.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
