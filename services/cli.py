"""The ``lmdpgn`` command: run the router and services, inspect the mesh, train, evaluate."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys

from services.mesh.config import MeshConfig, MeshUnreachable
from services.mesh.table import DEFAULT_WORKSPACES, SERVICES


class UsageError(Exception):
    """A person's mistake at the command line: one sentence, exit code 2."""


def _floats(text: str, n: int, usage: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(usage) from None
    if len(values) != n:
        raise UsageError(usage)
    return values


def _planner(text: str) -> str:
    from protocol.keys import check_param

    if text in ("random", "oracle", "teacher"):
        return text
    if text.startswith(("student:", "ppo:")):
        try:
            check_param("name", text.split(":", 1)[1])
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: choose random, oracle, teacher, student:NAME or ppo:NAME")


def _mesh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mesh")
    g.add_argument("--connect", help="Zenoh endpoints to connect to, comma-separated (env LMDPGN_CONNECT; default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", help="Zenoh endpoints to listen on, comma-separated (env LMDPGN_LISTEN)")
    g.add_argument("--zenoh-config", help="a Zenoh JSON5 config file, e.g. deploy/zenoh/router.json5 (env LMDPGN_ZENOH_CONFIG)")
    g.add_argument("--prefix", help="key prefix (env LMDPGN_PREFIX; default lmdpgn)")
    g.add_argument("--secure", metavar="DIR", help="the secure profile (TLS, mutual certificates, passwords, access control) "
                   "with the credentials of `make certs` in DIR, 1 for deploy/certs/out (env LMDPGN_SECURE)")
    g.add_argument("--principal", help="secure profile: whose credentials a tool presents (env LMDPGN_PRINCIPAL; default "
                   "the command's own: a service its name, a trainer its service's, others operator)")


def _own_principal(a: argparse.Namespace) -> str | None:
    """The principal a command runs as by default: a service is its own, a job its service's."""
    from services.mesh import secure

    name = getattr(a, "name", None) or "mlp"
    if a.cmd == "serve":
        return secure.service_principal(a.service, name)
    if a.cmd == "train":
        return secure.student_principal(name) if a.what == "student" else {"embedding": "embedding", "teacher": "teacher"}.get(a.what)
    return {"router": secure.ROUTER, "distill": "distill"}.get(a.cmd)


def _cfg(a: argparse.Namespace) -> MeshConfig:
    cfg = MeshConfig.from_env(connect=a.connect, listen=a.listen, config_file=a.zenoh_config, prefix=a.prefix,
                              secure=a.secure, principal=a.principal)
    if a.cmd in ("serve", "router") or not cfg.principal:  # a service presents its own credentials, always
        cfg.principal = _own_principal(a)
    return cfg


@contextlib.contextmanager
def _session(a: argparse.Namespace):
    """A client session on the mesh for one command, closed however the command ends."""
    from services.mesh.config import open_session

    session = open_session(_cfg(a))
    try:
        yield session
    finally:
        session.close()


def _report(a: argparse.Namespace, result: dict, line: str) -> int:
    print(json.dumps(result) if a.json else line)
    return 0


def _cmd_router(a):
    from services.mesh import router

    return router.main(_cfg(a))


def _cmd_serve(a):
    from services.mesh.table import by_name

    return by_name(a.service).run(_cfg(a), a)


def _cmd_status(a):
    from services.mesh.runtime import health_of

    with _session(a) as session:
        rows = health_of(session, _cfg(a).prefix, timeout=a.timeout)
    if a.json:
        print(json.dumps([r.model_dump(mode="json") if hasattr(r, "model_dump") else {"service": r[0], "instance": r[1], "error": r[2]} for r in rows], indent=2))
        return 0
    if not rows:
        print("no service is live on the mesh")
        return 1
    print(f"{'service':<10} {'instance':<28} {'uptime_s':>9} {'requests':>9} {'errors':>7}  workspaces")
    for r in rows:
        if isinstance(r, tuple):
            print(f"{r[0]:<10} {r[1]:<28} {'-':>9} {'-':>9} {'-':>7}  NOT ANSWERING: {r[2]}")
        else:
            print(f"{r.service:<10} {r.instance:<28} {r.uptime_s:>9.1f} {r.requests:>9} {r.errors:>7}  {','.join(r.workspaces)}")
    return 0


def _cmd_schema(a):
    from protocol import export

    if a.check:
        problems = export.check()
        if problems:
            print("protocol files differ from the models (run `lmdpgn schema`):\n  " + "\n  ".join(problems), file=sys.stderr)
            return 1
        print(f"protocol/schema and protocol/vectors are current ({len(export.expected_files())} files)")
        return 0
    files = export.write()
    print(f"wrote {len(files)} files under protocol/")
    return 0


def _cmd_up(a):
    from services.mesh import processes

    started = processes.up(_cfg(a), a.workspace or DEFAULT_WORKSPACES, timeout=a.timeout)
    print(f"mesh up (started: {', '.join(started) or 'nothing new'}); logs in run/logs/")
    return _cmd_status(argparse.Namespace(**{**vars(a), "json": False, "timeout": 2.0}))


def _cmd_down(a):
    from services.mesh import processes

    stopped = processes.down()
    print(f"stopped: {', '.join(stopped) or 'nothing was running'}")
    return 0


def _cmd_sim(a):
    from services.sim.workspaces import list_workspaces, load_workspace

    if a.sim_cmd == "list":
        for name, kind in list_workspaces():
            print(f"{name}\t{kind}")
        return 0
    from services.sim import show

    ws = load_workspace(a.workspace)
    pose = [float(v) for v in a.pose.split(",")] if a.pose else show.default_pose(ws, a.seed)
    if len(pose) != 3:
        raise SystemExit("--pose takes x,y,psi (metres, metres, degrees)")
    show.write_png(a.out, show.show(ws, pose))
    print(f"wrote {a.out}")
    return 0


def _cmd_eval(a):
    """Score a planner through ``eval/{ws}/score`` when an evaluator is live, else in this process
    (the same episodes either way); ``--json`` prints the fields of ``episodes.JSON_FIELDS``."""
    from protocol import keys
    from protocol.evaluate import ScoreRequest
    from services.evaluate.episodes import JSON_FIELDS, PlannerFailed, evaluate, make_planner
    from services.mesh.runtime import alive, ask

    try:
        req = ScoreRequest(planner=a.planner, episodes=a.episodes, seed=a.seed, step_limit=a.step_limit, fpv_size=a.fpv_size)
    except ValueError as exc:
        raise UsageError(f"eval: {exc}") from None
    prefix = _cfg(a).prefix
    with _session(a) as session:
        if not a.in_process and alive(session, prefix, "evaluate", timeout=2.0):
            reply = ask(session, keys.EVAL_SCORE, req, timeout=a.timeout, prefix=prefix, workspace=a.workspace)
            s = {**reply.model_dump(mode="json", exclude={"trajectories"}), "step_limit": a.step_limit}
        else:
            from tqdm import tqdm

            try:
                planner = make_planner(a.planner, session, a.workspace, prefix, seed=a.seed, fpv_size=a.fpv_size,
                                       data_dir=a.data_dir)
            except ValueError as exc:  # a ppo:NAME whose model is not in --data-dir
                raise UsageError(str(exc)) from None
            with tqdm(total=a.step_limit, desc=f"{a.planner} on {a.workspace}", unit="step", disable=a.json or None, leave=False) as bar:
                try:
                    s, _records = evaluate(session, a.workspace, planner, a.episodes, a.seed, a.step_limit, prefix, progress=bar.update)
                except PlannerFailed as exc:
                    print(f"lmdpgn: {exc}", file=sys.stderr)
                    return 1
            s["picture"] = None
    s = {k: s[k] for k in JSON_FIELDS}
    lo, hi = s["success_ci95"]
    return _report(a, s, f"{s['workspace']:<14} {s['planner']:<8} success {100 * s['success_rate']:5.1f}% "
                   f"[{100 * lo:.1f}, {100 * hi:.1f}]  SPL {s['spl']:.3f}  final {s['mean_final_distance_m']:.2f} m  "
                   f"collisions/ep {s['collisions_per_episode']:.2f}  ({s['episodes']} episodes, seed {a.seed})"
                   + (f"\n  picture: {s['picture']}" if s["picture"] else ""))


def _train_embedding(a, workspace: str, data_dir: str) -> dict:
    from services.core.configs import config_from_args
    from services.embedding import jobs, train_fpv, train_lmd

    fpv = config_from_args(train_fpv.Config, a, "fpv-", workspace=workspace, data_dir=data_dir)
    lmd = config_from_args(train_lmd.Config, a, "lmd-", workspace=workspace, data_dir=data_dir)
    with _session(a) as session:
        return jobs.train_embedding(session, fpv, lmd, _cfg(a).prefix)


def _cmd_train(a):
    if a.what == "embedding":
        r = _train_embedding(a, a.workspace, a.data_dir)
        return _report(a, r, f"{a.workspace}: FPV top-1 {r['fpv_top1']:.3f} (cell level {r['fpv_cell_top1']:.3f}), "
                       f"LMD top-1 {r['lmd_top1']:.3f}, trained in {r['train_seconds']:.0f} s")
    if a.what == "teacher":
        from services.core.configs import config_from_args
        from services.teacher import jobs, train

        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir)
        with _session(a) as session:
            r = jobs.train_teacher(session, config, _cfg(a).prefix, resume=a.resume, show_progress=not a.json)
        where = ", ".join(f"{k} {v:.0f} s" for k, v in r["time_s"].items())
        if r["interrupted"]:
            print(f"lmdpgn: stopped at episode {r['episodes']}; continue with `lmdpgn train teacher --workspace "
                  f"{a.workspace} --resume`", file=sys.stderr)
        code = _report(a, r, f"{a.workspace}: {r['episodes']} episodes, {r['transitions']} transitions, {r['centres']} centres, "
                       f"epsilon {r['epsilon']:.2f}, {r['train_seconds']:.0f} s ({where}) -> {r['model']}")
        return 3 if r["interrupted"] else code
    if a.what == "student":
        from services.core.configs import config_from_args
        from services.student import jobs, train

        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir, name=a.name, raw=a.raw)
        with _session(a) as session:
            r = jobs.train_student(session, config, _cfg(a).prefix)
        return _report(a, r, f"{a.workspace}: student {r['name']} on {r['samples']} {'raw' if r['raw'] else 'merged'} samples "
                       f"(of {r['raw_samples']} raw), held-out KL {r['val_kl']:.3f}, agrees with the teacher's best "
                       f"{100 * r['val_agreement']:.1f}%, {r['train_seconds']:.0f} s -> {r['model']}")
    if a.what == "ppo":
        return _train_ppo(a)
    raise SystemExit(f"unknown trainer {a.what}")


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
        with _session(a) as session:
            r = train.train(config, session=session, prefix=_cfg(a).prefix)
    else:
        from services.sim.workspaces import load_workspace

        try:
            load_workspace(config.workspace)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        r = train.train(config)
    return _report(a, r, f"{a.workspace}: PPO {r['name']} from {r['observation']}, {r['env_steps']} steps, {r['episodes']} "
                   f"episodes, last rollout's success {100 * r['final_train_success']:.1f}%, {r['train_seconds']:.0f} s -> "
                   f"{r['model']} (score it: lmdpgn eval --planner ppo:{r['name']} --workspace {a.workspace})")


