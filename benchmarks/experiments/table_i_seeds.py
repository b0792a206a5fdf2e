"""Table I as the spread over training seeds: min / median / max of each planner's success and SPL.

Runs ``lmdpgn demo --train-seed S`` from an empty data folder for each seed (or, with
``--reports``, reads reports already made that way), then writes the page that the README's
Table I comes from, with the machine's CPU named and every run's own row, and says for every run
whether the student met its targets (>= 95 % and >= its teacher - 2 points).

    python -m benchmarks.experiments.table_i_seeds --seeds 0 1 2 --out docs/results/table-i.md
    python -m benchmarks.experiments.table_i_seeds --reports runs/seed0/latest runs/seed1/latest ... --out ...
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import page

TITLE = "Table I over training seeds"
MODULE = "benchmarks.experiments.table_i_seeds"
PLANNERS = ("random", "teacher", "student:mlp", "oracle")
LABELS = {"random": "Random", "teacher": "NNQL teacher", "student:mlp": "MLP student", "oracle": "Oracle"}
STUDENT_MIN = 0.95
"""the student's target success in every run"""
TEACHER_GAP = 0.02
"""the student may lie at most this far below its own teacher, in every run"""


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_seed(seed: int, root: Path, extra: list[str]) -> tuple[Path, float]:
    """``lmdpgn demo --train-seed seed`` from an empty ``root/seed{seed}``: (its report folder, seconds)."""
    base = root / f"seed{seed}"
    if base.exists() and any(base.iterdir()):
        sys.exit(f"table_i_seeds: {base} is not empty; the spread is over runs from an empty data folder")
    t = time.monotonic()
    argv = [sys.executable, "-m", "services.cli", "demo", "--train-seed", str(seed), "--data-dir", str(base / "data"),
            "--run-dir", str(base / "run"), "--runs-dir", str(base / "runs"), *extra]
    code = subprocess.call(argv)
    if code != 0:
        sys.exit(f"table_i_seeds: the demo of train seed {seed} exited with {code}; see {base / 'run' / 'logs'}")
    return base / "runs" / "latest", time.monotonic() - t


def load(report_dir: Path) -> tuple[dict, list[dict]]:
    """(the report's header: train_seed, seed, data_dir, ..., with ``stages``: {stage: (seconds,
    detail)} from its stage table; its entries)"""
    entries = json.loads((report_dir / "report.json").read_text())
    head: dict = {"stages": {}}
    for line in (report_dir / "report.md").read_text().splitlines():
        if line.startswith("profile ") and "train_seed" not in head:
            words = line.replace(",", "").split()
            head.update(zip(words[::2], words[1::2]))
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and ": " in cells[0]:
            try:
                head["stages"][cells[0]] = (float(cells[1]), cells[2])
            except ValueError:
                pass
    return head, entries


def spread(values: list[float], scale: float = 100.0, digits: int = 1) -> str:
    lo, mid, hi = min(values), statistics.median(values), max(values)
    return f"{scale * lo:.{digits}f} / {scale * mid:.{digits}f} / {scale * hi:.{digits}f}"


