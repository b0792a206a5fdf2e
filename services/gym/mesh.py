"""The Gymnasium environments' episodes on the mesh: ``sim/{ws}/reset``, ``step`` and ``render``
for episodes and images, ``oracle/{ws}/distance`` for the geodesic distances of the reward.

A client like the trainers' ``jobs.py``: the simulator and the oracle must be served
(``lmdpgn serve sim --workspace W``, ``lmdpgn serve oracle``). The answers are those of the
in-process backend (services/gym/backends.py) for the same requests.
"""

from __future__ import annotations

import numpy as np

from protocol import keys
from protocol.common import NDArray, Pose
from protocol.oracle import DistanceRequest
from protocol.sim import (
    InfoRequest,
    ObserveSpec,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from services.gym.backends import Batch, Sight
from services.mesh.runtime import ask


def _poses(states) -> np.ndarray:
    return np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in states], dtype=np.float64)


def _array(image) -> np.ndarray | None:
    return None if image is None else np.array(image.array.to_numpy())


class OnMesh:
    """Episodes in a simulator service, distances from an oracle service.

    ``session``: an open Zenoh session (kept open on ``close``); without one, a client session
    is opened from ``connect`` / ``prefix`` (or ``LMDPGN_CONNECT`` / ``LMDPGN_PREFIX``, else the
    embedded router at tcp/127.0.0.1:7447) and closed on ``close``.
    """

    def __init__(self, workspace: str, sight: Sight, session=None, connect: str | list[str] | None = None,
                 prefix: str | None = None, timeout: float = 60.0):
        from services.mesh.config import MeshConfig, open_session

        self.workspace = keys.check_param("workspace", workspace)
        self.sight = sight
        self.timeout = float(timeout)
        if session is None:
            cfg = MeshConfig.from_env(connect=connect, prefix=prefix)
            self.prefix = cfg.prefix
            self.session, self._owned = open_session(cfg), True
        else:
            self.prefix, self.session, self._owned = prefix, session, False
        self.spec = ObserveSpec(fpv=sight.fpv, fpv_size=sight.fpv_size, local_map=sight.local_map,
                                local_map_size=sight.local_map_size, noise=sight.noise)
        try:  # fails at once, with the command to run, when no simulator hosts the workspace
            self.info = self._ask(keys.SIM_INFO, InfoRequest(include_grid=False))
        except Exception:
            self.close()
            raise

    def _ask(self, endpoint, request):
        return ask(self.session, endpoint, request, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)

    def _distance(self, poses: np.ndarray) -> np.ndarray:
        out = []
        for a in range(0, len(poses), 4096):  # DistanceRequest takes at most 4096 poses
            req = DistanceRequest(poses=[Pose(x=float(x), y=float(y), psi=float(p)) for x, y, p in poses[a:a + 4096]])
            out += self._ask(keys.ORACLE_DISTANCE, req).distances_m
        return np.array([np.inf if d is None else d for d in out], dtype=np.float64)

    def _batch(self, obs, with_images: bool) -> Batch:
        st = obs.states
        poses = _poses(st)
        return Batch(ids=[s.episode for s in st], poses=poses, safe=np.array([s.safe for s in st], dtype=bool),
                     collided=np.array([s.collided for s in st], dtype=bool),
                     success=np.array([s.success for s in st], dtype=bool), done=np.array([s.done for s in st], dtype=bool),
                     steps=np.array([s.step for s in st], dtype=np.int64),
                     path_length_m=np.array([s.path_length_m for s in st], dtype=np.float64),
                     distance_m=self._distance(poses),
                     fpv=_array(obs.fpv) if with_images else None, local_map=_array(obs.local_map) if with_images else None)

    def reset(self, count: int, seed: int, step_limit: int, tag: str) -> Batch:
        none = ObserveSpec(fpv=False, local_map=False)
        obs = self._ask(keys.SIM_RESET, ResetRequest(count=int(count), seed=int(seed), step_limit=int(step_limit),
                                                     observe=none, tag=tag))
        return self._batch(obs, with_images=False)

    def render(self, poses: np.ndarray, seed: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not (self.sight.fpv or self.sight.local_map):
            return None, None
        fpv, lmap = [], []
        for a in range(0, len(poses), 1024):
            r = self._ask(keys.SIM_RENDER, RenderRequest(poses=NDArray.of(np.ascontiguousarray(poses[a:a + 1024], np.float64)),
                                                         observe=self.spec, seed=int(seed)))
            fpv.append(_array(r.fpv))
            lmap.append(_array(r.local_map))
        return (np.concatenate(fpv) if self.sight.fpv else None, np.concatenate(lmap) if self.sight.local_map else None)

    def step(self, ids: list[str], actions: np.ndarray) -> Batch:
        obs = self._ask(keys.SIM_STEP, StepRequest(episodes=list(ids), actions=[int(a) for a in actions], observe=self.spec))
        return self._batch(obs, with_images=True)

    def drop(self, ids: list[str]) -> None:
        """Nothing to do: the simulator drops finished episodes after a while (services/sim/episodes.py)."""

    def close(self) -> None:
        if self._owned and self.session is not None:
            self.session.close()
        self.session = None