def _cmd_distill(a):
    from services.core.configs import config_from_args
    from services.distill import collect, rollouts

    config = config_from_args(rollouts.Config, a, "", workspace=a.workspace, data_dir=a.data_dir)
    with _session(a) as session:
        r = collect.run_collection(session, config, _cfg(a).prefix, show_progress=not a.json)
    if r["interrupted"]:
        print(f"lmdpgn: stopped after {r['episodes']} episodes; run the same command again to go on", file=sys.stderr)
    code = _report(a, {k: r[k] for k in ("workspace", "raw_samples", "merged_samples", "teacher_queries", "seconds", "episodes", "path")},
                   f"{a.workspace}: {r['raw_samples']} raw samples, {r['merged_samples']} merged, {r['teacher_queries']} teacher "
                   f"queries, {r['episodes']} episodes, {r['seconds']:.0f} s -> {r['path']}")
    return 3 if r["interrupted"] else code


def _cmd_ranks(a):
    from services.teacher import jobs

    pose = image = None
    if a.pose:
        pose = _floats(a.pose, 3, "--pose takes x,y,psi (metres, metres, degrees)")
    if a.image:
        import cv2

        buf = cv2.imread(a.image, cv2.IMREAD_COLOR)
        if buf is None:
            raise UsageError(f"--image {a.image}: not a readable image file")
        image = cv2.cvtColor(buf, cv2.COLOR_BGR2RGB)
    with _session(a) as session:
        r = jobs.ranks_at(session, a.workspace, _cfg(a).prefix, pose=pose, image=image, seed=a.seed)
    if a.json:
        print(json.dumps({k: r[k] for k in ("workspace", "pose", "actions")} | {"oracle_best": r["oracle_best"]}))
        return 0
    where = "pose x %.2f m, y %.2f m, psi %.1f deg" % tuple(r["pose"]) if r["pose"] else f"image {a.image}"
    print(f"teacher ranks on {a.workspace}, {where}" + ("" if r["safe_known"] else " (no pose: every action counted safe)"))
    print(f"{'action':>6} {'turn':>6} {'safe':>5} {'Q':>8} {'rank':>5} {'target':>7}")
    for row in r["actions"]:
        turn = "theta_o" if row["turn_deg"] is None else f"{row['turn_deg']:.0f}"
        mark = "  <- oracle's best" if r["oracle_best"] == row["action"] else ""
        print(f"{row['action']:>6} {turn:>6} {'yes' if row['safe'] else 'no':>5} {row['q']:>8.3f} {row['rank'] or '-':>5} "
              f"{row['target']:>7.3f}{mark}")
    return 0


