"""Run test episodes of any planner through the mesh and score them (DESIGN section 8).

A planner is anything with ``act(states, observations) -> list[int]`` (a ``Planner``): the
random planner, the oracle, and later the teacher, the student and any foreign student are
scored by the same ``evaluate`` function, on the same seeded starts. Episodes run in one batch
of ``episodes`` resets (ids ``eval.{planner}.{pid}-{seed}-{k}``: the starts depend on the seed
alone, the tag keeps concurrent evaluations apart), 50 steps, success within 0.25 m of the goal.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from protocol import keys
from protocol.common import NDArray, Pose
from protocol.oracle import BestActionRequest, DistanceRequest
from protocol.sim import (
    EpisodeState,
    Observations,
    ObserveSpec,
    ResetRequest,
    StepRequest,
)
from protocol.student import StudentActRequest
from protocol.teacher import ActRequest
from services.evaluate.metrics import summarise
from services.mesh.runtime import ask

NO_IMAGES = ObserveSpec(fpv=False, local_map=False)


class Planner(Protocol):
    name: str
    observe: ObserveSpec
    """what the planner needs rendered"""

    def act(self, states: list[EpisodeState], obs: Observations, index: list[int]) -> list[int]:
        """Actions (robot frame, 0..12) for ``states``, which are ``obs.states[index]``."""
        ...


@dataclass
class RandomPlanner:
    """Uniform over the safe actions (theta_o included when safe)."""

    seed: int = 0
    name: str = "random"
    observe: ObserveSpec = field(default_factory=lambda: NO_IMAGES)

    def __post_init__(self):
        self.rng = np.random.default_rng([self.seed, 17])

    def act(self, states, obs, index):
        out = []
        for s in states:
            safe = np.flatnonzero(s.safe)
            out.append(int(self.rng.choice(safe)) if safe.size else 0)
        return out


@dataclass
class OraclePlanner:
    """The oracle's best action, asked over the mesh (the upper bound of every table)."""

    session: object
    workspace: str
    prefix: str | None = None
    name: str = "oracle"
    observe: ObserveSpec = field(default_factory=lambda: NO_IMAGES)

    def act(self, states, obs, index):
        req = BestActionRequest(poses=[s.pose for s in states])
        reply = ask(self.session, keys.ORACLE_BEST_ACTION, req, timeout=30.0, prefix=self.prefix, workspace=self.workspace)
        return reply.actions


@dataclass
class TeacherPlanner:
    """The NNQL teacher's greedy safe action from first-person images (``teacher/{ws}/act``)."""

    session: object
    workspace: str
    prefix: str | None = None
    fpv_size: int = 64
    name: str = "teacher"
    observe: ObserveSpec = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        if self.observe is None:
            self.observe = ObserveSpec(fpv=True, fpv_size=self.fpv_size, local_map=False)

    def act(self, states, obs, index):
        safe = np.array([s.safe for s in states], dtype=bool)
        req = ActRequest(images=obs.fpv, safe=NDArray.of(safe))
        return ask(self.session, keys.TEACHER_ACT, req, timeout=60.0, prefix=self.prefix, workspace=self.workspace).actions


@dataclass
class StudentPlanner:
    """Any student that answers ``student/{name}/{ws}/act`` (ours or a foreign one), from local maps."""

    session: object
    workspace: str
    student: str = "mlp"
    prefix: str | None = None
    local_map_size: int = 51
    name: str = ""
    observe: ObserveSpec = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        self.name = self.name or f"student:{self.student}"
        if self.observe is None:
            self.observe = ObserveSpec(fpv=False, local_map=True, local_map_size=self.local_map_size)

    def act(self, states, obs, index):
        safe = np.array([s.safe for s in states], dtype=bool)
        req = StudentActRequest(local_maps=obs.local_map, safe=NDArray.of(safe))
        return ask(self.session, keys.STUDENT_ACT, req, timeout=60.0, prefix=self.prefix, name=self.student,
                   workspace=self.workspace).actions


def _subset(obs: Observations, index: list[int]) -> Observations:
    """The observations of ``index`` only (images sliced alike)."""
    def cut(img):
        if img is None or img.format != "raw":
            return img
        from protocol.common import Image, NDArray

        return Image(format="raw", array=NDArray.of(img.array.to_numpy()[index]))
    if len(index) == len(obs.states):
        return obs
    return Observations(workspace=obs.workspace, states=[obs.states[i] for i in index], fpv=cut(obs.fpv), local_map=cut(obs.local_map))


def distances(session, workspace: str, poses: list[Pose], prefix: str | None = None) -> list[float | None]:
    return ask(session, keys.ORACLE_DISTANCE, DistanceRequest(poses=poses), timeout=30.0, prefix=prefix, workspace=workspace).distances_m


def _tag(name: str) -> str:
    """An episode-id tag per planner and process: two evaluations at once never share episodes."""
    return f"eval.{re.sub(r'[^A-Za-z0-9_]', '_', name)[:16]}.{os.getpid()}"


def run_episodes(session, workspace: str, planner: Planner, episodes: int, seed: int, step_limit: int = 50,
                 prefix: str | None = None, progress=None) -> list[dict]:
    """Run ``episodes`` test episodes; return one record per episode (see metrics.py)."""
    obs = ask(session, keys.SIM_RESET,
              ResetRequest(count=episodes, seed=seed, step_limit=step_limit, observe=planner.observe, tag=_tag(planner.name)),
              timeout=60.0, prefix=prefix, workspace=workspace)
    starts = [s.pose for s in obs.states]
    shortest = distances(session, workspace, starts, prefix)
    final: dict[str, EpisodeState] = {}
    trajectories = {s.episode: [s.pose] for s in obs.states}
    for _ in range(step_limit):
        live = [i for i, s in enumerate(obs.states) if not s.done]
        for i, s in enumerate(obs.states):
            if s.done:
                final[s.episode] = s
        if not live:
            break
        sub = _subset(obs, live)
        actions = planner.act(sub.states, sub, live)
        obs = ask(session, keys.SIM_STEP, StepRequest(episodes=[s.episode for s in sub.states], actions=actions, observe=planner.observe),
                  timeout=60.0, prefix=prefix, workspace=workspace)
        for s in obs.states:
            trajectories[s.episode].append(s.pose)
        if progress is not None:
            progress(1)
    for s in obs.states:
        final[s.episode] = s
    ordered = [final[e] for e in trajectories]
    end_d = distances(session, workspace, [s.pose for s in ordered], prefix)
    records = []
    for s, l_m, d_m in zip(ordered, shortest, end_d):
        records.append({
            "id": s.episode, "success": s.success, "shortest_path_m": float(l_m if l_m is not None else np.inf),
            "path_length_m": s.path_length_m, "final_distance_m": float(d_m if d_m is not None else np.inf),
            "collisions": s.collisions, "steps": s.step,
            "trajectory": [(p.x, p.y, p.psi) for p in trajectories[s.episode]],
        })
    return records


def evaluate(session, workspace: str, planner: Planner, episodes: int, seed: int, step_limit: int = 50,
             prefix: str | None = None, progress=None) -> tuple[dict, list[dict]]:
    """Score a planner: the summary dict (the JSON of ``lmdpgn eval``) and the records."""
    records = run_episodes(session, workspace, planner, episodes, seed, step_limit, prefix, progress)
    summary = {"workspace": workspace, "planner": planner.name, **summarise(records), "seed": seed, "step_limit": step_limit}
    return summary, records
