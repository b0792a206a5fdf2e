"""Success and SPL as min / median / max over training seeds, from demo reports that need not be
from an empty data folder and may split one seed's workspaces over several reports, by hand:

    python -m benchmarks.experiments.spread_over_seeds --reports 0=runs/real0/latest 0=runs/nav0/latest 1=runs/real1/latest

Each ``SEED=FOLDER`` names a report folder (``report.json``) and the training seed it was made
with; ``SEED=FOLDER@WS,WS`` takes only those workspaces from it (a run that retrained some of
its workspaces beside one that kept the rest). It prints two markdown tables: the spread per workspace (the seeds it has, a single value
where it has one), and every run with whether its student reached 95 %. Only the paper robot's
scores count. ``benchmarks/experiments/table_i_seeds.py`` makes the README's page from runs from empty.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchmarks.experiments import table_i_seeds

STUDENT_MIN = 0.95


def spread(values: list[float], scale: float = 100.0, digits: int = 1) -> str:
    """table_i_seeds' min / median / max, or the one value of a single run."""
    return f"{scale * values[0]:.{digits}f}" if len(values) == 1 else table_i_seeds.spread(values, scale, digits)


def tables(runs: list[tuple[int, list[dict]]]) -> str:
    by: dict[str, dict[str, list[tuple[int, dict]]]] = {}
    for seed, entries in runs:
        for e in entries:
            if e.get("robot", "paper") == "paper":
                by.setdefault(e["workspace"], {}).setdefault(e["planner"], []).append((seed, e))
    out = ["| workspace | train seeds | random % | teacher % | student % | oracle % | teacher SPL | student SPL |",
           "|---|---|---:|---:|---:|---:|---:|---:|"]
    for ws, p in by.items():
        rate = {k: spread([e["success_rate"] for _, e in p.get(k, [])]) if k in p else "-"
                for k in ("random", "teacher", "student:mlp", "oracle")}
        spl = {k: spread([e["spl"] for _, e in p[k]], 1.0, 3) if k in p else "-" for k in ("teacher", "student:mlp")}
        seeds = ", ".join(str(s) for s, _ in p.get("teacher", p.get("student:mlp", [])))
        out.append(f"| {ws} | {seeds} | {rate['random']} | {rate['teacher']} | {rate['student:mlp']} | {rate['oracle']} "
                   f"| {spl['teacher']} | {spl['student:mlp']} |")
    out += ["", "| train seed | workspace | teacher % | student % | student SPL | student >= 95 % |",
            "|---:|---|---:|---:|---:|---|"]
    for ws, p in by.items():
        teacher = dict(p.get("teacher", []))
        for seed, s in p.get("student:mlp", []):
            t = teacher.get(seed)
            teacher_rate = f"{100 * t['success_rate']:.1f}" if t else "-"
            out.append(f"| {seed} | {ws} | {teacher_rate} | {100 * s['success_rate']:.1f} | {s['spl']:.3f} | "
                       + ("yes" if s["success_rate"] >= STUDENT_MIN else "**no**") + " |")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--reports", nargs="+", required=True, metavar="SEED=FOLDER")
    a = ap.parse_args()
    runs = []
    for item in a.reports:
        seed, sep, folder = item.partition("=")
        if not sep or not seed.isdigit():
            ap.error(f"--reports: {item!r} is not SEED=FOLDER or SEED=FOLDER@WS,WS")
        folder, at, only = folder.partition("@")
        path = Path(folder) / "report.json"
        try:
            entries = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            ap.error(f"--reports: cannot read {path} ({exc})")
        if at:
            wanted = set(only.split(","))
            missing = wanted - {e["workspace"] for e in entries}
            if missing:
                ap.error(f"--reports: {path} has no workspace {', '.join(sorted(missing))}")
            entries = [e for e in entries if e["workspace"] in wanted]
        runs.append((int(seed), entries))
    print(tables(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
