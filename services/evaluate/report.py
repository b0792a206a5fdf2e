"""The evaluation report: the paper's Table I for our workspaces, as Markdown and JSON. Pure: no
Zenoh; scores, maps and trajectories come in as values.

A report is a folder ``{runs_dir}/<timestamp>/`` with

- ``report.json``: a list of entries, one per workspace and planner, each in the fields of
  ``lmdpgn eval --json`` (``episodes.JSON_FIELDS``);
- ``report.md``: Table I (success % with its Wilson 95% interval per workspace and planner: random,
  NNQL teacher, MLP student, the oracle and any other planner scored), the full scores (SPL, final
  distance, collisions), the paper's Table I beside ours, the trajectory pictures, the training
  curves and the stages' times;
- ``trajectories_{ws}.png``: the paper's Fig. 2 style (pictures.py), one row per start, one column
  per planner, so that teacher and student stand side by side on the same start;
- ``curves/{run}.png``: copies of the training curves the caller names.

``{runs_dir}/latest`` is a symlink to the newest report folder (replaced atomically).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import shutil
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from services.core.atomic import write_atomic
from services.evaluate.pictures import MapView, Panel, draw_panels, episode_title

PAPER_TABLE_I: dict[str, dict[str, float]] = {
    "00800-TEEsavR23oF": {"random": 10.20, "teacher": 44.21, "student:mlp": 42.03},
    "00801-HaxA7YrQdEC": {"random": 8.10, "teacher": 29.20, "student:mlp": 27.12},
    "00802-wcojb4TFT3": {"random": 12.60, "teacher": 50.82, "student:mlp": 54.11},
}
"""The paper's Table I, "Performance results (achievement rate [%])" (lmd-pgn.tex, label
tab:goal_achievement_rates): goal achievement within 0.25 m in 50 steps on three HM3D scenes of
Habitat-Sim; columns Random, NNQL (the teacher), MLP (the student). ``paper_table`` parses it
from the .tex (a unit test checks that the two agree)."""

PAPER_COLUMNS = ("random", "teacher", "student:mlp")
CORE_ORDER = ("random", "teacher", "student:mlp", "oracle")
"""columns of Table I, in order; other planners follow in the order they were scored"""
LABELS = {"random": "Random", "teacher": "NNQL teacher", "student:mlp": "MLP student", "oracle": "Oracle"}


def label(planner: str) -> str:
    """'NNQL teacher', 'MLP student', 'student foo' (a foreign student), ..."""
    if planner in LABELS:
        return LABELS[planner]
    if planner.startswith("student:"):
        return f"student {planner.split(':', 1)[1]}"
    return planner


def paper_table(tex: str) -> dict[str, dict[str, float]]:
    """Table I of the paper's .tex source: ``{workspace: {random, teacher, student:mlp}}`` in percent."""
    m = re.search(r"\\label\{tab:goal_achievement_rates\}.*?\\begin\{tabular\}.*?\n(.*?)\\end\{tabular\}", tex, re.S)
    if not m:
        raise ValueError("no tabular after \\label{tab:goal_achievement_rates}")
    out = {}
    for line in m.group(1).splitlines():
        cells = [c.strip() for c in line.replace("\\\\", "").split("&")]
        if len(cells) != 4:
            continue
        try:
            values = [float(c) for c in cells[1:]]
        except ValueError:
            continue  # the header row
        out[cells[0]] = dict(zip(PAPER_COLUMNS, values))
    return out


def planners_in(entries: Iterable[Mapping]) -> list[str]:
    """The planners of ``entries``: Table I's core columns first, then the others as they come."""
    seen = []
    for e in entries:
        if e["planner"] not in seen:
            seen.append(e["planner"])
    return [p for p in CORE_ORDER if p in seen] + [p for p in seen if p not in CORE_ORDER]


def workspaces_in(entries: Iterable[Mapping]) -> list[str]:
    seen = []
    for e in entries:
        if e["workspace"] not in seen:
            seen.append(e["workspace"])
    return seen


def _index(entries: Iterable[Mapping]) -> dict[tuple[str, str], Mapping]:
    return {(e["workspace"], e["planner"]): e for e in entries}


