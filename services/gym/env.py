"""Point-goal navigation as Gymnasium environments: one episode (``PointNavEnv``) or many
stepped in one simulator call (``PointNavVectorEnv``). The spec sheet is services/gym/__init__.py.

Episodes come from the simulator's seeded starts, as ``lmdpgn eval`` draws them: the episodes of a
seed are taken in order k = 0, 1, 2, ... from blocks of ``BLOCK`` episodes started by one
simulator reset each. Block 0 of seed s is the simulator's reset of seed s itself, so episode
k < 1024 of seed s is exactly ``lmdpgn eval --seed s``'s episode k (same start, same generator for
theta_o); block j >= 1 is the reset of a seed derived from (s, j) (``block_seed``).
"""

from __future__ import annotations

import itertools
import os
from typing import Any, ClassVar, Literal

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from protocol.actions import NUM_ACTIONS
from services.gym.backends import Backend, Batch, InProcess, Sight

Observation = Literal["fpv", "local_map", "both"]
BLOCK = 1024
"""episodes per simulator reset (the most one reset starts; ``lmdpgn eval`` draws its episodes from one)"""
CHUNKS = (0, 16, 32, 64, 128, 256, 512, 1024)
"""where an in-process backend's resets of the first block end (episodes k)"""
MAX_ENVS = 1024
"""episodes per vector step at most (the simulator steps at most 1024 per call)"""
EVAL_STEP_LIMIT = 50
_instances = itertools.count()


def block_seed(seed: int, block: int) -> int:
    """The simulator seed of block ``block`` of the episodes of ``seed``: ``seed`` itself for block 0."""
    if block == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(block)]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def sight_of(observation: str, fpv_size: int = 64, local_map_size: int = 51, noise: bool = False) -> Sight:
    if observation not in ("fpv", "local_map", "both"):
        raise ValueError(f"observation must be 'fpv', 'local_map' or 'both', got {observation!r}")
    return Sight(fpv=observation in ("fpv", "both"), fpv_size=int(fpv_size), local_map=observation in ("local_map", "both"),
                 local_map_size=int(local_map_size), noise=bool(noise))


def observation_space(sight: Sight) -> spaces.Dict:
    """Dict of uint8 RGB images (H, W, 3), channels last, and the int8 safe mask (13,)."""
    d: dict[str, spaces.Space] = {}
    if sight.fpv:
        d["fpv"] = spaces.Box(0, 255, (sight.fpv_size, sight.fpv_size, 3), np.uint8)
    if sight.local_map:
        d["local_map"] = spaces.Box(0, 255, (sight.local_map_size, sight.local_map_size, 3), np.uint8)
    d["safe"] = spaces.MultiBinary(NUM_ACTIONS)
    return spaces.Dict(d)


def make_backend(workspace: str, sight: Sight, backend: str, **mesh: Any) -> Backend:
    """``inprocess`` (the plain modules; ``cache_dir`` for the geodesic field) or ``mesh``
    (``session``, ``connect``, ``prefix``, ``timeout``: services/gym/mesh.py)."""
    unknown = set(mesh) - {"cache_dir", "session", "connect", "prefix", "timeout"}
    if unknown:
        raise TypeError(f"unexpected arguments {sorted(unknown)}: the backends take cache_dir (inprocess) and "
                        "session, connect, prefix, timeout (mesh)")
    if backend == "inprocess":
        return InProcess(workspace, sight, cache_dir=mesh.get("cache_dir"))
    if backend == "mesh":
        from services.gym.mesh import OnMesh

        return OnMesh(workspace, sight, **{k: v for k, v in mesh.items() if k != "cache_dir"})
    raise ValueError(f"backend must be 'inprocess' or 'mesh', got {backend!r}")


