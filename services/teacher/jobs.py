"""The teacher's training world on the mesh: a ``TeacherEnv`` (train.py) backed by
``sim/{ws}/reset`` and ``step``, ``embed/{ws}/fpv`` and ``oracle/{ws}/reward``, and the
``lmdpgn train teacher`` job around it. Every call carries a whole round of episodes.
"""

from __future__ import annotations

import signal
import threading
from dataclasses import dataclass, field

import numpy as np

from protocol import keys
from protocol.common import Image, NDArray, Pose
from protocol.embedding import FpvEmbedRequest
from protocol.oracle import RewardRequest, Transition
from protocol.sim import (
    InfoRequest,
    Observations,
    ObserveSpec,
    ResetRequest,
    StepRequest,
)
from services.mesh.replicas import SpreadEpisodes
from services.mesh.retry import retrying, service_label
from services.mesh.runtime import ask
from services.teacher import train
from services.teacher.train import Batch

TAG = "teacher"
"""episode-id tag of training episodes, so that they never replace an evaluation's"""


def batch_of(obs: Observations) -> Batch:
    s = obs.states
    return Batch(ids=[e.episode for e in s],
                 poses=np.array([[e.pose.x, e.pose.y, e.pose.psi] for e in s], dtype=np.float64).reshape(-1, 3),
                 safe=np.array([e.safe for e in s], dtype=bool).reshape(-1, 13),
                 done=np.array([e.done for e in s], dtype=bool), success=np.array([e.success for e in s], dtype=bool),
                 collided=np.array([e.collided for e in s], dtype=bool),
                 fpv=np.array(obs.fpv.array.to_numpy()) if obs.fpv is not None else np.zeros((len(s), 0, 0, 3), np.uint8))


def _poses(p: np.ndarray) -> list[Pose]:
    return [Pose(x=float(x), y=float(y), psi=float(psi)) for x, y, psi in p]