def _cmd_embed(a):
    from services.embedding import jobs

    with _session(a) as session:
        r = jobs.invariance(session, a.workspace, a.places, a.noise, a.seed, _cfg(a).prefix)
    return _report(a, r, f"{a.workspace}: phi agrees across 12 headings at {100 * r['agree_rate']:.1f}% of {r['places']} places "
                   f"(noise {'on' if a.noise else 'off'}; mean |phi error| {r['mean_abs_phi_error_deg']:.1f} deg); the canonical "
                   f"axis stays within 15 deg over {100 * r['move_0_25_within_15']:.1f}% of 0.25 m moves "
                   f"(median {r['move_0_25_median_deg']:.1f} deg) and {100 * r['move_0_5_within_15']:.1f}% of 0.5 m moves")


def _cmd_demo(a):
    """The main job end to end on the embedded default: services/demo.py."""
    from services import demo

    return demo.main(_cfg(a), demo.options_from_args(a))


def _teacher_matches(workspace: str, data_dir: str = "data") -> bool:
    """A finished teacher exists and was trained on the FPV embedding that is on disk now."""
    from services.embedding.artefacts import ArtefactError, artefact_path, load_artefact
    from services.teacher.nnql import NNQL, NNQLError
    from services.teacher.train import teacher_path

    try:
        _, meta = NNQL.load(teacher_path(data_dir, workspace))
        fpv = load_artefact(artefact_path(f"{data_dir}/models", workspace, "fpv"), workspace, "fpv")
    except (NNQLError, ArtefactError):
        return False
    return bool(meta.get("finished")) and meta.get("embedding_model") == fpv.meta.get("run_name")


