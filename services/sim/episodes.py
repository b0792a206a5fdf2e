"""Episodes of point-goal navigation, without any transport (docs/design.md §1).

Spec sheet
----------
- Observation: not here (rendering is ``render_fpv`` / ``render_local_map``, wired by the
  service). A step reports the pose, the bumper, the safe mask at the new pose (13 bools) and
  the episode's progress. No geodesic distance is reported (that is the oracle's, training
  only); ``records`` carries it for evaluation.
- Actions: the 13 of ``protocol.actions``; motion and bumper are ``services.core.motion``.
- Start: a random pose from ``StartSampler`` (geodesic distance to the goal within the
  workspace's ``start_distance``), or a given pose.
- Termination: ``success`` when the robot's centre is within 0.25 m of the goal after a step;
  otherwise ``done`` once ``step_limit`` steps are taken (50 evaluation, 4 teacher training).
  A start already within 0.25 m is not refused, but the episode only ends after a step.
- Determinism: episode ``k`` of ``reset(n, seed, ...)`` has id ``f"{seed}-{k}"`` and its own
  ``numpy.random.Generator`` seeded by ``SeedSequence([seed, k])``; it draws the start pose and
  then every theta_o heading. The same (seed, k) therefore gives the same trajectory for the
  same actions, whatever ``n`` is and whatever other episodes do in the same batch.
- Paths: ``path_length_m`` is the distance the centre travelled (turns add nothing); it is
  ``p`` in SPL, and ``start_distance_m`` (the geodesic at the start) is ``l``.
- Robots: a reset names a ``Body`` (services/core/body.py; the paper's by default): its disk
  and motion move every step of these episodes, and ``l`` is the geodesic for its radius. Starts
  are drawn for the paper's robot; one where another body does not fit, or cannot reach the
  goal, is drawn again from the episode's own generator (at most ``MAX_REDRAWS`` times), so the
  starts stay seeded, and the redraws are counted (``last_redrawn``).

Bounds
------
At most ``max_live`` (10,000) episodes are held. Finished episodes are kept ``keep_finished_s``
(600 s) for their records, then dropped. When a reset would exceed the cap, finished episodes
go first (oldest finished first), then the least recently stepped unfinished ones (abandoned
by their clients). A reset larger than the cap itself is refused (``TableFull``). Resetting an
id that exists replaces that episode. Stepping a dropped episode raises ``EpisodeNotFound``.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from protocol.actions import NUM_ACTIONS
from services.core import geodesic, motion
from services.core.body import PAPER, Body, apply_actions, disk_fits, safe_mask
from services.core.geodesic import StartSampler
from services.core.grid import Workspace

MAX_LIVE = 10_000
KEEP_FINISHED_S = 600.0
MAX_REDRAWS = 1000
"""draws per start at most for a body other than the paper's"""
MAX_SAMPLERS = 8
"""start-distance ranges whose candidate cells a table keeps (the workspace's own and a few trainers')"""


class EpisodeError(Exception):
    """Base of the named errors a handler turns into an ``ErrorReply``."""


class EpisodeNotFound(EpisodeError, LookupError):
    """No episode with this id (never created, replaced or dropped)."""


class EpisodeFinished(EpisodeError):
    """The episode ended (success or step limit); reset a new one."""


class InvalidRequest(EpisodeError, ValueError):
    """A malformed request: bad action, duplicate ids, bad start pose, bad sizes."""


class TableFull(EpisodeError):
    """A reset asks for more episodes than the table may hold at once."""


class StepResult(NamedTuple):
    id: str
    pose: tuple[float, float, float]
    """(x m, y m, psi deg in [0, 360)), world frame."""
    collided: bool
    done: bool
    success: bool
    steps: int
    path_length_m: float
    collisions: int
    safe: tuple[bool, ...]
    """The 13-action safe mask at the new pose (part of every observation, docs/design.md §1)."""


@dataclass
class Episode:
    id: str
    seed: int
    index: int
    rng: np.random.Generator
    start: np.ndarray
    pose: np.ndarray
    step_limit: int
    start_distance_m: float
    """Geodesic distance from the start to the goal (the shortest path ``l`` of SPL)."""
    steps: int = 0
    path_length_m: float = 0.0
    collisions: int = 0
    done: bool = False
    success: bool = False
    finished_at: float | None = None
    trajectory: list = field(default_factory=list)
    """Poses after every step (the start is ``start``), for trajectory pictures."""
    body: Body = PAPER
    """what moves and collides: services/core/body.py"""
    robot: str = "paper"
    """the robot profile's name (services/sim/robot.py)"""
    memory: np.ndarray | None = None
    """the cells its sensor has shown this episode, for a robot that keeps a rolling map (services/sim/rolling.py)"""

    def record(self, ws: Workspace, field_: np.ndarray) -> dict:
        """The evaluation record read by ``services.evaluate.metrics.summarise``."""
        return {
            "id": self.id,
            "success": self.success,
            "shortest_path_m": self.start_distance_m,
            "path_length_m": self.path_length_m,
            "final_distance_m": float(geodesic.geodesic_distance(ws, field_, self.pose)[0]),
            "collisions": self.collisions,
            "steps": self.steps,
        }