@dataclass
class MeshEnv:
    """The training world of one workspace, through the mesh. A lost service is waited for
    (services/mesh/retry.py) and a restarted simulator's episodes are re-created with the same
    seeds and actions (services/mesh/replay.py), so that a disturbed run trains exactly as an
    undisturbed one; ``stop`` (SIGTERM) ends a wait at once."""

    session: object
    workspace: str
    prefix: str | None = None
    timeout: float = 60.0
    stop: threading.Event | None = None
    free_area_m2: float = field(init=False)
    embedding_model: str = field(init=False, default="")

    def __post_init__(self):
        self.seen: set[str] = set()
        self.sim = SpreadEpisodes(self.session, self.workspace, self.prefix, timeout=self.timeout, stop=self.stop, seen=self.seen)
        info = self._ask(keys.SIM_INFO, InfoRequest(), "sim")
        grid = info.grid.to_numpy()
        self.free_area_m2 = float((grid == 0).sum()) * info.resolution_m ** 2

    def _ask(self, endpoint, request, service: str):
        return retrying(lambda: ask(self.session, endpoint, request, timeout=self.timeout, prefix=self.prefix,
                                    workspace=self.workspace), service_label(service, self.workspace), seen=self.seen,
                        stop=self.stop)

    def _spec(self, fpv_size: int) -> ObserveSpec:
        return ObserveSpec(fpv=True, fpv_size=fpv_size, local_map=False)

    def reset(self, n, seed, step_limit, fpv_size, start_distance=None) -> Batch:
        near = None if start_distance is None else list(start_distance)
        return batch_of(self.sim.reset(ResetRequest(count=n, seed=seed, step_limit=step_limit, observe=self._spec(fpv_size), tag=TAG,
                                                    start_distance=near)))

    def step(self, ids, actions, fpv_size) -> Batch:
        return batch_of(self.sim.step(StepRequest(episodes=list(ids), actions=[int(a) for a in actions], observe=self._spec(fpv_size))))

    def embed(self, images: np.ndarray) -> np.ndarray:
        req = FpvEmbedRequest(images=Image(format="raw", array=NDArray.of(np.ascontiguousarray(images))))
        reply = self._ask(keys.EMBED_FPV, req, "embedding")
        if reply.model:
            self.embedding_model = reply.model
        return reply.rre.to_numpy()

    def reward(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        req = RewardRequest(transitions=[Transition(before=b, after=a) for b, a in zip(_poses(before), _poses(after))])
        reply = self._ask(keys.ORACLE_REWARD, req, "oracle")
        return np.asarray(reply.rewards_m, dtype=np.float64)


def train_teacher(session, config: train.Config, prefix: str | None = None, resume: bool = False,
                  show_progress: bool = True) -> train.TeacherResult:
    """``lmdpgn train teacher``: train through the mesh with a progress bar; SIGTERM and SIGINT
    end the run after the current round with a checkpoint."""
    from tqdm import tqdm

    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        env = MeshEnv(session, config.workspace, prefix, stop=stop)
        total = train.planned_episodes(config, env.free_area_m2)
        with tqdm(total=total, desc=f"teacher {config.workspace}", unit="ep", disable=not show_progress or None) as bar:
            def progress(n: int, row: dict) -> None:
                bar.update(n)
                bar.set_postfix(ret=f"{row['return_m']:.2f}", succ=f"{row['success_rate']:.2f}",
                                eps=f"{row['epsilon']:.2f}", centres=row["centres"], refresh=False)

            if resume and config.checkpoint_path.is_file():
                from services.teacher.nnql import NNQL

                _, meta = NNQL.load(config.checkpoint_path)
                bar.update(int(meta.get("episodes", 0)))
            result = train.train(config, env, resume=resume, stop=stop, progress=progress)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    # a signal is a person's Ctrl-C (or a supervisor's SIGTERM): the command says it stopped (exit 3) even
    # when the last round finished the work, so that a caller such as `lmdpgn demo` stops too
    result["interrupted"] = stop.is_set()
    return result


def ranks_at(session, workspace: str, prefix: str | None = None, pose: tuple[float, float, float] | None = None,
             image: np.ndarray | None = None, seed: int = 0, fpv_size: int = 64) -> dict:
    """``lmdpgn ranks``: the teacher's Q, ranks and targets at one state, asked remotely.

    The state is ``image`` (uint8 (H, W, 3) RGB) if given, else the first-person view at ``pose``
    (rendered by ``sim/{ws}/render``), else a random start (a one-episode ``sim/{ws}/reset`` with
    ``seed``). The safe mask comes from the simulator at the pose; with an image and no pose every
    action counts as safe. The oracle's best action is added when the oracle answers.
    """
    from protocol.actions import turn_degrees
    from protocol.oracle import BestActionRequest
    from protocol.sim import RenderRequest
    from protocol.teacher import RanksRequest
    from services.mesh.runtime import NoReply, RemoteError, alive

    # a service live now that goes silent (restarting) is waited for; an answer, not_ready
    # included (no model yet), is final; a service not live is said at once
    seen = {service_label(s, workspace) for s, _ in alive(session, prefix, timeout=1.0)}

    def asking(service: str, endpoint, request):
        return retrying(lambda: ask(session, endpoint, request, timeout=30.0, prefix=prefix, workspace=workspace),
                        service_label(service, workspace), seen=seen, answers_are_final=True)

    spec = ObserveSpec(fpv=True, fpv_size=fpv_size, local_map=False)
    safe = None
    if pose is not None:
        r = asking("sim", keys.SIM_RENDER, RenderRequest(poses=NDArray.of(np.array([pose], dtype=np.float64)), observe=spec))
        safe = np.array(r.safe.to_numpy(), dtype=bool)
        fpv = np.array(r.fpv.array.to_numpy())
    elif image is None:
        obs = asking("sim", keys.SIM_RESET, ResetRequest(count=1, seed=seed, observe=spec, tag="ranks"))
        b = batch_of(obs)
        pose, safe, fpv = tuple(float(v) for v in b.poses[0]), b.safe, b.fpv
    if image is not None:
        fpv = np.asarray(image, dtype=np.uint8)[None]
    if safe is None:
        safe = np.ones((1, 13), dtype=bool)
    reply = asking("teacher", keys.TEACHER_RANKS, RanksRequest(images=Image(format="raw", array=NDArray.of(fpv)),
                                                               safe=NDArray.of(safe)))
    q, rk, tg = reply.q.to_numpy()[0], reply.ranks.to_numpy()[0], reply.targets.to_numpy()[0]
    best = None
    if pose is not None:
        try:
            best = ask(session, keys.ORACLE_BEST_ACTION, BestActionRequest(poses=_poses(np.array([pose]))), timeout=5.0,
                       prefix=prefix, workspace=workspace).actions[0]
        except (NoReply, RemoteError):
            best = None  # the oracle is optional here: training only
    return {"workspace": workspace, "pose": list(pose) if pose is not None else None,
            "safe_known": pose is not None, "oracle_best": best,
            "actions": [{"action": a, "turn_deg": None if a == 0 else turn_degrees(a), "safe": bool(safe[0, a]),
                         "q": float(q[a]), "rank": int(rk[a]), "target": float(tg[a])} for a in range(13)]}
