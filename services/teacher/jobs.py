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
from protocol.sim import InfoRequest, Observations, ObserveSpec, ResetRequest, StepRequest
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
    """The training world of one workspace, through the mesh."""

    session: object
    workspace: str
    prefix: str | None = None
    timeout: float = 60.0
    free_area_m2: float = field(init=False)
    embedding_model: str = field(init=False, default="")

    def __post_init__(self):
        info = ask(self.session, keys.SIM_INFO, InfoRequest(), timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)
        grid = info.grid.to_numpy()
        self.free_area_m2 = float((grid == 0).sum()) * info.resolution_m ** 2

    def _spec(self, fpv_size: int) -> ObserveSpec:
        return ObserveSpec(fpv=True, fpv_size=fpv_size, local_map=False)

    def reset(self, n, seed, step_limit, fpv_size) -> Batch:
        req = ResetRequest(count=n, seed=seed, step_limit=step_limit, observe=self._spec(fpv_size), tag=TAG)
        return batch_of(ask(self.session, keys.SIM_RESET, req, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace))

    def step(self, ids, actions, fpv_size) -> Batch:
        req = StepRequest(episodes=list(ids), actions=[int(a) for a in actions], observe=self._spec(fpv_size))
        return batch_of(ask(self.session, keys.SIM_STEP, req, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace))

    def embed(self, images: np.ndarray) -> np.ndarray:
        req = FpvEmbedRequest(images=Image(format="raw", array=NDArray.of(np.ascontiguousarray(images))))
        reply = ask(self.session, keys.EMBED_FPV, req, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)
        if reply.model:
            self.embedding_model = reply.model
        return reply.rre.to_numpy()

    def reward(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        req = RewardRequest(transitions=[Transition(before=b, after=a) for b, a in zip(_poses(before), _poses(after))])
        reply = ask(self.session, keys.ORACLE_REWARD, req, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)
        return np.asarray(reply.rewards_m, dtype=np.float64)


def train_teacher(session, config: train.Config, prefix: str | None = None, resume: bool = False,
                  show_progress: bool = True) -> dict:
    """``lmdpgn train teacher``: train through the mesh with a progress bar; SIGTERM and SIGINT
    end the run after the current round with a checkpoint."""
    from tqdm import tqdm

    env = MeshEnv(session, config.workspace, prefix)
    total = train.planned_episodes(config, env.free_area_m2)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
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
    result["interrupted"] = stop.is_set() and not result["finished"]
    return result