class EpisodeTable:
    """Live episodes by id for one workspace (see the module docstring)."""

    def __init__(self, ws: Workspace, field: np.ndarray, max_live: int = MAX_LIVE,
                 keep_finished_s: float = KEEP_FINISHED_S, clock: Callable[[], float] = time.monotonic,
                 keep_trajectory: bool = True, field_for: Callable[[float], np.ndarray] | None = None):
        self.ws = ws
        self.field = field
        self.field_for = field_for or (lambda radius_m: geodesic.distance_field(ws, radius_m=radius_m))
        """the distance field of a body's radius (``field`` is the paper's)"""
        self.last_redrawn = 0
        """starts drawn again by the last reset (module docstring)"""
        self.max_live = int(max_live)
        self.keep_finished_s = float(keep_finished_s)
        self.clock = clock
        self.keep_trajectory = keep_trajectory
        self.episodes: OrderedDict[str, Episode] = OrderedDict()  # least recently touched first
        self._samplers: dict[tuple[float, float], StartSampler] = {}

    def __len__(self) -> int:
        return len(self.episodes)

    def __contains__(self, episode_id: str) -> bool:
        return episode_id in self.episodes

    def get(self, episode_id: str) -> Episode:
        try:
            return self.episodes[episode_id]
        except KeyError:
            raise EpisodeNotFound(f"no episode {episode_id!r} in workspace {self.ws.name!r}") from None

    def _sampler(self, dist_range) -> StartSampler:
        key = tuple(float(v) for v in (self.ws.start_distance if dist_range is None else dist_range))
        if key not in self._samplers:
            if len(self._samplers) >= MAX_SAMPLERS:  # a client's ranges must not grow the table without bound
                del self._samplers[next(iter(self._samplers))]
            self._samplers[key] = StartSampler(self.ws, self.field, key)
        return self._samplers[key]

    def purge(self) -> int:
        """Drop finished episodes older than ``keep_finished_s``; returns how many."""
        now = self.clock()
        old = [k for k, e in self.episodes.items()
               if e.finished_at is not None and now - e.finished_at > self.keep_finished_s]
        for k in old:
            del self.episodes[k]
        return len(old)

    def _make_room(self, incoming: Sequence[str]) -> None:
        self.purge()
        incoming_set = set(incoming)
        replaced = sum(1 for k in incoming_set if k in self.episodes)
        excess = len(self.episodes) - replaced + len(incoming_set) - self.max_live
        if excess <= 0:
            return
        finished = sorted((e.finished_at, k) for k, e in self.episodes.items()
                          if e.finished_at is not None and k not in incoming_set)
        victims = [k for _, k in finished[:excess]]
        if len(victims) < excess:
            live = [k for k, e in self.episodes.items() if e.finished_at is None and k not in incoming_set]
            victims += live[: excess - len(victims)]
        for k in victims:
            del self.episodes[k]

    def body_field(self, body: Body) -> np.ndarray:
        """The distance field for this body's radius."""
        return self.field if body.radius_m == PAPER.radius_m else self.field_for(body.radius_m)

    def reset(self, n: int, seed: int, step_limit: int, start=None,
              dist_range: tuple[float, float] | None = None, tag: str | None = None, first: int = 0,
              body: Body = PAPER, robot: str = "paper") -> list[Episode]:
        """Start ``n`` episodes ``f"{seed}-{k}"`` (``f"{tag}-{seed}-{k}"`` with a tag), k = first..first+n-1
        (episode k is the same whatever ``first`` and ``n`` are: replicas start parts of one set).

        ``start``: None (random, per-episode generator), one pose (x m, y m, psi deg) for all,
        or n poses. A given start must be a pose where the body's disk fits.
        """
        n, seed, step_limit = int(n), int(seed), int(step_limit)
        if n < 1:
            raise InvalidRequest(f"n must be >= 1, got {n}")
        if n > self.max_live:
            raise TableFull(f"reset of {n} episodes exceeds the table's cap of {self.max_live}")
        if step_limit < 1:
            raise InvalidRequest(f"step_limit must be >= 1, got {step_limit}")
        first = int(first)
        if first < 0:
            raise InvalidRequest(f"first must be >= 0, got {first}")
        index = range(first, first + n)
        rngs = [np.random.default_rng(np.random.SeedSequence([seed & (2**63 - 1), k])) for k in index]
        field = self.body_field(body)
        self.last_redrawn = 0
        if start is None:
            sampler = self._sampler(dist_range)
            try:
                starts = np.concatenate([self._draw(sampler, g, body, field) for g in rngs])
            except RuntimeError as exc:  # a range so thin that the bounded draw found too few starts
                raise InvalidRequest(str(exc)) from None
        else:
            starts = np.asarray(start, dtype=np.float64)
            if starts.shape == (3,):
                starts = np.tile(starts, (n, 1))
            if starts.shape != (n, 3):
                raise InvalidRequest(f"start must be one pose (3,) or {n} poses ({n}, 3), got {starts.shape}")
            if not np.isfinite(starts).all():
                raise InvalidRequest("start poses must be finite")
            bad = np.flatnonzero(~disk_fits(self.ws, body, starts[:, 0], starts[:, 1]))
            if bad.size:
                raise InvalidRequest(f"the robot's disk does not fit at start {starts[bad[0]].tolist()}")
            starts = starts.copy()
            starts[:, 2] = motion.normalise_deg(starts[:, 2])
        dists = geodesic.geodesic_distance(self.ws, field, starts)
        # a tag keeps two clients that use the same seed from replacing each other's episodes;
        # the generator depends on (seed, k) alone, so a tag changes ids, not trajectories
        ids = [f"{tag}-{seed}-{k}" if tag else f"{seed}-{k}" for k in index]
        self._make_room(ids)
        out = []
        for k, (eid, g) in enumerate(zip(ids, rngs)):
            ep = Episode(id=eid, seed=seed, index=first + k, rng=g, start=starts[k].copy(), pose=starts[k].copy(),
                         step_limit=step_limit, start_distance_m=float(dists[k]), body=body, robot=robot)
            self.episodes.pop(eid, None)
            self.episodes[eid] = ep
            out.append(ep)
        return out

    def _draw(self, sampler: StartSampler, g: np.random.Generator, body: Body, field: np.ndarray) -> np.ndarray:
        """One start (1, 3) from the episode's generator, drawn again while ``body`` does not fit or
        cannot reach the goal from it (never for the paper's body, whose sampler guarantees both)."""
        pose = sampler.sample(1, g)
        if body.is_paper:
            return pose
        for _ in range(MAX_REDRAWS):
            if disk_fits(self.ws, body, pose[:, 0], pose[:, 1])[0] and np.isfinite(geodesic.geodesic_distance(self.ws, field, pose)[0]):
                return pose
            self.last_redrawn += 1
            pose = sampler.sample(1, g)
        raise InvalidRequest(f"no start in {self.ws.name!r} fits a body of radius {body.radius_m:g} m and reaches the goal "
                             f"within {MAX_REDRAWS} draws")

    def step(self, ids: Sequence[str], actions: Sequence[int]) -> list[StepResult]:
        """Apply one action to each episode (batched). Nothing moves if any request is bad."""
        ids = list(ids)
        acts = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(ids) != acts.size:
            raise InvalidRequest(f"{len(ids)} episode ids but {acts.size} actions")
        if len(set(ids)) != len(ids):
            raise InvalidRequest("an episode id appears twice in one step")
        if acts.size and (acts.min() < 0 or acts.max() >= NUM_ACTIONS):
            raise InvalidRequest(f"actions must be in 0..{NUM_ACTIONS - 1}, got {acts.tolist()}")
        eps = [self.get(i) for i in ids]
        for e in eps:
            if e.done:
                raise EpisodeFinished(f"episode {e.id!r} is finished (success={e.success}, steps={e.steps})")
        if not eps:
            return []
        body = eps[0].body
        if any(e.body != body for e in eps):
            raise InvalidRequest("the episodes of one step must share one robot (they were reset with different ones)")
        poses = np.stack([e.pose for e in eps])
        new, collided = apply_actions(self.ws, body, poses, acts, [e.rng for e in eps])
        moved = np.hypot(new[:, 0] - poses[:, 0], new[:, 1] - poses[:, 1])
        hit = np.hypot(new[:, 0] - self.ws.goal[0], new[:, 1] - self.ws.goal[1]) <= motion.SUCCESS_RADIUS_M
        safe = safe_mask(self.ws, body, new)
        now = self.clock()
        out = []
        for j, e in enumerate(eps):
            e.pose = new[j].copy()
            e.steps += 1
            e.path_length_m += float(moved[j])
            e.collisions += int(collided[j])
            if self.keep_trajectory:
                e.trajectory.append(e.pose)
            e.success = bool(hit[j])
            e.done = e.success or e.steps >= e.step_limit
            if e.done:
                e.finished_at = now
            self.episodes.move_to_end(e.id)
            out.append(StepResult(e.id, (float(e.pose[0]), float(e.pose[1]), float(e.pose[2])), bool(collided[j]),
                                  e.done, e.success, e.steps, e.path_length_m, e.collisions,
                                  tuple(bool(v) for v in safe[j])))
        return out

    def drop(self, ids: Sequence[str]) -> int:
        """Forget episodes (unknown ids are ignored); returns how many were dropped."""
        return sum(self.episodes.pop(i, None) is not None for i in ids)

    def records(self, ids: Sequence[str] | None = None) -> list[dict]:
        """Evaluation records (``Episode.record``) of the given or all held episodes."""
        eps = self.episodes.values() if ids is None else [self.get(i) for i in ids]
        return [e.record(self.ws, self.body_field(e.body)) for e in eps]
