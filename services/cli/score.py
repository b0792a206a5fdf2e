"""``lmdpgn eval``: score a planner through the evaluator, or in this process."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from protocol.limits import MAX_EPISODES, MAX_EVAL_EPISODE_STEPS, MAX_EVAL_STEP_LIMIT, MAX_FPV_SIZE, MAX_TRAJECTORIES, MIN_FPV_SIZE
from services.cli.common import (
    SEED,
    UsageError,
    add_data_dir,
    add_json,
    add_workspace,
    check_served,
    float_range,
    int_range,
    mesh_args,
    mesh_config,
    mesh_session,
    planner_name,
    print_result,
    robot_name,
)


def run_eval(a):
    """Score a planner through ``eval/{ws}/score`` when an evaluator is live, else in this process
    (the same episodes either way); ``--json`` prints the fields of ``episodes.JSON_FIELDS`` (and
    ``recording`` with ``--record``: the file written here, or null, exit status 1)."""
    from protocol import keys
    from protocol.evaluate import ScoreRequest
    from protocol.sim import InfoRequest
    from services.evaluate.episodes import JSON_FIELDS, PlannerFailed, evaluate, fit_robot, make_planner
    from services.mesh.runtime import alive, ask

    if a.episodes * a.step_limit > MAX_EVAL_EPISODE_STEPS:
        raise UsageError(f"--episodes x --step-limit = {a.episodes} x {a.step_limit} is over the {MAX_EVAL_EPISODE_STEPS} "
                         "episode-steps one evaluation may take; ask for fewer episodes or steps")
    record = a.record_episodes if a.record else 0
    try:
        req = ScoreRequest(planner=a.planner, episodes=a.episodes, seed=a.seed, step_limit=a.step_limit, fpv_size=a.fpv_size,
                           robot=a.robot, record=record)
    except ValueError as exc:
        raise UsageError(f"eval: {' '.join(str(exc).split())}") from None
    recording = None
    if record:
        from services.record.recorder import recording_name

        target = Path(a.record) / recording_name(a.workspace, a.planner, a.robot)
    prefix = mesh_config(a).prefix
    with mesh_session(a) as session:
        # the workspace is checked where this process drives the simulator: through the evaluator, the
        # evaluator says what is missing, and a principal that may only ask it (a student) may not ask sim/
        if not a.in_process and alive(session, prefix, "evaluate", timeout=2.0):
            from services.mesh.retry import retrying

            # a lost evaluator is asked again (the same request scores the same); what it answers, not_ready
            # included (a planner that stopped answering), is its verdict
            reply = retrying(lambda: ask(session, keys.EVAL_SCORE, req, timeout=a.timeout, prefix=prefix, workspace=a.workspace),
                             "the evaluate service", answers_are_final=True)
            s = {**reply.model_dump(mode="json", exclude={"trajectories"}), "step_limit": a.step_limit}
            if record:
                recording = _fetch_recording(reply.recording, target)
        else:
            from tqdm import tqdm

            check_served(session, prefix, a.workspace)
            try:
                planner = make_planner(a.planner, session, a.workspace, prefix, seed=a.seed, fpv_size=a.fpv_size,
                                       data_dir=a.data_dir, robot=a.robot)
                if a.robot != "paper":
                    fit_robot(planner, ask(session, keys.SIM_INFO, InfoRequest(include_grid=False), timeout=10.0, prefix=prefix,
                                           workspace=a.workspace), a.robot)
            except ValueError as exc:  # a ppo:NAME whose model is not in --data-dir, a robot the simulator lacks
                raise UsageError(str(exc)) from None
            recorder = None
            if record:
                from services.record.recorder import EpisodeRecorder

                info = ask(session, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=10.0, prefix=prefix, workspace=a.workspace)
                recorder = EpisodeRecorder(target, info, record)
            with tqdm(total=a.step_limit, desc=f"{a.planner} on {a.workspace}", unit="step", disable=a.json or None, leave=False) as bar:
                try:
                    s, _records = evaluate(session, a.workspace, planner, a.episodes, a.seed, a.step_limit, prefix,
                                           progress=bar.update, planner_backoff=None, robot=a.robot, recorder=recorder)
                except PlannerFailed as exc:
                    print(f"lmdpgn: {exc}", file=sys.stderr)
                    return 1
                finally:
                    if recorder is not None:
                        recorder.close()
            if recorder is not None:
                recording = str(target) if recorder.written else None
                if recorder.failed:
                    print(f"lmdpgn: could not record to {target}: {recorder.failed}", file=sys.stderr)
            s["picture"] = None
    s = {k: s[k] for k in JSON_FIELDS}
    if record:
        s["recording"] = recording
    lo, hi = s["success_ci95"]
    robot = "" if a.robot == "paper" else f" robot {a.robot}"
    code = print_result(a, s, f"{s['workspace']:<14} {s['planner']:<8}{robot} success {100 * s['success_rate']:5.1f}% "
                   f"[{100 * lo:.1f}, {100 * hi:.1f}]  SPL {s['spl']:.3f}  final {s['mean_final_distance_m']:.2f} m  "
                   f"collisions/ep {s['collisions_per_episode']:.2f}  ({s['episodes']} episodes, seed {a.seed})"
                   + (f"\n  picture: {s['picture']}" if s["picture"] else "")
                   + (f"\n  recording: {recording}" if recording else ""))
    return 1 if record and not recording else code  # the scores are printed either way; the file asked for is missing


def _fetch_recording(path: str | None, target: Path) -> str | None:
    """The evaluator's recording (a path on its host) copied to ``target``; None, said on stderr,
    when it wrote none or its file is not on this host."""
    if path is None:
        print("lmdpgn: the evaluator wrote no recording (its log says why)", file=sys.stderr)
        return None
    if not Path(path).is_file():
        print(f"lmdpgn: the evaluator recorded to {path} on its own host, which this host cannot read: fetch it from there, "
              "or score here with --in-process", file=sys.stderr)
        return None
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(path, target)
    return str(target)


def add(sub) -> None:
    s = sub.add_parser("eval", help="score a planner through the mesh (50 steps, success within 0.25 m)")
    s.add_argument("--planner", type=planner_name, required=True,
                   help="random: uniform over safe actions; oracle: the geodesic upper bound; teacher: NNQL from first-person "
                        "images; student:NAME: any student that answers student/NAME/{ws}/act, ours (mlp) or a foreign one; "
                        "ppo:NAME: a PPO baseline (lmdpgn train ppo), run in the evaluator's process")
    add_workspace(s, "a workspace a simulator on the mesh serves (`lmdpgn status`)")
    s.add_argument("--episodes", type=int_range(1, MAX_EPISODES), default=100,
                   help=f"test episodes, the simulator's seeded starts (default 100, 1..{MAX_EPISODES})")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the starts and of the random planner (default 0, 0..2^63-1)")
    s.add_argument("--step-limit", type=int_range(1, MAX_EVAL_STEP_LIMIT), default=50,
                   help=f"steps per episode (default 50, the paper's; 1..{MAX_EVAL_STEP_LIMIT}; episodes x steps at most "
                        f"{MAX_EVAL_EPISODE_STEPS})")
    s.add_argument("--fpv-size", type=int_range(MIN_FPV_SIZE, MAX_FPV_SIZE), default=64,
                   help=f"teacher: side of its first-person images, pixels (default 64, {MIN_FPV_SIZE}..{MAX_FPV_SIZE}; 224 in "
                        "the paper profile)")
    s.add_argument("--robot", type=robot_name, default="paper",
                   help="the robot profile that runs the episodes (`lmdpgn sim robots`; default paper): its body, motion and "
                        "sensors; the planner is not retrained, the oracle plans for its body")
    s.add_argument("--in-process", action="store_true", help="score here even when an evaluator (alive/evaluate/*) is up")
    s.add_argument("--record", metavar="DIR",
                   help="record the first episodes to DIR/<workspace>__<planner>[__<robot>].mcap for Foxglove (docs/foxglove/"
                        "README.md); recording changes no episode and no score. Through the evaluator when one is up, as the "
                        "scores are, so that a client the access list lets ask only the evaluator records too: it writes the "
                        "file in its data folder and it is copied here, which needs the evaluator on this host (else use "
                        "--in-process); without an evaluator, in this process")
    s.add_argument("--record-episodes", type=int_range(1, MAX_TRAJECTORIES), default=5, metavar="K",
                   help=f"with --record: how many of the first episodes (default 5, 1..{MAX_TRAJECTORIES})")
    add_data_dir(s, "ppo:NAME scored in process: the folder of models/{ws}/ppo-NAME.zip (an evaluator on the mesh reads "
                    "its own; default data)")
    s.add_argument("--timeout", type=float_range(1, 86400), default=1800.0,
                   help="seconds to wait for the evaluator's answer (default 1800, 1..86400)")
    add_json(s, "print one JSON object (fields: README, \"Scores for scripts\")")
    mesh_args(s)
    s.set_defaults(fn=run_eval)
