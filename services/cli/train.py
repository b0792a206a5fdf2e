"""``lmdpgn train embedding|teacher|student|ppo``: the trainers, through the mesh."""

from __future__ import annotations

import argparse
import sys

from services.cli.common import (
    UsageError,
    add_data_dir,
    add_json,
    add_workspace,
    check_served,
    mesh_args,
    mesh_config,
    mesh_session,
    print_result,
)


def _train_embedding(a, workspace: str, data_dir: str) -> dict:
    from services.core.configs import config_from_args
    from services.embedding import jobs, train_fpv, train_lmd

    fpv = config_from_args(train_fpv.Config, a, "fpv-", workspace=workspace, data_dir=data_dir)
    lmd = config_from_args(train_lmd.Config, a, "lmd-", workspace=workspace, data_dir=data_dir)
    if bool(lmd.grid_long) != bool(lmd.grid_short):
        raise UsageError(f"--lmd-grid-long and --lmd-grid-short go together (got {lmd.grid_long} x {lmd.grid_short}); "
                         "leave both out for the cells --lmd-cell-max-m picks")
    with mesh_session(a) as session:
        check_served(session, mesh_config(a).prefix, workspace)
        return jobs.train_embedding(session, fpv, lmd, mesh_config(a).prefix, only=getattr(a, "only", None))


def run_train(a):
    if a.what == "embedding":
        r = _train_embedding(a, a.workspace, a.data_dir)
        parts = ([f"FPV top-1 {r['fpv_top1']:.3f} (cell level {r['fpv_cell_top1']:.3f})"] if "fpv_top1" in r else []) \
            + ([f"LMD top-1 {r['lmd_top1']:.3f}"] if "lmd_top1" in r else [])
        return print_result(a, r, f"{a.workspace}: {', '.join(parts)}, trained in {r['train_seconds']:.0f} s")
    if a.what == "teacher":
        from services.core.configs import config_from_args
        from services.mesh.retry import ServiceLost
        from services.teacher import jobs, train

        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir)
        with mesh_session(a) as session:
            check_served(session, mesh_config(a).prefix, a.workspace)
            try:
                r = jobs.train_teacher(session, config, mesh_config(a).prefix, resume=a.resume, show_progress=not a.json)
            except ServiceLost as exc:
                print(f"lmdpgn: {exc}; {_teacher_checkpoint_note(config, a.workspace)}", file=sys.stderr)
                return 1
        where = ", ".join(f"{k} {v:.0f} s" for k, v in r["time_s"].items())
        if r["interrupted"]:
            print(f"lmdpgn: stopped at episode {r['episodes']}; continue with `lmdpgn train teacher --workspace "
                  f"{a.workspace} --resume`", file=sys.stderr)
        code = print_result(a, r, f"{a.workspace}: {r['episodes']} episodes, {r['transitions']} transitions, {r['centres']} centres, "
                       f"epsilon {r['epsilon']:.2f}, {r['train_seconds']:.0f} s ({where}) -> {r['model']}")
        return 3 if r["interrupted"] else code
    if a.what == "student":
        from services.core.configs import config_from_args
        from services.student import jobs, train

        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir, name=a.name, raw=a.raw)
        with mesh_session(a) as session:
            r = jobs.train_student(session, config, mesh_config(a).prefix)
        return print_result(a, r, f"{a.workspace}: student {r['name']} on {r['samples']} {'raw' if r['raw'] else 'merged'} samples "
                       f"(of {r['raw_samples']} raw), held-out KL {r['val_kl']:.3f}, agrees with the teacher's best "
                       f"{100 * r['val_agreement']:.1f}%, {r['train_seconds']:.0f} s -> {r['model']}")
    if a.what == "ppo":
        return _train_ppo(a)
    raise SystemExit(f"unknown trainer {a.what}")


def _teacher_checkpoint_note(config, workspace: str) -> str:
    """What a stopped teacher training kept: its last checkpoint, and how to go on from it."""
    from services.teacher.nnql import NNQL, NNQLError

    try:
        _, meta = NNQL.load(config.checkpoint_path)
    except NNQLError:
        return "no checkpoint was written yet: run the same command again once the service is back"
    return (f"the checkpoint at episode {meta['episodes']} stays: continue with `lmdpgn train teacher --workspace "
            f"{workspace} --resume` once the service is back")


