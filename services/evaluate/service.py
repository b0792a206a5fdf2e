"""The evaluator on the mesh: ``eval/{ws}/score`` scores any planner that answers on the mesh.

A request names the planner (``random``, ``oracle``, ``teacher`` or ``student:NAME``, a foreign
student included) and the test episodes: the simulator's seeded starts, the same for every
planner, ``step_limit`` steps (50), success within 0.25 m of the goal. The reply is the row of
Table I (the fields of ``lmdpgn eval --json``), the path of a picture of the first episodes'
trajectories (``{data_dir}/eval/{ws}/{planner}__seed{s}__n{episodes}__steps{limit}.png``) and,
when asked, their poses and the path of an MCAP recording of the first ``record`` episodes
beside the picture (``.mcap``; services/record, docs/foxglove/README.md). ``ppo:NAME``, a PPO
model of the data folder (services/ppo), is run in this process.

- The cost is checked before any work: at most ``MAX_EPISODES`` episodes (one reset of the
  simulator) and ``MAX_EPISODE_STEPS`` episodes x steps; the seed is at most ``MAX_SEED``, the
  simulator's bound (the schema says it: ``bad_request`` on ``seed``).
- A workspace no simulator hosts is ``not_found`` while some simulator is live (liveliness
  ``alive/sim/*``), and ``not_ready`` when none is: then the evaluator cannot tell.
- A planner on the mesh that misbehaves is ``bad_planner``, in one sentence naming the planner,
  its key, the step and what was wrong: no answer within the per-call deadline (the request's
  ``planner_timeout_s``, at most this evaluator's, ``PLANNER_CALL_TIMEOUT_S`` by default), a
  reply that does not decode, or other than one action in 0..12 per episode. One that nothing
  serves, or that answers an ErrorReply, is ``not_ready``. Either way the score ends at once: it
  never hangs on the planner longer than one deadline. Replies after the first to one query are
  ignored and counted (``ScoreReply.ignored_replies``, and a warning in the log).
- Scoring runs in the endpoint's own worker thread (services/mesh/runtime.py), so that the
  service's ``health`` answers while a scoring runs. Requests are scored one at a time.

Wiring only: the episodes are episodes.py, the numbers metrics.py, the picture pictures.py.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from protocol import keys, limits
from protocol.common import NDArray
from protocol.evaluate import ScoreReply, ScoreRequest
from protocol.sim import InfoRequest
from services.evaluate.episodes import PlannerFailed, evaluate, fit_robot, make_planner
from services.evaluate.pictures import MapView, Panel, draw_panels, episode_title
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import NoReply, RemoteError, Service, ServiceError, alive, ask, wait_for_signal
from services.record.recorder import EpisodeRecorder

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

MAX_EPISODES = limits.MAX_EPISODES
"""episodes per request: the simulator starts at most this many in one reset, and one reset is
what makes the starts the same for every planner (the schema says it too)"""
MAX_EPISODE_STEPS = limits.MAX_EVAL_EPISODE_STEPS
"""episodes x step_limit per request (1024 episodes of the paper's 50 steps)"""
PICTURE_EPISODES = 4
"""episodes drawn in the picture (the first ones, side by side)"""


class Evaluator:
    def __init__(self, session, prefix: str | None = None, data_dir: str | Path = "data",
                 planner_timeout_s: float = limits.PLANNER_CALL_TIMEOUT_S):
        self.session = session
        self.prefix = prefix
        self.data_dir = Path(data_dir)
        self.planner_timeout_s = planner_timeout_s
        """seconds to wait at most for each answer of a planner (a request may ask for less)"""
        self.on_new_workspace = lambda ws: None
        self._seen: set[str] = set()

    def check(self, req: ScoreRequest) -> None:
        """Refuse a request before any work: its cost."""
        if req.episodes > MAX_EPISODES:
            raise ServiceError("bad_request", f"{req.episodes} episodes is more than {MAX_EPISODES}, the most the simulator "
                               "starts in one reset (the same starts for every planner need one reset)", "episodes")
        cost = req.episodes * req.step_limit
        if cost > MAX_EPISODE_STEPS:
            raise ServiceError("bad_request", f"episodes x step_limit = {req.episodes} x {req.step_limit} = {cost} is over the "
                               f"limit of {MAX_EPISODE_STEPS} episode-steps per request; ask for fewer episodes or steps")

    def _map(self, workspace: str):
        """(MapView, InfoReply) of the workspace, from its simulator."""
        try:
            info = ask(self.session, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=10.0, prefix=self.prefix,
                       workspace=workspace)
        except NoReply as exc:
            # the simulator declares one key per hosted workspace: a live simulator and no match is a
            # workspace nobody hosts; without any live simulator the evaluator cannot tell
            if exc.reason == "unmatched" and alive(self.session, self.prefix, "sim", timeout=1.0):
                raise ServiceError("not_found", f"no simulator on the mesh hosts workspace {workspace!r}: host it with "
                                   f"`lmdpgn up --workspace {workspace}` (or `lmdpgn serve sim --workspace {workspace}`)",
                                   "workspace") from None
            raise ServiceError("not_ready", f"no simulator answers for {workspace!r}: start "
                               f"`lmdpgn serve sim --workspace {workspace}`") from None
        except RemoteError as exc:
            code = "not_found" if exc.code.value == "not_found" else "not_ready"
            raise ServiceError(code, f"simulator: {exc.error.message}") from None
        return MapView.from_info(info), info

    def score(self, req: ScoreRequest, workspace: str) -> ScoreReply:
        self.check(req)
        deadline = min(self.planner_timeout_s, req.planner_timeout_s or self.planner_timeout_s)
        try:
            planner = make_planner(req.planner, self.session, workspace, self.prefix, seed=req.seed, fpv_size=req.fpv_size,
                                   timeout=deadline, data_dir=str(self.data_dir), robot=req.robot)
        except ValueError as exc:
            raise ServiceError("bad_request", str(exc), "planner") from None
        view, info = self._map(workspace)
        try:
            fit_robot(planner, info, req.robot)
        except ValueError as exc:
            raise ServiceError("bad_request", str(exc), "robot") from None
        log.info("scoring %s on %s: %d episodes, seed %d, %d steps", req.planner, workspace, req.episodes, req.seed,
                 req.step_limit)
        recorder = EpisodeRecorder(self._path(req, workspace, ".mcap"), info, req.record) if req.record else None
        try:
            summary, records = evaluate(self.session, workspace, planner, req.episodes, req.seed, req.step_limit, self.prefix,
                                        robot=req.robot, recorder=recorder)
        except PlannerFailed as exc:
            raise ServiceError(exc.code, str(exc)) from None
        except NoReply as exc:
            raise ServiceError("not_ready", f"scoring {req.planner} on {workspace!r} needs the simulator and the oracle: {exc}") from None
        except RemoteError as exc:
            code = "not_found" if exc.code.value == "not_found" else "not_ready"
            raise ServiceError(code, f"scoring {req.planner} on {workspace!r}: {exc}") from None
        finally:
            if recorder is not None:
                recorder.close()
        if workspace not in self._seen:
            self._seen.add(workspace)
            self.on_new_workspace(workspace)
        log.info("%s on %s: success %.3f, SPL %.3f", req.planner, workspace, summary["success_rate"], summary["spl"])
        ignored = getattr(planner, "ignored_replies", 0)
        if ignored:
            log.warning("%s on %s: %d replies after the first to one query were ignored", req.planner, workspace, ignored)
        return ScoreReply(**{k: summary[k] for k in ("workspace", "planner", "episodes", "success_rate", "success_ci95", "spl",
                                                     "mean_final_distance_m", "collisions_per_episode", "seed", "robot",
                                                     "starts_redrawn")},
                          picture=self._picture(view, req, workspace, records),
                          recording=str(recorder.path.resolve()) if recorder is not None and recorder.written else None,
                          trajectories=[NDArray.of(np.asarray(r["trajectory"], dtype=np.float64))
                                        for r in records[:req.trajectories]] or None, ignored_replies=ignored)

    def _path(self, req: ScoreRequest, workspace: str, suffix: str) -> Path:
        """``{data_dir}/eval/{ws}/{planner}[__{robot}]__seed{s}__n{episodes}__steps{limit}{suffix}``: the
        picture's (``.png``) and the recording's (``.mcap``)."""
        slug = re.sub(r"[^A-Za-z0-9_.-]", "_", req.planner)
        robot = "" if req.robot == "paper" else f"__{req.robot}"
        return self.data_dir / "eval" / workspace / f"{slug}{robot}__seed{req.seed}__n{req.episodes}__steps{req.step_limit}{suffix}"

    def _picture(self, view: MapView, req: ScoreRequest, workspace: str, records: list[dict]) -> str | None:
        """Draw the first episodes; a picture that cannot be written is logged, not an error (the
        scores are the answer)."""
        path = self._path(req, workspace, ".png")
        panels = [Panel(np.asarray(r["trajectory"]), episode_title(f"{req.planner}, episode {i}", r))
                  for i, r in enumerate(records[:PICTURE_EPISODES])]
        try:
            on = workspace if req.robot == "paper" else f"{workspace}, robot {req.robot}"
            draw_panels(path, view, [panels], title=f"{req.planner} on {on}, seed {req.seed}")
        except (OSError, ValueError) as exc:
            log.warning("could not draw %s: %s", path, exc)
            return None
        return str(path.resolve())


def serve_evaluator(svc: Service, evaluator: Evaluator) -> None:
    """Declare ``eval/{ws}/score`` (every workspace) on ``svc``."""
    evaluator.on_new_workspace = lambda ws: svc.workspaces.append(ws)
    svc.serve(keys.EVAL_SCORE, evaluator.score)
    svc.ready()


def main(cfg: MeshConfig, data_dir: str = "data") -> int:
    session = open_session(cfg)
    evaluator = Evaluator(session, cfg.prefix, data_dir)
    with Service(session, "evaluate", prefix=cfg.prefix) as svc:
        serve_evaluator(svc, evaluator)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve evaluate [--data-dir D]`` (services/mesh/table.py)."""
    return main(cfg, data_dir=args.data_dir)
