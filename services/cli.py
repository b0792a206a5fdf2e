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


class _Parser(argparse.ArgumentParser):
    """argparse with abbreviations off (``--episode`` is not ``--episodes``) and a mistake said in
    one line, naming ``--help``, instead of the usage block (exit code 2, as argparse)."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


def _int_range(lo: int, hi: int):
    """An argparse type: an integer in [lo, hi], else one sentence saying the range."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is outside {lo}..{hi}")
        return value

    parse.__name__ = "int"  # argparse names the type in its messages
    return parse


EVAL_MAX_EPISODES = 1024
"""--episodes at most: protocol ScoreRequest.episodes (one reset of the simulator)"""
EVAL_MAX_STEP_LIMIT = 1000
"""--step-limit at most: protocol ScoreRequest.step_limit"""
EVAL_MAX_EPISODE_STEPS = 1024 * 50
"""--episodes x --step-limit at most: the evaluator's cost limit (services/evaluate/service.py)"""
EMBED_MAX_PLACES = 5000
"""embed invariance --places at most: 12 renders each, and a render request carries at most 4096 poses"""


def _float_range(lo: float, hi: float):
    """An argparse type: a finite number in [lo, hi]."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text} is outside {lo:g}..{hi:g}")
        return value

    parse.__name__ = "float"
    return parse


_SEED = _int_range(0, 2**63 - 1)


def _floats(text: str, n: int, usage: str) -> tuple[float, ...]:
    """``n`` finite comma-separated numbers, else UsageError(``usage``)."""
    import math

    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(usage) from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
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
    g.add_argument("--give-up-after", type=_float_range(0, 3600), default=55.5, metavar="S",
                   help="seconds to wait in all for a service lost in the middle of a job, in a back-off of 0.5, 1, 2, "
                        "4, then 8 s, before giving up with exit code 1 (default 55.5, 0..3600)")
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


def _check_served(session, prefix: str | None, workspace: str) -> None:
    """Raise UsageError unless a simulator on the mesh serves ``workspace``, naming the workspaces
    that are served and what to start."""
    import difflib

    from protocol import keys
    from protocol.sim import InfoRequest
    from services.mesh.runtime import NoReply, RemoteError, ask
    from services.sim.workspaces import WorkspaceError, check_name, known_names

    try:
        ask(session, keys.SIM_INFO, InfoRequest(include_grid=False), timeout=10.0, prefix=prefix, workspace=workspace)
        return
    except ValueError as exc:  # not a name that can go into a key
        raise UsageError(f"--workspace: {exc}") from None
    except (NoReply, RemoteError) as exc:
        cause = exc
    from services.mesh.processes import hosted_workspaces

    served = sorted(hosted_workspaces(session, prefix))
    try:
        check_name(workspace)
        start = f"host it with `lmdpgn up --workspace {workspace}`"
    except WorkspaceError:
        close = difflib.get_close_matches(workspace, served + known_names(), n=1)
        start = ((f"did you mean {close[0]!r}? " if close else "") + "to host a workspace: `lmdpgn up --workspace NAME` "
                 f"(NAME one of {', '.join(known_names())}, or a workspace YAML file)")
    if workspace in served:  # served, yet its info did not answer
        raise UsageError(f"the simulator of {workspace!r} does not answer ({cause}); see `lmdpgn status`")
    now = f"served now: {', '.join(served)}" if served else "no simulator is on the mesh"
    raise UsageError(f"no simulator serves workspace {workspace!r} ({now}); {start}")


def _report(a: argparse.Namespace, result: dict, line: str) -> int:
    print(json.dumps(result) if a.json else line)
    return 0


def _name_process(service: str) -> None:
    """Name this process ``lmdpgn-{service}`` (``lmdpgn-embed`` for the embedding service: a
    process name has 15 characters), so that ``ps``, ``top`` and ``pgrep lmdpgn`` find the
    services, which run as ``python -m services.cli``; the command line stays visible after it."""
    try:
        import setproctitle
    except ImportError:  # an install without it: the services still run, under python's name
        return
    name = "lmdpgn-" + {"embedding": "embed"}.get(service, service)
    setproctitle.setproctitle(" ".join([name, *sys.argv[1:]]))
    setproctitle.setthreadtitle(name)  # the kernel's name of the process (comm), which pgrep matches


def _cmd_router(a):
    from services.mesh import router

    _name_process("router")
    return router.main(_cfg(a))


def _cmd_serve(a):
    from services.mesh.table import by_name

    _name_process(a.service)
    return by_name(a.service).run(_cfg(a), a)


def _cmd_status(a):
    """Every live instance and its health, and every process `lmdpgn up` started (``--run-dir``)
    that is not live; exit code 1 when one is missing or does not answer, or nothing is live."""
    from pathlib import Path

    from services.mesh import processes
    from services.mesh.runtime import health_of

    with _session(a) as session:
        rows = health_of(session, _cfg(a).prefix, timeout=a.timeout)
    missing = processes.missing(Path(a.run_dir), rows)
    silent = [r for r in rows if isinstance(r, tuple)]
    if a.json:
        print(json.dumps({"services": [r.model_dump(mode="json") if hasattr(r, "model_dump") else
                                       {"service": r[0], "instance": r[1], "error": r[2]} for r in rows],
                          "missing": [{"process": n, "reason": why} for n, why in missing]}, indent=2))
        return 1 if (missing or silent or not rows) else 0
    if not rows and not missing:
        print("no service is live on the mesh")
        return 1
    print(f"{'service':<10} {'instance':<28} {'uptime_s':>9} {'requests':>9} {'errors':>7}  workspaces")
    for r in rows:
        if isinstance(r, tuple):
            print(f"{r[0]:<10} {r[1]:<28} {'-':>9} {'-':>9} {'-':>7}  NOT ANSWERING: {r[2]}")
        else:
            print(f"{r.service:<10} {r.instance:<28} {r.uptime_s:>9.1f} {r.requests:>9} {r.errors:>7}  {','.join(r.workspaces)}")
    for name, why in missing:
        print(f"{name:<10} {'-':<28} {'-':>9} {'-':>9} {'-':>7}  MISSING: {why}")
    if missing or silent:
        what = [n for n, _ in missing] + [f"{r[0]} ({r[1]})" for r in silent]
        up = "lmdpgn up" + (f" --run-dir {a.run_dir}" if a.run_dir != "run" else "")
        print(f"lmdpgn: not every service is up: {', '.join(what)}; see `{up}` (starts what is missing) and "
              f"{a.run_dir}/logs/", file=sys.stderr)
        return 1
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
    from pathlib import Path

    from services.mesh import processes
    from services.sim.workspaces import check_name

    for w in a.workspace or []:
        check_name(w)  # a misspelt name is said now, not by a simulator that exits during start
    services = processes.default_services(a.workspace or DEFAULT_WORKSPACES, a.data_dir, sim_replicas=a.sim_replicas)
    try:
        started = processes.up(_cfg(a), a.workspace or DEFAULT_WORKSPACES, timeout=a.timeout, run_dir=Path(a.run_dir),
                               services=services)
    except processes.Conflict as exc:
        raise UsageError(str(exc)) from None
    print(f"mesh up (started: {', '.join(started)})" if started else
          "mesh up: everything asked for was running already, and every workspace asked for is hosted")
    print(f"logs in {a.run_dir}/logs/")
    return _cmd_status(argparse.Namespace(**{**vars(a), "json": False, "timeout": 2.0}))


def _cmd_down(a):
    from pathlib import Path

    from services.mesh import processes

    stopped = processes.down(Path(a.run_dir))
    print(f"stopped: {', '.join(stopped) or f'nothing was running from {a.run_dir}/'}")
    return 0


def _cmd_sim(a):
    from services.sim.workspaces import list_workspaces, load_workspace

    if a.sim_cmd == "list":
        for name, kind in list_workspaces():
            print(f"{name}\t{kind}")
        return 0
    from services.sim import show

    _check_out(a.out)
    ws = load_workspace(a.workspace)
    if a.pose:
        pose = _floats(a.pose, 3, "--pose takes x,y,psi (metres, metres, degrees), e.g. --pose 1.5,2.0,90")
        problem = show.pose_problem(ws, pose)
        if problem:
            raise UsageError(f"--pose {a.pose}: {problem}")
    else:
        pose = show.default_pose(ws, a.seed)
    show.write_png(a.out, show.show(ws, pose))
    print(f"wrote {a.out}")
    return 0


def _check_out(path: str, suffixes: tuple[str, ...] = (".png",)) -> None:
    """Refuse an output file whose folder does not exist, or of another kind than ``suffixes``."""
    from pathlib import Path

    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise UsageError(f"--out {path}: the file must end in {' or '.join(suffixes)}")
    if not out.parent.is_dir():
        raise UsageError(f"--out {path}: the folder {out.parent} does not exist (create it first)")
    if out.is_dir():
        raise UsageError(f"--out {path} is a folder; give a file name")


def _cmd_eval(a):
    """Score a planner through ``eval/{ws}/score`` when an evaluator is live, else in this process
    (the same episodes either way); ``--json`` prints the fields of ``episodes.JSON_FIELDS``."""
    from protocol import keys
    from protocol.evaluate import ScoreRequest
    from services.evaluate.episodes import JSON_FIELDS, PlannerFailed, evaluate, make_planner
    from services.mesh.runtime import alive, ask

    if a.episodes * a.step_limit > EVAL_MAX_EPISODE_STEPS:
        raise UsageError(f"--episodes x --step-limit = {a.episodes} x {a.step_limit} is over the {EVAL_MAX_EPISODE_STEPS} "
                         "episode-steps one evaluation may take; ask for fewer episodes or steps")
    try:
        req = ScoreRequest(planner=a.planner, episodes=a.episodes, seed=a.seed, step_limit=a.step_limit, fpv_size=a.fpv_size)
    except ValueError as exc:
        raise UsageError(f"eval: {' '.join(str(exc).split())}") from None
    prefix = _cfg(a).prefix
    with _session(a) as session:
        # the workspace is checked where this process drives the simulator: through the evaluator, the
        # evaluator says what is missing, and a principal that may only ask it (a student) may not ask sim/
        if not a.in_process and alive(session, prefix, "evaluate", timeout=2.0):
            from services.mesh.retry import retrying

            # a lost evaluator is asked again (the same request scores the same); what it answers, not_ready
            # included (a planner that stopped answering), is its verdict
            reply = retrying(lambda: ask(session, keys.EVAL_SCORE, req, timeout=a.timeout, prefix=prefix, workspace=a.workspace),
                             "the evaluate service", answers_are_final=True)
            s = {**reply.model_dump(mode="json", exclude={"trajectories"}), "step_limit": a.step_limit}
        else:
            from tqdm import tqdm

            _check_served(session, prefix, a.workspace)
            try:
                planner = make_planner(a.planner, session, a.workspace, prefix, seed=a.seed, fpv_size=a.fpv_size,
                                       data_dir=a.data_dir)
            except ValueError as exc:  # a ppo:NAME whose model is not in --data-dir
                raise UsageError(str(exc)) from None
            with tqdm(total=a.step_limit, desc=f"{a.planner} on {a.workspace}", unit="step", disable=a.json or None, leave=False) as bar:
                try:
                    s, _records = evaluate(session, a.workspace, planner, a.episodes, a.seed, a.step_limit, prefix,
                                           progress=bar.update, planner_backoff=None)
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
        _check_served(session, _cfg(a).prefix, workspace)
        return jobs.train_embedding(session, fpv, lmd, _cfg(a).prefix, only=getattr(a, "only", None))


def _cmd_train(a):
    if a.what == "embedding":
        r = _train_embedding(a, a.workspace, a.data_dir)
        parts = ([f"FPV top-1 {r['fpv_top1']:.3f} (cell level {r['fpv_cell_top1']:.3f})"] if "fpv_top1" in r else []) \
            + ([f"LMD top-1 {r['lmd_top1']:.3f}"] if "lmd_top1" in r else [])
        return _report(a, r, f"{a.workspace}: {', '.join(parts)}, trained in {r['train_seconds']:.0f} s")
    if a.what == "teacher":
        from services.core.configs import config_from_args
        from services.mesh.retry import ServiceLost
        from services.teacher import jobs, train

        config = config_from_args(train.Config, a, "", workspace=a.workspace, data_dir=a.data_dir)
        with _session(a) as session:
            _check_served(session, _cfg(a).prefix, a.workspace)
            try:
                r = jobs.train_teacher(session, config, _cfg(a).prefix, resume=a.resume, show_progress=not a.json)
            except ServiceLost as exc:
                print(f"lmdpgn: {exc}; {_teacher_checkpoint_note(config, a.workspace)}", file=sys.stderr)
                return 1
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
    from services.mesh.retry import ServiceLost
    from services.mesh.runtime import alive

    try:
        student = rollouts.behaviour_student(config.behaviour)
    except ValueError as exc:
        raise UsageError(f"--{exc}") from None
    with _session(a) as session:
        _check_served(session, _cfg(a).prefix, a.workspace)
        if student is not None and ("student", student) not in alive(session, _cfg(a).prefix, "student", timeout=2.0):
            raise UsageError(f"--behaviour: no student {student!r} is served; start it with `lmdpgn serve student --name "
                             f"{student}` (or `make up` for mlp)")
        try:
            r = collect.run_collection(session, config, _cfg(a).prefix, show_progress=not a.json)
        except ServiceLost as exc:
            from services.distill.store import KdStore

            kept = KdStore.open(config.data_dir, config.workspace)
            print(f"lmdpgn: {exc}; the {int(kept.meta.get('rounds', 0))} finished rounds ({len(kept)} samples) stay in "
                  f"{config.path}: run the same command again to go on", file=sys.stderr)
            return 1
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
        if image is None:  # the state comes from the simulator
            _check_served(session, _cfg(a).prefix, a.workspace)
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
        _check_served(session, _cfg(a).prefix, a.workspace)
        r = jobs.invariance(session, a.workspace, a.places, a.noise, a.seed, _cfg(a).prefix)
    def line(name: str, m: dict) -> str:
        return (f"{name}: phi agrees across 12 headings at {100 * m['agree_rate']:.1f}% of {m['places']} places "
                f"(mean |phi error| {m['mean_abs_phi_error_deg']:.1f} deg); the canonical axis stays within 15 deg over "
                f"{100 * m['move_0_25_within_15']:.1f}% of 0.25 m moves (median {m['move_0_25_median_deg']:.1f} deg) "
                f"and {100 * m['move_0_5_within_15']:.1f}% of 0.5 m moves")

    return _report(a, r, f"{a.workspace}, noise {'on' if a.noise else 'off'}\n  " + line(f"served LMD ({r['model']})", r)
                   + "\n  " + line("baseline, the paper's entropy", r["baseline"]))


def _cmd_demo(a):
    """The main job end to end on the embedded default: services/demo.py."""
    from services import demo

    return demo.main(_cfg(a), demo.options_from_args(a))


def _trainer_args(t: argparse.ArgumentParser) -> None:
    from services.core.configs import add_config_args
    from services.embedding import train_fpv, train_lmd

    add_config_args(t.add_argument_group("first-person classifier (train_fpv.Config)"), train_fpv.Config, "fpv-",
                    skip=("workspace", "data_dir"))
    add_config_args(t.add_argument_group("local map classifier (train_lmd.Config)"), train_lmd.Config, "lmd-",
                    skip=("workspace", "data_dir"))


def _file_problem(exc: Exception) -> bool:
    """Is ``exc`` the error of a file a person gave (workspace YAML, map image, trained artefact,
    data set)? Their modules are imported only once something was raised."""
    if not type(exc).__module__.startswith("services."):
        return False
    from services.distill.store import StoreError
    from services.embedding.artefacts import ArtefactError
    from services.sim.maps import MapError
    from services.sim.workspaces import WorkspaceError
    from services.teacher.nnql import NNQLError

    return isinstance(exc, (WorkspaceError, MapError, ArtefactError, NNQLError, StoreError))


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``lmdpgn`` parser. With ``command`` (the one about to run) the trainers' options of the
    other commands are left out: their Configs import torch, 2-3 s of every `lmdpgn status` here."""
    def full(name: str) -> bool:
        return command is None or command == name

    p = _Parser(prog="lmdpgn", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages too")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("router", allow_abbrev=False, help="run the embedded Zenoh router")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_router)

    s = sub.add_parser("serve", allow_abbrev=False, help="run one service")
    s.add_argument("service", choices=[r.name for r in SERVICES], help="; ".join(f"{r.name}: {r.doc}" for r in SERVICES))
    s.add_argument("--workspace", nargs="+", help=f"sim: workspaces to host, names or workspace YAML files (default {' '.join(DEFAULT_WORKSPACES)})")
    s.add_argument("--data-dir", default="data", help="embedding, teacher, distill, student: the folder whose models/ or kd/ they serve (default data)")
    s.add_argument("--name", default="mlp", help="student: its name on the mesh, student/{name}/{ws}/act (default mlp)")
    s.add_argument("--temperature", type=_float_range(0, 100), default=None,
                   help="student: how it acts when a request names no temperature: draws with probability proportional "
                        "to p^(1/T) over the safe actions, argmax at 0 (the paper's rule, docs/design.md §7) (default 0.2, 0..100)")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_serve)

    s = sub.add_parser("status", allow_abbrev=False, help="list live services and their health; exit code 1 when a "
                       "service `up` started is missing or does not answer")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--timeout", type=_float_range(0.1, 60), default=2.0, help="seconds to wait for each answer (default 2, 0.1..60)")
    s.add_argument("--run-dir", default="run", help="where `lmdpgn up` keeps its pid files, to know what it started (default run)")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_status)

    s = sub.add_parser("schema", allow_abbrev=False, help="write protocol/schema and protocol/vectors (or --check them)")
    s.add_argument("--check", action="store_true", help="only check that they match the models (exit code 1 if not)")
    s.set_defaults(fn=_cmd_schema)

    s = sub.add_parser("up", allow_abbrev=False, help="start the router and services in the background (run/)")
    s.add_argument("--workspace", nargs="+", help="workspaces for the simulator to host, names or workspace YAML files (default "
                   f"{' '.join(DEFAULT_WORKSPACES)}); on a running mesh a simulator is started for those not yet hosted")
    s.add_argument("--timeout", type=_float_range(1, 600), default=30.0,
                   help="seconds to wait for every service to be live (default 30, 1..600)")
    s.add_argument("--sim-replicas", type=_int_range(1, 8), default=1, metavar="N",
                   help="simulator processes serving the same workspaces (default 1, 1..8); clients spread episodes over them")
    s.add_argument("--data-dir", default="data", help="the folder whose models/ and kd/ the services serve (default data)")
    s.add_argument("--run-dir", default="run", help="pid files and logs/ of this mesh (default run); a second mesh from "
                   "one checkout takes its own, and its own port (--connect tcp/127.0.0.1:PORT)")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_up)

    s = sub.add_parser("sim", allow_abbrev=False, help="simulator tools")
    simsub = s.add_subparsers(dest="sim_cmd", required=True)
    simsub.add_parser("list", allow_abbrev=False, help="built-in and shipped workspaces: name TAB builtin|map")
    t = simsub.add_parser("show", allow_abbrev=False, help="a picture: map, first-person view and local map side by side")
    t.add_argument("--workspace", required=True, help="a workspace name (`lmdpgn sim list`) or a workspace YAML file")
    t.add_argument("--pose", help="x,y,psi in metres, metres, degrees, world frame; the robot must fit there "
                   "(default: a random start)")
    t.add_argument("--seed", type=_SEED, default=0, help="seed of the random start without --pose (default 0, 0..2^63-1)")
    t.add_argument("--out", required=True, help="the PNG file to write (its folder must exist)")
    s.set_defaults(fn=_cmd_sim)

    s = sub.add_parser("eval", allow_abbrev=False, help="score a planner through the mesh (50 steps, success within 0.25 m)")
    s.add_argument("--planner", type=_planner, required=True,
                   help="random: uniform over safe actions; oracle: the geodesic upper bound; teacher: NNQL from first-person "
                        "images; student:NAME: any student that answers student/NAME/{ws}/act, ours (mlp) or a foreign one; "
                        "ppo:NAME: a PPO baseline (lmdpgn train ppo), run in the evaluator's process")
    s.add_argument("--workspace", required=True, help="a workspace a simulator on the mesh serves (`lmdpgn status`)")
    s.add_argument("--episodes", type=_int_range(1, EVAL_MAX_EPISODES), default=100,
                   help=f"test episodes, the simulator's seeded starts (default 100, 1..{EVAL_MAX_EPISODES})")
    s.add_argument("--seed", type=_SEED, default=0, help="seed of the starts and of the random planner (default 0, 0..2^63-1)")
    s.add_argument("--step-limit", type=_int_range(1, EVAL_MAX_STEP_LIMIT), default=50,
                   help=f"steps per episode (default 50, the paper's; 1..{EVAL_MAX_STEP_LIMIT}; episodes x steps at most "
                        f"{EVAL_MAX_EPISODE_STEPS})")
    s.add_argument("--fpv-size", type=_int_range(16, 224), default=64,
                   help="teacher: side of its first-person images, pixels (default 64, 16..224; 224 in the paper profile)")
    s.add_argument("--in-process", action="store_true", help="score here even when an evaluator (alive/evaluate/*) is up")
    s.add_argument("--data-dir", default="data", help="ppo:NAME scored in process: the folder of models/{ws}/ppo-NAME.zip "
                   "(an evaluator on the mesh reads its own; default data)")
    s.add_argument("--timeout", type=_float_range(1, 86400), default=1800.0,
                   help="seconds to wait for the evaluator's answer (default 1800, 1..86400)")
    s.add_argument("--json", action="store_true", help="print one JSON object (fields: README, \"Scores for scripts\")")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_eval)

    s = sub.add_parser("train", allow_abbrev=False, help="train models through the mesh")
    trainers = s.add_subparsers(dest="what", required=True)
    t = trainers.add_parser("embedding", allow_abbrev=False, help="both place classifiers of a workspace (FPV and LMD)")
    t.add_argument("--workspace", required=True, help="the workspace to train on (served by `lmdpgn serve sim`)")
    t.add_argument("--data-dir", default="data", help="data sets (npz) and models/{workspace}/{fpv,lmd}.pt (default data)")
    t.add_argument("--only", choices=("fpv", "lmd"), default=None,
                   help="train this classifier alone and keep the other's artefact (default: both)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    if full("train"):
        _trainer_args(t)
    _mesh_args(t)
    t = trainers.add_parser("teacher", allow_abbrev=False, help="the NNQL teacher of a workspace, through the mesh (sim, embedding, oracle)")
    t.add_argument("--workspace", required=True, help="the workspace to train on (its embedding model must exist)")
    t.add_argument("--data-dir", default="data", help="models/{workspace}/teacher.npz, checkpoints/ and runs/ (default data)")
    t.add_argument("--resume", action="store_true", help="continue from the last checkpoint of this workspace")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    from services.core.configs import add_config_args

    if full("train"):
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
    if full("train"):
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
    if full("train"):
        from services.ppo import train as ppo_train

        add_config_args(t.add_argument_group("PPO (services/ppo/train.py Config)"), ppo_train.Config,
                        skip=("workspace", "data_dir", "name", "steps", "observation"))
    _mesh_args(t)
    s.set_defaults(fn=_cmd_train)

    s = sub.add_parser("distill", allow_abbrev=False, help="collect distillation samples: teacher ranks and local map descriptors")
    s.add_argument("--workspace", required=True, help="the workspace to collect in (sim, teacher and embedding on the mesh)")
    s.add_argument("--data-dir", default="data", help="kd/{workspace}/samples.npz goes here (default data)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    if full("distill"):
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
    s.add_argument("--seed", type=_SEED, default=0, help="without --pose or --image: seed of the random start (default 0, 0..2^63-1)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_ranks)

    s = sub.add_parser("embed", allow_abbrev=False, help="embedding measurements")
    s.add_argument("what", choices=["invariance"], help="invariance: phi over 12 headings and under small moves, of the "
                   "served LMD (embed/{ws}/lmd) beside the paper's entropy criterion")
    s.add_argument("--workspace", required=True, help="a workspace a simulator and the embedding service serve")
    s.add_argument("--places", type=_int_range(1, EMBED_MAX_PLACES), default=200,
                   help=f"random places to measure at (default 200, 1..{EMBED_MAX_PLACES})")
    s.add_argument("--noise", action="store_true", help="with the simulator's SLAM noise on the local maps")
    s.add_argument("--seed", type=_SEED, default=0, help="seed of the places (default 0, 0..2^63-1)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_embed)

    s = sub.add_parser("demo", allow_abbrev=False, help="the main job end to end on the embedded mesh: train, distil, "
                       "evaluate, report")
    if full("demo"):
        from services import demo as demo_profiles

        demo_profiles.add_arguments(s)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_demo)

    s = sub.add_parser("down", allow_abbrev=False, help="stop what `up` started")
    s.add_argument("--run-dir", default="run", help="the mesh to stop: the pid files `lmdpgn up --run-dir` wrote (default run)")
    s.set_defaults(fn=_cmd_down)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(next((w for w in argv if not w.startswith("-")), None)).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from services.mesh.retry import ServiceLost, set_patience
    from services.mesh.runtime import NoReply, RemoteError

    if getattr(args, "give_up_after", None) is not None:
        set_patience(args.give_up_after)
    try:
        return int(args.fn(args) or 0)
    except (MeshUnreachable, UsageError) as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2
    except ServiceLost as exc:  # waited for a lost service through the whole back-off
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1
    except RemoteError as exc:  # the service said no: a sentence, not a traceback
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1 if exc.code.value == "internal" else 2
    except NoReply as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        if not _file_problem(exc):
            raise  # a bug of ours: the traceback is what to report
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
