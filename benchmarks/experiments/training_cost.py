"""What a building costs to train on this machine: the demo's stage times per workspace against its
free floor, from the reports of finished demos (`lmdpgn demo ... --runs-dir R`), by hand:

    python -m benchmarks.experiments.training_cost --reports runs/seed0/latest runs/real0/latest [--out PAGE]

Training time of a workspace = its embedding, teacher, distill and student stages (the scores and
the mesh's start and stop left out); free floor = its free cells x the cell area. Several reports
of one workspace give several points (other training seeds, other loads on the machine); a workspace
whose artefacts a run partly reused is left out of that run. The page
has the table, a least-squares line (a fixed part and seconds per m^2) and a picture.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks import page
from benchmarks.experiments.table_i_seeds import load
from services.sim.workspaces import load_workspace

TITLE = "Training time per workspace against its free floor"
STAGES = ("embedding", "invariance", "teacher", "distill", "student")


def free_area_m2(name: str) -> float:
    return load_workspace(name).free_area_m2()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--reports", nargs="+", type=Path, required=True, help="report folders (runs/<timestamp> or runs/latest)")
    page.add_out_option(ap, "training-cost")
    a = ap.parse_args()
    rows = []
    for folder in a.reports:
        head, entries = load(folder)
        for ws in sorted({e["workspace"] for e in entries}, key=[e["workspace"] for e in entries].index):
            parts = {s: head["stages"].get(f"{ws}: {s}", (0.0, ""))[0] for s in STAGES}
            if any(head["stages"].get(f"{ws}: {s}", (0.0, ""))[1].startswith("reused") for s in STAGES):
                continue  # an artefact of an earlier run was reused: this run's time is only part of the cost
            rows.append({"workspace": ws, "train_seed": head.get("train_seed", "?"), "free_m2": free_area_m2(ws),
                         "seconds": sum(parts.values()), **parts})
    with page.results_page(a.out, TITLE, "benchmarks.experiments.training_cost") as out:
        area = np.array([r["free_m2"] for r in rows])
        secs = np.array([r["seconds"] for r in rows])
        # a fixed part (the classifiers' epochs, the student seeds) and a part that grows with the floor
        fixed, slope = (np.polyfit(area, secs, 1)[::-1] if len(set(area)) > 1 else (float("nan"), float("nan")))
        lines = ["| workspace | train seed | free floor (m^2) | embedding (s) | teacher (s) | distill (s) | student (s) | "
                 "total (min) | s per m^2 |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in sorted(rows, key=lambda r: (r["free_m2"], str(r["train_seed"]))):
            lines.append(f"| {r['workspace']} | {r['train_seed']} | {r['free_m2']:.0f} | {r['embedding'] + r['invariance']:.0f} | "
                         f"{r['teacher']:.0f} | {r['distill']:.0f} | {r['student']:.0f} | {r['seconds'] / 60:.1f} | "
                         f"{r['seconds'] / r['free_m2']:.1f} |")
        out.markdown("\n".join(lines) + "\n")
        out.markdown(f"Least squares over these runs: **{fixed / 60:.1f} min + {slope:.2f} s per m^2** of free floor "
                     f"({slope * 100 / 60:.1f} min per 100 m^2) on this machine; the points of one workspace differ by the "
                     "load the machine carried while they ran, so the line is a guide, not a promise.\n")
        png = a.out.with_suffix(".png")
        _plot(rows, fixed, slope, png)
        out.markdown(f"![training time against free floor]({png.name})\n")
    return 0


def _plot(rows: list[dict], fixed: float, slope: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for r in rows:
        ax.scatter(r["free_m2"], r["seconds"] / 60, color="tab:blue")
        ax.annotate(r["workspace"], (r["free_m2"], r["seconds"] / 60), fontsize=7, xytext=(3, 3), textcoords="offset points")
    if rows:
        x = np.linspace(0, max(r["free_m2"] for r in rows) * 1.05, 10)
        ax.plot(x, (fixed + slope * x) / 60, color="tab:gray", linestyle="--", label=f"{fixed / 60:.1f} min + {slope:.2f} s per m^2")
        ax.legend()
    ax.set_xlabel("free floor (m^2)")
    ax.set_ylabel("training time (min)")
    ax.set_title("lmdpgn demo on this machine, per workspace")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