class EpisodeStream:
    """The episodes of one seed in order, k = 0, 1, 2, ..., taken a few at a time, rendered.

    A block's episodes are started lazily, without images, by simulator resets of the block's
    seed; the episodes taken are rendered at their start poses by the same renderer as every
    step. Episode k of a reset does not depend on how many the reset starts, so a backend whose
    resets are cheap to repeat (in process) starts the first block in growing chunks, 16, 32, ...,
    1024 (``CHUNKS``: a single episode does not cost 1,024 start draws, 0.4 s here) and drops the
    part of each reset it already had; later blocks, and every block of a simulator service, come
    from one reset of ``BLOCK``.
    """

    def __init__(self, backend: Backend, seed: int, step_limit: int, tag: str):
        self.backend, self.seed, self.step_limit, self.tag = backend, int(seed), int(step_limit), tag
        self.first_bounds = CHUNKS if getattr(backend, "cheap_resets", False) else (0, BLOCK)
        self.next = 0
        """index k of the next episode to take"""
        self._chunk: tuple[int, int, Batch] | None = None
        """(first k, end k, its episodes) of the chunk being taken from"""

    def _chunk_of(self, k: int) -> tuple[int, int, Batch]:
        if self._chunk is None or not self._chunk[0] <= k < self._chunk[1]:
            j, r = divmod(k, BLOCK)
            bounds = self.first_bounds if j == 0 else (0, BLOCK)
            c = int(np.searchsorted(bounds, r, side="right")) - 1
            lo, hi = bounds[c], bounds[c + 1]
            b = self.backend.reset(hi, block_seed(self.seed, j), self.step_limit, f"{self.tag}.{j}.{c}")
            self.backend.drop(b.ids[:lo])
            self._chunk = (j * BLOCK + lo, j * BLOCK + hi, _rows(b, slice(lo, hi)))
        return self._chunk

    def take(self, m: int) -> tuple[Batch, list[int]]:
        """The next ``m`` episodes with their first images, and their indices k."""
        parts, ks = [], []
        while len(ks) < m:
            first, end, b = self._chunk_of(self.next)
            n = min(m - len(ks), end - self.next)
            parts.append(_rows(b, slice(self.next - first, self.next - first + n)))
            ks += range(self.next, self.next + n)
            self.next += n
        b = parts[0] if len(parts) == 1 else _concat(parts)
        fpv, lmap = self.backend.render(b.poses, self.seed)
        return b._replace(fpv=fpv, local_map=lmap), ks

    def untaken(self) -> list[str]:
        """Ids of the started episodes not taken yet."""
        if self._chunk is None:
            return []
        first, _, b = self._chunk
        return b.ids[self.next - first:]


def rewards(before_m: np.ndarray, b: Batch, success_bonus: float, collision_penalty: float) -> np.ndarray:
    """Geodesic progress ``d(before) - d(after)`` metres (0 where either is unreachable, as the
    oracle's ``reward``), plus ``success_bonus`` on reaching the goal, minus ``collision_penalty``
    on a move that hit something."""
    ok = np.isfinite(before_m) & np.isfinite(b.distance_m)
    r = np.where(ok, before_m - np.where(ok, b.distance_m, 0.0), 0.0)
    return (r + success_bonus * b.success - collision_penalty * b.collided).astype(np.float64)


def _tag() -> str:
    return f"gym{os.getpid()}.{next(_instances)}"