def success_cell(entry: Mapping | None) -> str:
    """'44.0 [30.9, 57.9]': success % and its 95% interval; '–' when not scored."""
    if entry is None or entry.get("success_rate") is None or not math.isfinite(entry["success_rate"]):
        return "–"
    lo, hi = entry["success_ci95"]
    return f"{100 * entry['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def table_i_markdown(entries: Sequence[Mapping]) -> str:
    """Table I for our workspaces: success % [95% interval] per workspace (rows) and planner."""
    planners = planners_in(entries)
    idx = _index(entries)
    head = "| workspace | " + " | ".join(f"{label(p)} (%)" for p in planners) + " | episodes |"
    rule = "|---|" + "---:|" * len(planners) + "---:|"
    rows = []
    for ws in workspaces_in(entries):
        n = sorted({idx[(ws, p)]["episodes"] for p in planners if (ws, p) in idx})
        rows.append(f"| {ws} | " + " | ".join(success_cell(idx.get((ws, p))) for p in planners)
                    + f" | {'/'.join(str(v) for v in n)} |")
    return "\n".join([head, rule, *rows])


def scores_markdown(entries: Sequence[Mapping]) -> str:
    """Every score: success, SPL, final geodesic distance, collisions, episodes, seed."""
    lines = ["| workspace | planner | success % [95% CI] | SPL | final distance (m) | collisions / episode | episodes | seed |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    idx = _index(entries)
    for ws in workspaces_in(entries):
        for p in planners_in(entries):
            e = idx.get((ws, p))
            if e is None:
                continue
            lines.append(f"| {ws} | {p} | {success_cell(e)} | {e['spl']:.3f} | {e['mean_final_distance_m']:.2f} | "
                         f"{e['collisions_per_episode']:.2f} | {e['episodes']} | {e['seed']} |")
    return "\n".join(lines)


def paper_beside_markdown(entries: Sequence[Mapping], paper: Mapping[str, Mapping[str, float]] = PAPER_TABLE_I) -> str:
    """The paper's Table I and ours side by side, row by row. The workspaces differ: the paper's are
    HM3D scenes in Habitat-Sim, ours are this project's built-in ones."""
    idx = _index(entries)
    ours = workspaces_in(entries)
    cols = [label(p) for p in PAPER_COLUMNS]
    lines = ["| paper workspace (HM3D) | " + " | ".join(f"{c} (%)" for c in cols) + " | our workspace | "
             + " | ".join(f"{c} (%)" for c in cols) + " |",
             "|---|" + "---:|" * len(cols) + "---|" + "---:|" * len(cols)]
    for i in range(max(len(paper), len(ours))):
        left = list(paper.items())[i] if i < len(paper) else None
        cells = [left[0] if left else ""] + [f"{left[1][p]:.2f}" if left else "" for p in PAPER_COLUMNS]
        ws = ours[i] if i < len(ours) else ""
        cells += [ws] + [success_cell(idx.get((ws, p))) if ws else "" for p in PAPER_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def trajectory_rows(view: MapView, planners: Sequence[str], trajectories: Mapping[str, Sequence[np.ndarray]],
                    starts: int) -> list[list[Panel | None]]:
    """Rows of panels: start i of every planner side by side (the same start: episode i of the
    seed). Success is read off the trajectory: its last pose within the goal radius."""
    rows = []
    for i in range(starts):
        row = []
        for p in planners:
            runs = trajectories.get(p) or []
            if i >= len(runs):
                row.append(None)
                continue
            t = np.asarray(runs[i], dtype=np.float64)
            reached = bool(len(t)) and math.dist(t[-1, :2], view.goal) <= view.goal_radius_m
            row.append(Panel(t, episode_title(f"{label(p)}, start {i}", len(t) - 1, reached)))
        if any(panel is not None for panel in row):
            rows.append(row)
    return rows


def _stamp(now: _dt.datetime) -> str:
    return now.strftime("%Y-%m-%d_%H-%M-%S")


def new_run_dir(runs_dir: str | Path, now: _dt.datetime | None = None) -> Path:
    """A fresh ``{runs_dir}/<timestamp>[-k]/``."""
    base = Path(runs_dir)
    base.mkdir(parents=True, exist_ok=True)
    name = _stamp(now or _dt.datetime.now())
    for k in range(1, 1000):
        out = base / (name if k == 1 else f"{name}-{k}")
        try:
            out.mkdir()
            return out
        except FileExistsError:
            continue
    raise FileExistsError(f"no free report folder for {name} under {base}")


def link_latest(run: Path) -> Path:
    """Point ``{runs_dir}/latest`` at ``run`` (a relative symlink, replaced atomically)."""
    latest = run.parent / "latest"
    tmp = run.parent / f".latest.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    os.symlink(run.name, tmp)
    os.replace(tmp, latest)
    return latest


def _write_text(path: Path, text: str) -> Path:
    return write_atomic(path, lambda f: f.write(text.encode()))


def write_report(runs_dir: str | Path, entries: Sequence[Mapping], *, maps: Mapping[str, MapView] | None = None,
                 trajectories: Mapping[tuple[str, str], Sequence[np.ndarray]] | None = None,
                 curves: Iterable[str | Path] = (), stages: Sequence[tuple[str, float, str]] = (),
                 about: Mapping | None = None, starts: int = 3, now: _dt.datetime | None = None) -> Path:
    """Write a report folder (see the module's docstring) and link it as ``latest``; return it.

    ``entries``: the ``eval --json`` objects; ``maps``: the workspaces' maps, for the pictures;
    ``trajectories``: ``{(workspace, planner): [float (T, 3) poses of episode 0, 1, ...]}``;
    ``curves``: paths of training-curve PNGs (``{data_dir}/runs/{run}/curve.png``; missing ones are
    listed as missing); ``stages``: ``(name, seconds, detail)``; ``about``: profile, seed, ... .
    """
    now = now or _dt.datetime.now()
    run = new_run_dir(runs_dir, now)
    entries = [dict(e) for e in entries]
    _write_text(run / "report.json", json.dumps(entries, indent=2) + "\n")
    robots = {}
    for e in entries:
        if e.get("robot", "paper") != "paper":
            robots.setdefault(e["robot"], []).append(e)
    entries = [e for e in entries if e.get("robot", "paper") == "paper"]
    maps, trajectories, about = maps or {}, trajectories or {}, dict(about or {})
    planners = planners_in(entries)

    pictures = []
    for ws, view in maps.items():
        drawn = [p for p in planners if trajectories.get((ws, p))]
        rows = trajectory_rows(view, drawn, {p: trajectories[(ws, p)] for p in drawn}, starts)
        if rows:
            name = f"trajectories_{ws}.png"
            draw_panels(run / name, view, rows, title=f"{ws}: the same starts for every planner (start red, path blue, "
                                                      "goal green)")
            pictures.append((ws, name))

    copied, missing = [], []
    for c in curves:
        c = Path(c)
        if c.is_file():
            dst = run / "curves" / f"{c.parent.name}.png"
            dst.parent.mkdir(exist_ok=True)
            shutil.copyfile(c, dst)
            copied.append(dst.relative_to(run))
        else:
            missing.append(c)

    md = [f"# LMD-PGN evaluation, {now.strftime('%Y-%m-%d %H:%M:%S')}", ""]
    if about:
        md += [", ".join(f"{k} {v}" for k, v in about.items()), ""]
    md += ["Test episodes: the simulator's seeded random starts, the same for every planner; 50 steps; success within "
           "0.25 m of the goal. Success % with its Wilson 95% interval; SPL after Anderson et al. 2018.", "",
           "## Table I (ours): goal achievement rate", "", table_i_markdown(entries), "",
           "## Every score", "", scores_markdown(entries), "",
           "## The paper's Table I beside ours", "",
           "Our workspaces, not HM3D: the paper's rows are three HM3D scenes in Habitat-Sim, ours are this project's "
           "built-in workspaces, paired by row only. Its numbers are achievement rates in %, without intervals.", "",
           paper_beside_markdown(entries), ""]
    if robots:
        md += ["## Other robots", "",
               "The same artefacts, nothing retrained, on the same seeded starts with another robot profile's body, motion "
               "and sensors (docs/design.md §13); the oracle plans for each body. A start the body does not fit is drawn "
               "again (counted).", ""]
        for robot, those in robots.items():
            redrawn = ", ".join(f"{ws} {next(e['starts_redrawn'] for e in those if e['workspace'] == ws)}"
                                for ws in workspaces_in(those))
            md += [f"### {robot}", "", table_i_markdown(those), "", f"Starts drawn again: {redrawn}.", ""]
    if pictures:
        md += ["## Trajectories (the paper's Fig. 2)", "",
               "The red dot is the start, the blue curve the path, the green circle the goal area; one row per start, "
               "one column per planner.", ""]
        md += [f"![{ws}]({name})" for ws, name in pictures] + [""]
    if copied or missing:
        md += ["## Training curves", ""]
        md += [f"![{p.stem}]({p.as_posix()})" for p in copied]
        md += [f"- missing: `{p}`" for p in missing] + [""]
    if stages:
        md += ["## Stages", "", "| stage | seconds | |", "|---|---:|---|"]
        md += [f"| {name} | {seconds:.1f} | {detail} |" for name, seconds, detail in stages] + [""]
    _write_text(run / "report.md", "\n".join(md))
    link_latest(run)
    return run
