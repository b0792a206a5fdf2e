"""Which of a few student seeds to serve: the one that reaches the goal most often, closed loop.

Students trained on the same data set with different seeds differ by several points of test
success in the house (97.1 +- 2.2 %, five seeds), and held-out KL does not rank them. So the demo
trains ``candidates`` seeds, drives each through the evaluator on starts of its own
(``services/core/seeds.selection_seed``: training starts, never a test seed) and serves the one
with the highest success, then SPL, then the earliest seed. The record of that choice,
``{data_dir}/models/{ws}/student-{name}.selection.json``, names the chosen run, so that a student
file left by an interrupted choice is never taken for a chosen one.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from services.core.atomic import write_atomic

MAX_CANDIDATES = 100
"""student seeds one choice may try (the seeds of train seed S are S * 100 .. S * 100 + 99)"""


@dataclass(frozen=True)
class Candidate:
    """One trained student seed and how it drove on the selection starts."""

    seed: int
    run_name: str
    success_rate: float
    """fraction of the selection episodes that reached the goal"""
    spl: float
    path: str
    """where its weights are kept (``student-{name}.seed-{seed}.pt``)"""


def candidate_seeds(train_seed: int, candidates: int) -> list[int]:
    """The student seeds of a demo run with ``train_seed``: ``train_seed * 100 + i``."""
    if not 1 <= candidates <= MAX_CANDIDATES:
        raise ValueError(f"candidates must be 1..{MAX_CANDIDATES}, got {candidates}")
    return [int(train_seed) * MAX_CANDIDATES + i for i in range(candidates)]


def best(tried: list[Candidate]) -> Candidate:
    """Highest success, then highest SPL, then the earliest tried."""
    return max(tried, key=lambda c: (c.success_rate, c.spl))  # max keeps the first of equals


def record_path(student_file: str | Path) -> Path:
    """``student-mlp.pt`` -> ``student-mlp.selection.json``."""
    p = Path(student_file)
    return p.with_name(p.stem + ".selection.json")


def candidate_path(student_file: str | Path, seed: int) -> Path:
    """``student-mlp.pt`` -> ``student-mlp.seed-{seed}.pt``."""
    p = Path(student_file)
    return p.with_name(f"{p.stem}.seed-{seed}{p.suffix}")


def write_record(student_file: str | Path, tried: list[Candidate], chosen: Candidate, selection_seed: int,
                 episodes: int) -> Path:
    doc = {"chosen": asdict(chosen), "candidates": [asdict(c) for c in tried], "selection_seed": selection_seed,
           "episodes": episodes}
    return write_atomic(record_path(student_file), lambda f: f.write(json.dumps(doc, indent=1).encode()))


def chosen_run(student_file: str | Path) -> str | None:
    """The run name the record says was chosen, or None without a readable record."""
    try:
        return str(json.loads(record_path(student_file).read_text())["chosen"]["run_name"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def copy_atomic(src: str | Path, dst: str | Path) -> Path:
    data = Path(src).read_bytes()
    return write_atomic(dst, lambda f: f.write(data))