class _Common:
    """Construction shared by the single and the vector environment."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def _setup(self, workspace: str, observation: str, backend: str, step_limit: int, fpv_size: int,
               local_map_size: int, noise: bool, success_bonus: float, collision_penalty: float,
               render_mode: str | None, mesh: dict) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if int(step_limit) < 1:
            raise ValueError(f"step_limit must be >= 1, got {step_limit}")
        self.observation = observation
        self.sight = sight_of(observation, fpv_size, local_map_size, noise)
        self.step_limit = int(step_limit)
        self.success_bonus, self.collision_penalty = float(success_bonus), float(collision_penalty)
        self.render_mode = render_mode
        self.backend = make_backend(workspace, self.sight, backend, **mesh)
        self.workspace = self.backend.workspace
        self.tag = _tag()
        self.stream: EpisodeStream | None = None

    def _obs(self, b: Batch, i) -> dict[str, np.ndarray]:
        """Observation dict of rows ``i`` (an index or a slice) of a batch."""
        out = {}
        if self.sight.fpv:
            out["fpv"] = b.fpv[i]
        if self.sight.local_map:
            out["local_map"] = b.local_map[i]
        out["safe"] = b.safe[i].astype(np.int8)
        return out

    def _info(self, b: Batch, j: int) -> dict[str, Any]:
        return {"episode_id": b.ids[j], "pose": b.poses[j].copy(), "geodesic_distance_m": float(b.distance_m[j]),
                "collided": bool(b.collided[j]), "success": bool(b.success[j]), "is_success": bool(b.success[j]),
                "steps": int(b.steps[j]), "path_length_m": float(b.path_length_m[j])}

    def _start(self, seed: int | None) -> None:
        """Before the first episodes of a reset: forget the running ones; with a seed (or on the
        first reset) begin the episodes of that seed (drawn from ``np_random`` when None)."""
        if self._b is not None:
            self.backend.drop(self._b.ids)
        if seed is None and self.stream is not None:
            return
        if self.stream is not None:
            self.backend.drop(self.stream.untaken())
        seed = int(seed) if seed is not None else int(self.np_random.integers(2**62))
        self.stream = EpisodeStream(self.backend, seed, self.step_limit, f"{self.tag}.{seed % 10**4}")

    def _picture(self, b: Batch, j: int) -> np.ndarray:
        """The observation's images side by side (local map scaled to the FPV's height)."""
        import cv2

        imgs = []
        if self.sight.fpv:
            imgs.append(b.fpv[j])
        if self.sight.local_map:
            lm = b.local_map[j]
            h = self.sight.fpv_size if self.sight.fpv else lm.shape[0]
            imgs.append(cv2.resize(lm, (h, h), interpolation=cv2.INTER_NEAREST))
        return np.concatenate(imgs, axis=1)

    def close(self, **kwargs) -> None:
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()
            self.backend = None
        self.closed = True


class PointNavEnv(_Common, gymnasium.Env):
    """One point-goal navigation episode at a time (``gymnasium.make("lmdpgn/PointNav-v0", ...)``).

    ``reset(seed=s)`` starts episode 0 of seed s; each later ``reset()`` the next one (1, 2, ...),
    so that a run of episodes after ``reset(seed=s)`` is ``lmdpgn eval --seed s``'s episodes in
    order. A first ``reset()`` without a seed draws one from the environment's generator.
    """

    def __init__(self, workspace: str = "apartment", observation: Observation = "fpv", backend: str = "inprocess",
                 step_limit: int = EVAL_STEP_LIMIT, fpv_size: int = 64, local_map_size: int = 51, noise: bool = False,
                 success_bonus: float = 0.0, collision_penalty: float = 0.0, render_mode: str | None = None,
                 **mesh: Any):
        self.backend = None
        self._setup(workspace, observation, backend, step_limit, fpv_size, local_map_size, noise, success_bonus,
                    collision_penalty, render_mode, mesh)
        self.observation_space = observation_space(self.sight)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._b: Batch | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._start(seed)
        self._b, _ = self.stream.take(1)
        return self._obs(self._b, 0), self._info(self._b, 0)

    def step(self, action):
        if self._b is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if not 0 <= a < NUM_ACTIONS:
            raise ValueError(f"action must be in 0..{NUM_ACTIONS - 1}, got {action!r}")
        before = self._b.distance_m
        b = self.backend.step(self._b.ids, np.array([a], dtype=np.int64))
        r = rewards(before, b, self.success_bonus, self.collision_penalty)
        self._b = b
        terminated = bool(b.success[0])
        truncated = bool(b.done[0]) and not terminated
        return self._obs(b, 0), float(r[0]), terminated, truncated, self._info(b, 0)

    def render(self):
        if self.render_mode == "rgb_array" and self._b is not None:
            return self._picture(self._b, 0)
        return None


class PointNavVectorEnv(_Common, VectorEnv):
    """``num_envs`` episodes stepped together, one simulator call per step
    (``gymnasium.make_vec("lmdpgn/PointNav-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``).

    Autoreset in the same step (``AutoresetMode.SAME_STEP``, as Stable-Baselines3 expects): the
    observation returned for a finished episode is the first of the next one; the last
    observation and info are in ``info["final_obs"]`` and ``info["final_info"]`` (masks
    ``_final_obs``, ``_final_info``). ``reset(seed=s)`` gives sub-environment i episode k = i of
    seed s; finished episodes are followed by the next k in sub-environment order.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 4, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 16, workspace: str = "apartment", observation: Observation = "fpv",
                 backend: str = "inprocess", step_limit: int = EVAL_STEP_LIMIT, fpv_size: int = 64,
                 local_map_size: int = 51, noise: bool = False, success_bonus: float = 0.0,
                 collision_penalty: float = 0.0, render_mode: str | None = None, **mesh: Any):
        if not 1 <= int(num_envs) <= MAX_ENVS:
            raise ValueError(f"num_envs must be in 1..{MAX_ENVS} (episodes per simulator step), got {num_envs}")
        self.backend = None
        self.num_envs = int(num_envs)
        self._setup(workspace, observation, backend, step_limit, fpv_size, local_map_size, noise, success_bonus,
                    collision_penalty, render_mode, mesh)
        self.single_observation_space = observation_space(self.sight)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._b: Batch | None = None
        self.episode_index = np.zeros(self.num_envs, np.int64)
        """k of the episode each sub-environment runs"""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(int(seed))
        self._start(seed)
        self._b, ks = self.stream.take(self.num_envs)
        self.episode_index[:] = ks
        return self._obs(self._b, slice(None)), self._infos(self._b)

    def _infos(self, b: Batch) -> dict[str, Any]:
        n = self.num_envs
        on = np.ones(n, bool)
        info = {"episode_id": np.array(b.ids, dtype=object), "pose": b.poses.copy(), "geodesic_distance_m": b.distance_m.copy(),
                "collided": b.collided.copy(), "success": b.success.copy(), "is_success": b.success.copy(),
                "steps": b.steps.copy(), "path_length_m": b.path_length_m.copy()}
        return info | {f"_{k}": on for k in list(info)}

    def step(self, actions):
        if self._b is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if a.shape != (self.num_envs,) or a.min() < 0 or a.max() >= NUM_ACTIONS:
            raise ValueError(f"actions must be {self.num_envs} integers in 0..{NUM_ACTIONS - 1}, got {np.asarray(actions).tolist()}")
        before = self._b.distance_m
        b = self.backend.step(self._b.ids, a)
        r = rewards(before, b, self.success_bonus, self.collision_penalty)
        terminated = b.success.copy()
        truncated = b.done & ~terminated
        obs = self._obs(b, slice(None))
        infos = self._infos(b)
        ended = np.flatnonzero(b.done)
        if ended.size:
            finals: dict[str, Any] = {}
            for j in ended:
                finals = self._add_info(finals, {"final_obs": {k: v[j].copy() for k, v in obs.items()},
                                                 "final_info": self._info(b, int(j))}, int(j))
            self.backend.drop([b.ids[j] for j in ended])
            new, ks = self.stream.take(ended.size)
            b = _replace_rows(b, ended, new)
            self.episode_index[ended] = ks
            obs = self._obs(b, slice(None))
            fresh = self._infos(b)
            infos = fresh | finals  # infos of the new episodes where one began, as SyncVectorEnv
        self._b = b
        return obs, r, terminated, truncated, infos

    def render(self):
        if self.render_mode == "rgb_array" and self._b is not None:
            return [self._picture(self._b, j) for j in range(self.num_envs)]
        return None


def _rows(b: Batch, i) -> Batch:
    """Rows ``i`` (a slice) of every field."""
    return Batch(*(None if v is None else v[i] for v in b))


def _concat(parts: list[Batch]) -> Batch:
    out = []
    for i, v in enumerate(parts[0]):
        if v is None:
            out.append(None)
        elif isinstance(v, list):
            out.append([x for p in parts for x in p[i]])
        else:
            out.append(np.concatenate([p[i] for p in parts]))
    return Batch(*out)


def _replace_rows(b: Batch, rows: np.ndarray, new: Batch) -> Batch:
    """``b`` with rows ``rows`` replaced by the rows of ``new``, in order."""
    out = []
    for v, w in zip(b, new):
        if v is None:
            out.append(None)
        elif isinstance(v, list):
            v = list(v)
            for j, x in zip(rows, w):
                v[j] = x
            out.append(v)
        else:
            v = v.copy()
            v[rows] = w
            out.append(v)
    return Batch(*out)
