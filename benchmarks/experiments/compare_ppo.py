"""The comparison of issue 12, from one command: the NNQL teacher and its distilled student against the
PPO baseline from first-person images and from local maps, success against the simulator steps
spent in training, on the same test starts.

    python -m benchmarks.experiments.compare_ppo --workspaces apartment office house --budgets 1e4 1e5 1e6 \\
        --data-dir /tmp/ppo/data --models-dir data

1. PPO: for each workspace, observation (``fpv``, ``local_map``) and budget, ``services.ppo.train``
   with its default Config into ``--data-dir`` as ``ppo-{observation}-1e{k}`` (a model already there
   with the same settings is reused, with the wall time it recorded; ``--no-train`` scores only
   what is there and says what is missing).
2. A mesh of its own (benchmarks/harness.py ``mesh_processes``: router on a free loopback port, a
   prefix of its own, logs in ``{data-dir}/compare/run/``): simulator, oracle, embedding, teacher and student serving
   ``--models-dir`` read-only (the teacher, the student and their classifiers are the ones trained
   there; nothing is retrained or written there).
3. Every planner scored by the evaluator (``services.evaluate.episodes.evaluate``, what ``lmdpgn
   eval --in-process`` runs) on ``--episodes`` test starts of ``--seed`` (200 of seed 1, as the
   README), 50 steps: random, teacher, student:mlp, and every ppo:NAME.
4. A table (markdown, printed), ``compare.json`` and ``compare.csv`` and one figure
   ``compare.png`` (success with its 95% interval against training steps, log scale) in
   ``{data-dir}/compare/``; what it printed, the table as markdown, as a results page (``--out``,
   default docs/results/compare_ppo.md).

Simulator steps spent in training: the teacher's transitions (its metadata); the student's are the
teacher's plus the distillation's (one step per raw sample: the transfer module's rollouts); PPO's
are its environment steps. Besides these, the teacher and the student need their place
classifiers, trained on labelled renders (no episodes): their number and training time are
reported beside. Wall times are those recorded by each training on this machine (the teacher's and
student's by the runs that made them). The distillation's collection time is not recorded in its
data set: ``--measure-distill`` measures it by running the same collection again (the data set's
own settings, the served teacher) into a scratch folder, and adds it to the student's.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import time
from pathlib import Path

from benchmarks import harness, page

TITLE = "PPO against the NNQL teacher and its student, by simulator steps in training"
OBSERVATIONS = ("fpv", "local_map")
COMPARED = ("seed", "steps", "observation", "n_envs", "n_steps", "batch_size", "n_epochs", "learning_rate", "gamma",
            "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "success_bonus", "collision_penalty",
            "step_limit", "fpv_size", "local_map_size")
"""Config fields a reused PPO model must share with the one this command would train"""


def budget(text: str) -> int:
    value = float(text)
    if value < 1 or value != int(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of steps >= 1")
    return int(value)


def label(steps: int) -> str:
    k = math.log10(steps)
    return f"1e{int(k)}" if k == int(k) else str(steps)


def ppo_name(observation: str, steps: int) -> str:
    return f"{observation}-{label(steps)}"


def train_ppo(ws: str, observation: str, steps: int, data_dir: Path, no_train: bool) -> dict | None:
    """Train (or reuse) one PPO model; its metadata, or None when it is missing and --no-train."""
    from services.ppo.policy import PolicyError, read_meta
    from services.ppo.train import Config, train

    config = Config(workspace=ws, observation=observation, steps=steps, name=ppo_name(observation, steps),
                    data_dir=str(data_dir))
    try:
        meta = read_meta(data_dir, ws, config.name)
        want = dataclasses.asdict(config)
        if all(meta["config"].get(k) == want[k] for k in COMPARED):
            print(f"  reuse  {ws} ppo:{config.name}: {meta['env_steps']} steps, trained in {meta['train_seconds']:.0f} s",
                  flush=True)
            return meta
        print(f"  {ws} ppo:{config.name} exists with other settings: trained again", flush=True)
    except PolicyError:
        pass
    if no_train:
        print(f"  missing {ws} ppo:{config.name} (--no-train)", flush=True)
        return None
    print(f"  train  {ws} ppo:{config.name} ...", flush=True)
    r = train(config)
    print(f"         {r['env_steps']} steps, {r['episodes']} episodes, {r['train_seconds']:.0f} s", flush=True)
    return read_meta(data_dir, ws, config.name)


def lead_costs(models_dir: Path, ws: str) -> dict:
    """Steps and wall times recorded by the teacher, the distillation and the student in models_dir (read only)."""
    import numpy as np
    import torch

    from services.teacher.nnql import NNQL

    _, teacher = NNQL.load(models_dir / "models" / ws / "teacher.npz")
    student = torch.load(models_dir / "models" / ws / "student-mlp.pt", map_location="cpu", weights_only=False)["meta"]
    with np.load(models_dir / "kd" / ws / "samples.npz", allow_pickle=False) as z:
        kd = json.loads(str(z["header"]))["meta"]

    def classifier(kind: str) -> dict:
        m = torch.load(models_dir / "models" / ws / f"{kind}.pt", map_location="cpu", weights_only=False)["meta"]["metrics"]
        return {"renders": int(m["n_train"]), "seconds": float(m["train_seconds"])}

    fpv, lmd = classifier("fpv"), classifier("lmd")
    t_steps, t_s = int(teacher["transitions"]), float(teacher["train_seconds"])
    kd_steps = int(kd["teacher_queries"])
    s_s = float(student["metrics"]["train_seconds"])
    return {
        "teacher": {"steps": t_steps, "train_seconds": t_s, "classifier_renders": fpv["renders"],
                    "classifier_seconds": fpv["seconds"], "detail": f"{teacher['episodes']} episodes of <= 4 steps"},
        "student:mlp": {"steps": t_steps + kd_steps, "train_seconds": t_s + s_s,
                        "classifier_renders": fpv["renders"] + lmd["renders"], "classifier_seconds": fpv["seconds"] + lmd["seconds"],
                        "detail": f"teacher {t_steps} + distillation {kd_steps} ({kd['episodes']} rollouts); "
                                  f"student training {s_s:.0f} s (distillation's time not recorded)"},
    }


def measure_distill(cfg, workspaces: list[str], models_dir: Path, scratch: Path) -> dict[str, dict]:
    """Run each workspace's distillation again, with its data set's settings, into ``scratch``: seconds and samples."""
    from services.distill import collect, rollouts
    from services.distill.store import KdStore
    from services.mesh.config import open_session

    out = {}
    session = open_session(cfg)
    try:
        for ws in workspaces:
            kd = KdStore.open(models_dir, ws).meta
            if "config" not in kd:
                raise SystemExit(f"compare_ppo: no distillation data set of {ws} in {models_dir}/kd/ to run again")
            config = rollouts.Config(**{**kd["config"], "data_dir": str(scratch)})
            shutil.rmtree(scratch / "kd" / ws, ignore_errors=True)  # a store there would be resumed, not redone
            t = time.monotonic()
            r = collect.run_collection(session, config, cfg.prefix, show_progress=False)
            out[ws] = {"seconds": round(time.monotonic() - t, 1), "raw_samples": int(r["raw_samples"]),
                       "recorded_samples": int(kd["teacher_queries"])}
            print(f"  {ws:<10} distillation again: {r['raw_samples']} samples (the data set has {kd['teacher_queries']}) "
                  f"in {out[ws]['seconds']:.0f} s", flush=True)
    finally:
        session.close()
    return out


def score_all(cfg, workspaces: list[str], ppo: dict, data_dir: Path, episodes: int, seed: int) -> list[dict]:
    from services.evaluate.episodes import evaluate, make_planner
    from services.mesh.config import open_session

    rows = []
    session = open_session(cfg)
    try:
        for ws in workspaces:
            names = ["random", "teacher", "student:mlp"] + [f"ppo:{m['name']}" for m in ppo.get(ws, [])]
            for name in names:
                planner = make_planner(name, session, ws, cfg.prefix, seed=seed, data_dir=str(data_dir))
                t = time.monotonic()
                summary, _ = evaluate(session, ws, planner, episodes, seed, 50, cfg.prefix)
                lo, hi = summary["success_ci95"]
                print(f"  {ws:<10} {name:<20} success {100 * summary['success_rate']:5.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]  "
                      f"SPL {summary['spl']:.3f}  ({time.monotonic() - t:.1f} s)", flush=True)
                rows.append(summary)
    finally:
        session.close()
    return rows


def table(rows: list[dict]) -> str:
    out = ["| workspace | method | simulator steps in training | success [95% CI] | SPL | training wall time | notes |",
           "|---|---|---:|---|---:|---:|---|"]
    for r in rows:
        lo, hi = r["success_ci95"]
        steps = f"{r['steps']:,}" if r["steps"] else "0"
        wall = f"{r['train_seconds']:,.0f} s" if r["train_seconds"] is not None else "-"
        if r.get("cpu_seconds") is not None:
            wall += f" ({r['cpu_seconds']:,.0f} s CPU)"
        out.append(f"| {r['workspace']} | {r['method']} | {steps} | {100 * r['success_rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] "
                   f"| {r['spl']:.3f} | {wall} | {r['notes']} |")
    return "\n".join(out)


def figure(rows: list[dict], workspaces: list[str], path: Path, episodes: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.core.atomic import write_atomic

    fig, axes = plt.subplots(1, len(workspaces), figsize=(5 * len(workspaces), 4), dpi=110, squeeze=False)
    styles = {"PPO, first-person images": ("o-", "tab:blue"), "PPO, local maps": ("s-", "tab:orange"),
              "NNQL teacher": ("*", "tab:green"), "distilled student (MLP)": ("D", "tab:red")}
    for ax, ws in zip(axes[0], workspaces):
        mine = [r for r in rows if r["workspace"] == ws]
        for method, (marker, colour) in styles.items():
            pts = sorted((r["steps"], r["success_rate"], r["success_ci95"]) for r in mine if r["method"].startswith(method))
            if not pts:
                continue
            x = [p[0] for p in pts]
            y = [p[1] for p in pts]
            err = [[p[1] - p[2][0] for p in pts], [p[2][1] - p[1] for p in pts]]
            ax.errorbar(x, y, yerr=err, fmt=marker, color=colour, label=method, capsize=3, markersize=8 if "*" in marker else 5)
        rnd = next((r for r in mine if r["method"] == "random"), None)
        if rnd is not None:
            ax.axhline(rnd["success_rate"], color="grey", linestyle=":", label="random (no training)")
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("simulator steps in training")
        ax.set_ylabel(f"test success ({episodes} starts, 95% CI)")
        ax.set_title(ws)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    ap.add_argument("--workspaces", nargs="+", default=["apartment", "office", "house"])
    ap.add_argument("--budgets", nargs="+", type=budget, default=[10_000, 100_000, 1_000_000],
                    help="PPO budgets, environment steps (default 1e4 1e5 1e6)")
    ap.add_argument("--observations", nargs="+", choices=OBSERVATIONS, default=list(OBSERVATIONS))
    ap.add_argument("--data-dir", type=Path, default=Path("/tmp/ppo/data"), help="PPO models, runs and the comparison go here")
    ap.add_argument("--models-dir", type=Path, default=harness.ROOT / "data",
                    help="the trained teacher, student and classifiers (read only)")
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200, as the README)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the test starts (default 1, as the README)")
    ap.add_argument("--no-train", action="store_true", help="score only the PPO models already in --data-dir")
    ap.add_argument("--measure-distill", action="store_true",
                    help="time the distillation by running it again into a scratch folder (the student's wall time)")
    ap.add_argument("--skip", nargs="*", default=[], metavar="WS:OBS:STEPS",
                    help="budgets not to train or score (e.g. house:fpv:1e6), reported as not run")
    page.add_out_option(ap, "compare_ppo")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    data_dir, models_dir = a.data_dir.resolve(), a.models_dir.resolve()
    if data_dir == models_dir or models_dir in data_dir.parents:
        raise SystemExit("compare_ppo: --data-dir must lie outside --models-dir (the lead's artefacts stay untouched)")
    skip = set()
    for s in a.skip:
        ws, obs, steps = s.split(":")
        skip.add((ws, obs, budget(steps)))
    with page.results_page(a.out, TITLE, "benchmarks.experiments.compare_ppo") as shown:
        return run(a, data_dir, models_dir, skip, shown)


def run(a: argparse.Namespace, data_dir: Path, models_dir: Path, skip: set, shown: page.Page) -> int:
    t0 = time.monotonic()
    print(f"PPO models in {data_dir}; teacher and student from {models_dir} (read only)", flush=True)
    ppo: dict[str, list[dict]] = {}
    not_run = []
    for ws in a.workspaces:
        for steps in sorted(a.budgets):
            for obs in a.observations:
                if (ws, obs, steps) in skip:
                    not_run.append(f"{ws} ppo:{ppo_name(obs, steps)}")
                    continue
                meta = train_ppo(ws, obs, steps, data_dir, a.no_train)
                if meta is None:
                    not_run.append(f"{ws} ppo:{ppo_name(obs, steps)}")
                else:
                    ppo.setdefault(ws, []).append(meta)
    out_dir = data_dir / "compare"
    # the processes run in the run folder: the simulator's geodesic cache is relative, it goes there
    with harness.mesh_processes(a.workspaces, ("sim", "oracle", "embedding", "teacher", "student"), data_dir=str(models_dir),
                                prefix=f"cmp{os.getpid()}", timeout=180.0, run_dir=out_dir / "run") as mesh:
        cfg = mesh.config()
        distill = measure_distill(cfg, a.workspaces, models_dir, out_dir / "kd-scratch") if a.measure_distill else {}
        scores = score_all(cfg, a.workspaces, ppo, data_dir, a.episodes, a.seed)
    rows = []
    for ws in a.workspaces:
        costs = lead_costs(models_dir, ws)
        metas = {f"ppo:{m['name']}": m for m in ppo.get(ws, [])}
        for s in (s for s in scores if s["workspace"] == ws):
            p = s["planner"]
            if p == "random":
                row = {"method": "random", "steps": 0, "train_seconds": None, "notes": "uniform over safe actions"}
            elif p in costs:
                c = costs[p]
                wall, detail = c["train_seconds"], c["detail"]
                if p == "student:mlp" and ws in distill:
                    d = distill[ws]
                    wall += d["seconds"]
                    detail = detail.replace("(distillation's time not recorded)",
                                            f"+ distillation {d['seconds']:.0f} s (measured again: {d['raw_samples']} samples)")
                row = {"method": "NNQL teacher" if p == "teacher" else "distilled student (MLP)", "steps": c["steps"],
                       "train_seconds": wall,
                       "notes": f"{detail}; + classifier(s) on {c['classifier_renders']:,} labelled renders, "
                                f"{c['classifier_seconds']:,.0f} s"}
            else:
                m = metas[p]
                kind = "first-person images" if m["observation"] == "fpv" else "local maps"
                row = {"method": f"PPO, {kind}", "steps": m["env_steps"], "train_seconds": m["train_seconds"],
                       "cpu_seconds": m.get("cpu_seconds"), "notes": f"{p}, {m['episodes']:,} training episodes"}
            rows.append({"workspace": ws, "planner": p, **row, **{k: s[k] for k in ("success_rate", "success_ci95", "spl",
                                                                                    "episodes", "seed")}})
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "compare.json").write_text(json.dumps({"rows": rows, "not_run": not_run, "episodes": a.episodes,
                                                      "seed": a.seed, "distillation_again": distill}, indent=1))
    with open(out_dir / "compare.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["workspace", "method", "planner", "steps", "train_seconds", "cpu_seconds", "success_rate",
                                           "ci_low", "ci_high", "spl", "episodes", "seed", "notes"])
        w.writeheader()
        for r in rows:
            w.writerow({**{k: r[k] for k in w.fieldnames if k in r}, "ci_low": r["success_ci95"][0], "ci_high": r["success_ci95"][1]})
    figure(rows, a.workspaces, out_dir / "compare.png", a.episodes)
    print()
    shown.markdown(table(rows))
    if not_run:
        print(f"\nnot run: {', '.join(not_run)}")
    print(f"\n{out_dir}/compare.{{json,csv,png}}; {time.monotonic() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