def make_page(runs: list[tuple[dict, list[dict]]], command: str, seconds: list[float | None]) -> str:
    workspaces = list(dict.fromkeys(e["workspace"] for _, entries in runs for e in entries))
    by = {(h.get("train_seed", "?"), e["workspace"], e["planner"]): e for h, entries in runs for e in entries}
    seeds = [h.get("train_seed", "?") for h, _ in runs]
    episodes = sorted({e["episodes"] for _, entries in runs for e in entries})
    out = [f"Machine: {cpu_name()}, {platform.machine()}; training seeds {', '.join(seeds)}, each from an empty data "
           f"folder; {', '.join(map(str, episodes))} test episodes per planner (test seed "
           f"{runs[0][0].get('seed', '?')}, the same starts for every planner and run). Float results differ between CPUs, "
           "so the same seeds on another machine give other numbers; on one machine a seed gives the same numbers again.",
           "", "## Success (%), min / median / max over the training seeds", "",
           "| workspace | " + " | ".join(LABELS[p] for p in PLANNERS) + " |", "|---|" + "---:|" * len(PLANNERS)]
    for ws in workspaces:
        cells = [spread([by[(s, ws, p)]["success_rate"] for s in seeds if (s, ws, p) in by]) for p in PLANNERS]
        out.append(f"| {ws} | " + " | ".join(cells) + " |")
    out += ["", "## SPL, min / median / max", "", "| workspace | " + " | ".join(LABELS[p] for p in PLANNERS) + " |",
            "|---|" + "---:|" * len(PLANNERS)]
    for ws in workspaces:
        cells = [spread([by[(s, ws, p)]["spl"] for s in seeds if (s, ws, p) in by], 1.0, 3) for p in PLANNERS]
        out.append(f"| {ws} | " + " | ".join(cells) + " |")
    out += ["", "## Every run", "", "| train seed | workspace | teacher % | student % | student SPL | oracle SPL | "
            f"student >= {100 * STUDENT_MIN:.0f} % and >= teacher - {100 * TEACHER_GAP:.0f} |", "|---:|---|---:|---:|---:|---:|---|"]
    met = []
    for s in seeds:
        for ws in workspaces:
            t, st, o = (by.get((s, ws, p)) for p in ("teacher", "student:mlp", "oracle"))
            if not (t and st and o):
                continue
            ok = st["success_rate"] >= STUDENT_MIN and st["success_rate"] >= t["success_rate"] - TEACHER_GAP - 1e-9
            met.append(ok)
            out.append(f"| {s} | {ws} | {100 * t['success_rate']:.1f} | {100 * st['success_rate']:.1f} | {st['spl']:.3f} | "
                       f"{o['spl']:.3f} | {'yes' if ok else '**no**'} |")
    out += ["", f"The student met both targets in {sum(met)} of {len(met)} runs.", "",
            "## The student seeds each run chose among", "",
            "Success on the selection starts (never test starts) of each student seed, and the one served:", "",
            "| train seed | workspace | choice |", "|---:|---|---|"]
    for h, _ in runs:
        for ws in workspaces:
            _, detail = h["stages"].get(f"{ws}: student", (0.0, "-"))
            out.append(f"| {h.get('train_seed', '?')} | {ws} | {detail} |")
    trained = [sum(t for name, (t, _) in h["stages"].items() if not name.startswith(("mesh", "report"))) for h, _ in runs]
    if all(trained):
        out += ["", "Stage time of each demo from empty (training and scoring, the mesh's start and stop left out): "
                + ", ".join(f"seed {s}: {t / 60:.1f} min" for s, t in zip(seeds, trained)) + "."]
    if any(x is not None for x in seconds):
        out += ["", "Wall time of each demo from empty: " + ", ".join(
            f"seed {s}: {x / 60:.1f} min" for s, x in zip(seeds, seconds) if x is not None) + "."]
    return page.render(TITLE, command, [("markdown", "\n".join(out))])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--seeds", type=int, nargs="+", help="train seeds to run from an empty data folder each")
    g.add_argument("--reports", type=Path, nargs="+", help="report folders of demos already run that way")
    p.add_argument("--root", type=Path, default=Path("runs/table-i"), help="where --seeds runs go (default runs/table-i)")
    page.add_out_option(p, "table-i")
    p.add_argument("--demo-args", nargs=argparse.REMAINDER, default=[], help="further flags of lmdpgn demo (last)")
    a = p.parse_args(argv)
    seconds: list[float | None] = []
    if a.seeds is not None:
        dirs = []
        for s in a.seeds:
            d, t = run_seed(s, a.root, a.demo_args)
            dirs.append(d)
            seconds.append(t)
        command = page.command_line(MODULE, argv)
    else:
        dirs, seconds = a.reports, [None] * len(a.reports)
        heads = [load(d)[0] for d in dirs]
        command = "\n".join(f"lmdpgn demo --train-seed {h.get('train_seed', '?')} --data-dir {h.get('data_dir', '?')}  "
                            "# from an empty data folder" for h in heads) + "\n" + page.command_line(MODULE, argv)
    text = make_page([load(d) for d in dirs], command, seconds)
    page.write(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