def _trainer_args(t: argparse.ArgumentParser) -> None:
    from services.core.configs import add_config_args
    from services.embedding import train_fpv, train_lmd

    add_config_args(t.add_argument_group("first-person classifier (train_fpv.Config)"), train_fpv.Config, "fpv-",
                    skip=("workspace", "data_dir"))
    add_config_args(t.add_argument_group("local map classifier (train_lmd.Config)"), train_lmd.Config, "lmd-",
                    skip=("workspace", "data_dir"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lmdpgn", description=__doc__, allow_abbrev=False)
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("router", allow_abbrev=False, help="run the embedded Zenoh router")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_router)

    s = sub.add_parser("serve", allow_abbrev=False, help="run one service")
    s.add_argument("service", choices=[r.name for r in SERVICES], help="; ".join(f"{r.name}: {r.doc}" for r in SERVICES))
    s.add_argument("--workspace", nargs="+", help=f"sim: workspaces to host, names or workspace YAML files (default {' '.join(DEFAULT_WORKSPACES)})")
    s.add_argument("--data-dir", default="data", help="embedding, teacher, distill, student: the folder whose models/ or kd/ they serve (default data)")
    s.add_argument("--name", default="mlp", help="student: its name on the mesh, student/{name}/{ws}/act (default mlp)")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_serve)

    s = sub.add_parser("status", allow_abbrev=False, help="list live services and their health")
    s.add_argument("--json", action="store_true")
    s.add_argument("--timeout", type=float, default=2.0)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_status)

    s = sub.add_parser("schema", allow_abbrev=False, help="write protocol/schema and protocol/vectors (or --check them)")
    s.add_argument("--check", action="store_true")
    s.set_defaults(fn=_cmd_schema)

    s = sub.add_parser("up", allow_abbrev=False, help="start the router and services in the background (run/)")
    s.add_argument("--workspace", nargs="+")
    s.add_argument("--timeout", type=float, default=30.0)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_up)

    s = sub.add_parser("sim", allow_abbrev=False, help="simulator tools")
    simsub = s.add_subparsers(dest="sim_cmd", required=True)
    simsub.add_parser("list", allow_abbrev=False, help="built-in and shipped workspaces: name TAB builtin|map")
    t = simsub.add_parser("show", allow_abbrev=False, help="a picture: map, first-person view and local map side by side")
    t.add_argument("--workspace", required=True)
    t.add_argument("--pose", help="x,y,psi in metres, metres, degrees (default: a random start)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True)
    s.set_defaults(fn=_cmd_sim)

    s = sub.add_parser("eval", allow_abbrev=False, help="score a planner through the mesh (50 steps, success within 0.25 m)")
    s.add_argument("--planner", type=_planner, required=True,
                   help="random: uniform over safe actions; oracle: the geodesic upper bound; teacher: NNQL from first-person "
                        "images; student:NAME: any student that answers student/NAME/{ws}/act, ours (mlp) or a foreign one; "
                        "ppo:NAME: a PPO baseline (lmdpgn train ppo), run in the evaluator's process")
    s.add_argument("--workspace", required=True)
    s.add_argument("--episodes", type=int, default=100)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--step-limit", type=int, default=50)
    s.add_argument("--fpv-size", type=int, default=64, help="teacher: side of its first-person images, pixels (224 in the paper profile)")
    s.add_argument("--in-process", action="store_true", help="score here even when an evaluator (alive/evaluate/*) is up")
    s.add_argument("--data-dir", default="data", help="ppo:NAME scored in process: the folder of models/{ws}/ppo-NAME.zip "
                   "(an evaluator on the mesh reads its own; default data)")
    s.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for the evaluator's answer (default 1800)")
    s.add_argument("--json", action="store_true", help="print one JSON object (fields: README, \"Scores for scripts\")")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_eval)

    s = sub.add_parser("train", allow_abbrev=False, help="train models through the mesh")
    trainers = s.add_subparsers(dest="what", required=True)
    t = trainers.add_parser("embedding", allow_abbrev=False, help="both place classifiers of a workspace (FPV and LMD)")
    t.add_argument("--workspace", required=True, help="the workspace to train on (served by `lmdpgn serve sim`)")
    t.add_argument("--data-dir", default="data", help="data sets (npz) and models/{workspace}/{fpv,lmd}.pt (default data)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    _trainer_args(t)
    _mesh_args(t)
    t = trainers.add_parser("teacher", allow_abbrev=False, help="the NNQL teacher of a workspace, through the mesh (sim, embedding, oracle)")
    t.add_argument("--workspace", required=True, help="the workspace to train on (its embedding model must exist)")
    t.add_argument("--data-dir", default="data", help="models/{workspace}/teacher.npz, checkpoints/ and runs/ (default data)")
    t.add_argument("--resume", action="store_true", help="continue from the last checkpoint of this workspace")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    from services.core.configs import add_config_args
    from services.teacher import train as teacher_train

    add_config_args(t.add_argument_group("NNQL and training (services/teacher/train.py Config)"), teacher_train.Config,
                    skip=("workspace", "data_dir"))
    _mesh_args(t)
    t = trainers.add_parser("student", allow_abbrev=False, help="a student MLP from the distillation data set (kd/{ws}/dataset)")
    t.add_argument("--workspace", required=True, help="the workspace whose data set to learn")
    t.add_argument("--name", default="mlp", help="the student's name on the mesh (default mlp)")
    t.add_argument("--raw", action="store_true", help="train on every raw sample, without merging")
    t.add_argument("--data-dir", default="data", help="models/{workspace}/student-{name}.pt and runs/ (default data)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    from services.student import train as student_train

    add_config_args(t.add_argument_group("student training (services/student/train.py Config)"), student_train.Config,
                    skip=("workspace", "data_dir", "name", "raw"))
    _mesh_args(t)
    t = trainers.add_parser("ppo", allow_abbrev=False, help="a PPO baseline (Stable-Baselines3) on the Gymnasium environment")
    t.add_argument("--workspace", required=True, help="the workspace to train on")
    t.add_argument("--steps", type=int, default=100_000, help="environment steps, rounded up to whole rollouts (default 100000)")
    t.add_argument("--observation", choices=["fpv", "local_map", "both"], default="fpv",
                   help="first-person images or local maps, with the safe mask (default fpv)")
    t.add_argument("--name", help="models/{workspace}/ppo-{name}.zip, scored as ppo:{name} (default: the observation)")
    t.add_argument("--data-dir", default="data", help="models/{workspace}/ppo-{name}.zip and runs/ (default data)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    from services.ppo import train as ppo_train

    add_config_args(t.add_argument_group("PPO (services/ppo/train.py Config)"), ppo_train.Config,
                    skip=("workspace", "data_dir", "name", "steps", "observation"))
    _mesh_args(t)
    s.set_defaults(fn=_cmd_train)

    s = sub.add_parser("distill", allow_abbrev=False, help="collect distillation samples: teacher ranks and local map descriptors")
    s.add_argument("--workspace", required=True, help="the workspace to collect in (sim, teacher and embedding on the mesh)")
    s.add_argument("--data-dir", default="data", help="kd/{workspace}/samples.npz goes here (default data)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    from services.distill import rollouts as distill_rollouts

    add_config_args(s.add_argument_group("collection (services/distill/rollouts.py Config)"), distill_rollouts.Config,
                    skip=("workspace", "data_dir"))
    _mesh_args(s)
    s.set_defaults(fn=_cmd_distill)

    s = sub.add_parser("ranks", allow_abbrev=False, help="the teacher's Q values, ranks and targets at one state, asked through the mesh")
    s.add_argument("--workspace", required=True, help="a workspace the teacher has a model for")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--pose", help="x,y,psi in metres, metres, degrees: the view rendered there by the simulator")
    g.add_argument("--image", help="a first-person PNG to rank (every action counted safe)")
    s.add_argument("--seed", type=int, default=0, help="without --pose or --image: seed of the random start (default 0)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_ranks)

    s = sub.add_parser("embed", allow_abbrev=False, help="embedding measurements")
    s.add_argument("what", choices=["invariance"])
    s.add_argument("--workspace", required=True)
    s.add_argument("--places", type=int, default=200)
    s.add_argument("--noise", action="store_true", help="with the simulator's SLAM noise on the local maps")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_embed)

    s = sub.add_parser("demo", allow_abbrev=False, help="the main job end to end on the embedded mesh: train, distil, "
                       "evaluate, report")
    from services import demo as demo_profiles

    demo_profiles.add_arguments(s)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_demo)

    s = sub.add_parser("down", allow_abbrev=False, help="stop what `up` started")
    s.set_defaults(fn=_cmd_down)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from services.mesh.runtime import NoReply, RemoteError

    try:
        return int(args.fn(args) or 0)
    except (MeshUnreachable, UsageError) as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2
    except RemoteError as exc:  # the service said no: a sentence, not a traceback
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1 if exc.code.value == "internal" else 2
    except NoReply as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
