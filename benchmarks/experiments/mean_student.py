"""Would the mean of the demo's student seeds beat the one it serves? Through a running mesh of a
finished demo's data folder, by hand:

    python -m benchmarks.experiments.mean_student --data-dir D --workspace house [office ...] [--episodes 200] [--json]

The demo trains three student seeds per workspace and serves the one with the highest success on
the selection starts (services/student/selection.py); their weights stay beside it as
``models/{ws}/student-mlp.seed-{seed}.pt``. This serves, from this process, a student ``mean`` whose
probabilities are the mean of those seeds' probabilities (acting by the same draw rule at the same
temperature), and scores it and the served ``mlp`` on the same test starts with the same draws.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from torch import nn

from benchmarks import page
from services.evaluate.episodes import StudentPlanner, evaluate
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, wait_for
from services.student.service import Student, serve_student
from services.student.train import load_student

TITLE = "The mean of the student seeds against the served one"
NAME = "mean"


class MeanOfStudents(nn.Module):
    """Students of one input as one: its output is the log of their mean probabilities, so that its
    softmax (what ``canonical_probs`` takes) is that mean."""

    def __init__(self, members: list[nn.Module]):
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = torch.stack([torch.softmax(m(x), dim=-1) for m in self.members]).mean(0)
        return torch.log(p.clamp_min(1e-30))


def seed_files(data_dir: str | Path, workspace: str) -> list[Path]:
    return sorted((Path(data_dir) / "models" / workspace).glob("student-mlp.seed-*.pt"))


class MeanStudent(Student):
    """The student service's wiring with the mean of a workspace's seed files as its model."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.means: dict[str, MeanOfStudents] = {}

    def model(self, workspace: str):
        if workspace not in self.means:
            files = seed_files(self.data_dir, workspace)
            self.means[workspace] = MeanOfStudents([load_student(f, workspace)[0] for f in files]).eval()
        return self.means[workspace]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--data-dir", required=True, help="the data folder the mesh serves")
    ap.add_argument("--workspace", nargs="+", default=["house"])
    page.add_test_options(ap)
    page.add_out_option(ap, "mean-student")
    a = ap.parse_args()
    for ws in a.workspace:  # before serving: a handler on Zenoh's thread cannot end the process
        if not seed_files(a.data_dir, ws):
            ap.error(f"no student-mlp.seed-*.pt in {a.data_dir}/models/{ws}: not a finished demo's data folder")
    cfg = MeshConfig.from_env()
    torch.set_num_threads(1)
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.mean_student"):
        student = MeanStudent(session, NAME, a.data_dir, cfg.prefix)
        with Service(session, "student", instance=NAME, prefix=cfg.prefix) as svc:
            serve_student(svc, student)
            wait_for(session, [("student", NAME)], timeout=10.0, prefix=cfg.prefix)  # our own token seen
            for ws in a.workspace:
                row = {"workspace": ws, "seeds": len(seed_files(a.data_dir, ws))}
                for name in ("mlp", NAME):
                    sc, _ = evaluate(session, ws, StudentPlanner(session, ws, name, cfg.prefix), a.episodes, a.seed,
                                     prefix=cfg.prefix)
                    row |= {f"{name}_success_rate": sc["success_rate"], f"{name}_spl": sc["spl"]}
                print(json.dumps(row) if a.json else
                      f"{ws}: served {100 * row['mlp_success_rate']:.1f}% (SPL {row['mlp_spl']:.3f}), mean of "
                      f"{row['seeds']} seeds {100 * row['mean_success_rate']:.1f}% (SPL {row['mean_spl']:.3f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
