"""Where the Gymnasium environments' episodes live: the plain simulator modules in this process.

A backend holds episodes of one workspace and answers three things, batched: start episodes
(``reset``, no images), render poses (``render``) and step episodes (``step``, with images).
Every answer carries the geodesic distance to the goal of each pose (the reward's source).
``InProcess`` calls ``services.sim.episodes``, ``render``, ``localmap`` and
``services.core.geodesic`` directly, as the simulator and the oracle services do; ``OnMesh``
(services/gym/mesh.py) asks those services through Zenoh. Both give the same numbers for the
same requests (tests/mesh/test_gym_mesh.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from services.core import geodesic, motion


@dataclass(frozen=True)
class Sight:
    """What is rendered with every observation."""

    fpv: bool = True
    fpv_size: int = 64
    """first-person image side, pixels (16..224)"""
    local_map: bool = False
    local_map_size: int = 51
    """local map side, pixels (51 = 0.1 m per pixel)"""
    noise: bool = False
    """lighting and pixel noise on images, SLAM error on local maps (docs/design.md §2)"""


class Batch(NamedTuple):
    """Episodes after a reset, a render or a step, in request order."""

    ids: list[str]
    poses: np.ndarray
    """float64 (N, 3): x m, y m, psi deg, world frame"""
    safe: np.ndarray
    """bool (N, 13): the safe mask at the pose, robot frame"""
    collided: np.ndarray
    """bool (N,): the last move stopped at contact (False after a reset)"""
    success: np.ndarray
    """bool (N,): within 0.25 m of the goal after the last step"""
    done: np.ndarray
    """bool (N,): success, or the step limit reached"""
    steps: np.ndarray
    """int64 (N,): steps taken"""
    path_length_m: np.ndarray
    """float64 (N,): distance the centre travelled, metres"""
    distance_m: np.ndarray
    """float64 (N,): geodesic distance to the goal, metres (inf where no path)"""
    fpv: np.ndarray | None = None
    """uint8 (N, S, S, 3) RGB first-person images, row 0 at the top"""
    local_map: np.ndarray | None = None
    """uint8 (N, M, M, 3) RGB egocentric local maps, heading up"""


class Backend(Protocol):
    workspace: str
    sight: Sight

    def reset(self, count: int, seed: int, step_limit: int, tag: str) -> Batch:
        """Start episodes ``{tag}-{seed}-{k}``, k = 0..count-1 (the simulator's seeded starts); no images."""
        ...

    def render(self, poses: np.ndarray, seed: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(fpv, local_map) images of poses (N, 3), as ``sight`` asks; ``seed`` seeds the noise."""
        ...

    def step(self, ids: list[str], actions: np.ndarray) -> Batch:
        """One action (robot frame, 0..12) for each episode, with images of the new poses."""
        ...

    def drop(self, ids: list[str]) -> None:
        """Forget finished episodes (a hint: the simulator service drops them by itself)."""
        ...

    def close(self) -> None: ...


class InProcess:
    """The simulator's plain modules in this process (no Zenoh)."""

    cheap_resets = True
    """a reset may be repeated with more episodes and the extra ones dropped at once"""

    def __init__(self, workspace: str, sight: Sight, cache_dir: str | None = None):
        from services.sim.episodes import EpisodeTable
        from services.sim.workspaces import load_workspace

        self.ws = load_workspace(workspace)
        self.workspace = self.ws.name
        self.sight = sight
        self.field = geodesic.distance_field(self.ws, cache_dir=cache_dir)
        self.table = EpisodeTable(self.ws, self.field, keep_trajectory=False)

    def _distance(self, poses: np.ndarray) -> np.ndarray:
        return geodesic.geodesic_distance(self.ws, self.field, poses)

    def reset(self, count: int, seed: int, step_limit: int, tag: str) -> Batch:
        eps = self.table.reset(count, seed, step_limit, tag=tag)
        poses = np.stack([e.pose for e in eps])
        n = len(eps)
        return Batch(ids=[e.id for e in eps], poses=poses, safe=motion.safe_mask(self.ws, poses),
                     collided=np.zeros(n, bool), success=np.zeros(n, bool), done=np.zeros(n, bool),
                     steps=np.zeros(n, np.int64), path_length_m=np.zeros(n), distance_m=self._distance(poses))

    def render(self, poses: np.ndarray, seed: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        return self._images(poses, np.random.default_rng([seed, 3]))  # seeded as sim/{ws}/render seeds it

    def _images(self, poses: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray | None, np.ndarray | None]:
        from services.sim import localmap, render
        from services.sim.noise import FpvNoise, LocalMapNoise

        s = self.sight
        fpv = render.render_fpv(self.ws, poses, size=s.fpv_size, noise=FpvNoise() if s.noise else None,
                                rng=rng) if s.fpv else None
        lmap = localmap.render_local_map(self.ws, poses, size=s.local_map_size,
                                         noise=LocalMapNoise() if s.noise else None, rng=rng) if s.local_map else None
        return fpv, lmap

    def step(self, ids: list[str], actions: np.ndarray) -> Batch:
        results = self.table.step(ids, actions)
        poses = np.array([r.pose for r in results], dtype=np.float64)
        e0 = self.table.get(ids[0])
        fpv, lmap = self._images(poses, np.random.default_rng([e0.seed, e0.index, e0.steps, 2]))  # as sim/{ws}/step
        return Batch(ids=list(ids), poses=poses, safe=np.array([r.safe for r in results], dtype=bool),
                     collided=np.array([r.collided for r in results], dtype=bool),
                     success=np.array([r.success for r in results], dtype=bool),
                     done=np.array([r.done for r in results], dtype=bool),
                     steps=np.array([r.steps for r in results], dtype=np.int64),
                     path_length_m=np.array([r.path_length_m for r in results], dtype=np.float64),
                     distance_m=self._distance(poses), fpv=fpv, local_map=lmap)

    def drop(self, ids: list[str]) -> None:
        self.table.drop(ids)

    def close(self) -> None:
        self.table.episodes.clear()