def _train_ppo(a):
    """``lmdpgn train ppo``: services/ppo/train.py, in this process (or on the mesh's sim and oracle)."""
    from services.core.configs import config_from_args
    from services.ppo import train

    try:
        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir, name=a.name or "",
                                  steps=a.steps, observation=a.observation)
    except ValueError as exc:
        raise UsageError(f"train ppo: {exc}") from None
    if config.backend == "mesh":
        with mesh_session(a) as session:
            r = train.train(config, session=session, prefix=mesh_config(a).prefix)
    else:
        from services.sim.workspaces import load_workspace

        try:
            load_workspace(config.workspace)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        r = train.train(config)
    return print_result(a, r, f"{a.workspace}: PPO {r['name']} from {r['observation']}, {r['env_steps']} steps, {r['episodes']} "
                   f"episodes, last rollout's success {100 * r['final_train_success']:.1f}%, {r['train_seconds']:.0f} s -> "
                   f"{r['model']} (score it: lmdpgn eval --planner ppo:{r['name']} --workspace {a.workspace})")


def _trainer_args(t: argparse.ArgumentParser) -> None:
    from services.core.configs import add_config_args
    from services.embedding import train_fpv, train_lmd

    add_config_args(t.add_argument_group("first-person classifier (train_fpv.Config)"), train_fpv.Config, "fpv-",
                    skip=("workspace", "data_dir"))
    add_config_args(t.add_argument_group("local map classifier (train_lmd.Config)"), train_lmd.Config, "lmd-",
                    skip=("workspace", "data_dir"))


def add(sub, full: bool) -> None:
    """``full``: with every trainer's config flags (they import torch; left out for other commands)."""
    from services.core.configs import add_config_args

    s = sub.add_parser("train", help="train models through the mesh")
    trainers = s.add_subparsers(dest="what", required=True)
    t = trainers.add_parser("embedding", help="both place classifiers of a workspace (FPV and LMD)")
    add_workspace(t, "the workspace to train on (served by `lmdpgn serve sim`)")
    add_data_dir(t, "data sets (npz) and models/{workspace}/{fpv,lmd}.pt (default data)")
    t.add_argument("--only", choices=("fpv", "lmd"), default=None,
                   help="train this classifier alone and keep the other's artefact (default: both)")
    add_json(t)
    if full:
        _trainer_args(t)
    mesh_args(t)

    t = trainers.add_parser("teacher", help="the NNQL teacher of a workspace, through the mesh (sim, embedding, oracle)")
    add_workspace(t, "the workspace to train on (its embedding model must exist)")
    add_data_dir(t, "models/{workspace}/teacher.npz, checkpoints/ and runs/ (default data)")
    t.add_argument("--resume", action="store_true", help="continue from the last checkpoint of this workspace")
    add_json(t)
    if full:
        from services.teacher import train as teacher_train

        add_config_args(t.add_argument_group("NNQL and training (services/teacher/train.py Config)"), teacher_train.Config,
                        skip=("workspace", "data_dir"))
    mesh_args(t)

    t = trainers.add_parser("student", help="a student MLP from the distillation data set (kd/{ws}/dataset)")
    add_workspace(t, "the workspace whose data set to learn")
    t.add_argument("--name", default="mlp", help="the student's name on the mesh (default mlp)")
    t.add_argument("--raw", action="store_true", help="train on every raw sample, without merging")
    add_data_dir(t, "models/{workspace}/student-{name}.pt and runs/ (default data)")
    add_json(t)
    if full:
        from services.student import train as student_train

        add_config_args(t.add_argument_group("student training (services/student/train.py Config)"), student_train.Config,
                        skip=("workspace", "data_dir", "name", "raw"))
    mesh_args(t)

    t = trainers.add_parser("ppo", help="a PPO baseline (Stable-Baselines3) on the Gymnasium environment")
    add_workspace(t, "the workspace to train on")
    t.add_argument("--steps", type=int, default=100_000, help="environment steps, rounded up to whole rollouts (default 100000)")
    t.add_argument("--observation", choices=["fpv", "local_map", "both"], default="fpv",
                   help="first-person images or local maps, with the safe mask (default fpv)")
    t.add_argument("--name", help="models/{workspace}/ppo-{name}.zip, scored as ppo:{name} (default: the observation)")
    add_data_dir(t, "models/{workspace}/ppo-{name}.zip and runs/ (default data)")
    add_json(t)
    if full:
        from services.ppo import train as ppo_train

        add_config_args(t.add_argument_group("PPO (services/ppo/train.py Config)"), ppo_train.Config,
                        skip=("workspace", "data_dir", "name", "steps", "observation"))
    mesh_args(t)
    s.set_defaults(fn=run_train)
