"""Run test episodes of any planner through the mesh and score them (docs/design.md §8).

A planner is anything with ``act(states, observations) -> list[int]`` (a ``Planner``): the
random planner, the oracle, the teacher, the student and any foreign student are scored by the
same ``evaluate`` function, on the same seeded starts: one reset of ``episodes`` episodes (ids
``eval.{planner}.{pid}-{seed}-{k}``: the starts depend on the seed alone, the tag keeps concurrent
evaluations apart), 50 steps, success within 0.25 m of the goal.

Episodes are stepped in batches of at most ``batch`` (by default as many as keep a batch's
images under 4 MiB, at most 256: 224 x 224 first-person images of 500 episodes would not fit
in one 64 MiB message). The result does not depend on the batch: every episode draws from its
own generator, and batches are asked in episode order within a step, so that even the random
planner's single generator draws in the same order. A planner that fails on the mesh raises
``PlannerFailed``, which names the planner, its key and the step, with the code the evaluator
answers: ``not_ready`` when nothing serves its key or it answers an ErrorReply, ``bad_planner``
when it misbehaves (protocol/evaluate.py): no answer within its per-call deadline (``timeout``),
a reply that does not decode, or other than one action in 0..12 per episode asked about. A planner
on the mesh is asked with ``ask_first`` (services/mesh/first_reply.py): its first reply to a query
counts; later ones are ignored, counted in its ``ignored_replies`` and logged.

Faults: a simulator or oracle that goes away is waited for (services/mesh/retry.py), and the
episodes of a restarted simulator are re-created with the same seed and actions
(services/mesh/replay.py): a run disturbed that way scores exactly as an undisturbed one.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from protocol import keys
from protocol.common import NUM_ACTIONS, NDArray, Pose
from protocol.limits import PLANNER_CALL_TIMEOUT_S
from protocol.oracle import BestActionRequest, DistanceRequest
from protocol.sim import (
    EpisodeState,
    Observations,
    ObserveSpec,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from protocol.student import StudentActRequest
from protocol.teacher import ActRequest
from services.core.draws import episode_draws
from services.evaluate.metrics import summarise
from services.mesh.first_reply import BadReply, ask_first
from services.mesh.replicas import SpreadEpisodes
from services.mesh.retry import ServiceLost, retrying, service_label
from services.mesh.runtime import NoReply, RemoteError, ask

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

NO_IMAGES = ObserveSpec(fpv=False, local_map=False)

STUDENT_SALT = 31
"""keys the uniform draws that the evaluator hands a student (services/core/draws.py)"""
TEACHER_SALT = 37
"""keys those it hands the teacher (never the student's: the two planners do not share draws)"""

MAX_BATCH = 256
"""episodes per step call at most (the simulator takes 1024; 256 is as fast here, bench_sim.py)"""
MAX_BATCH_BYTES = 4 * 1024 * 1024
"""images per step call at most, bytes: 256 episodes at 64 x 64, 27 at 224 x 224, whose VGG16
embedding on a CPU must stay well inside the teacher's 30 s wait for the embedding service (a
message carries at most 64 MiB)"""

STABLE_FIELDS = ("workspace", "planner", "episodes", "success_rate", "success_ci95", "spl", "mean_final_distance_m",
                 "collisions_per_episode", "seed")
"""the fields of ``lmdpgn eval --json`` that scripts may rely on (README, "Scores for scripts")"""
JSON_FIELDS = STABLE_FIELDS + ("step_limit", "picture")
"""every field of ``lmdpgn eval --json``, in order"""


class Planner(Protocol):
    name: str
    observe: ObserveSpec
    """what the planner needs rendered"""

    def act(self, states: list[EpisodeState], obs: Observations, index: list[int]) -> list[int]:
        """Actions (robot frame, 0..12) for ``states``, which are ``obs.states[index]``."""
        ...


_late_lock = threading.Lock()


def ask_planner(planner, endpoint: keys.Endpoint, request, states: list[EpisodeState], **params: str):
    """``planner``'s answer to ``request`` (``ask_first``: the first reply, within ``planner.timeout``
    s); a later reply to the same query is counted in ``planner.ignored_replies`` and logged once."""
    step = states[0].step + 1 if states else 0

    def late() -> None:
        with _late_lock:
            planner.ignored_replies += 1
            first = planner.ignored_replies == 1
        if first:
            log.warning("planner %s answered more than once to one query on %s at step %d; the first reply counts, "
                        "later ones are ignored (counted in ScoreReply.ignored_replies)", planner.name, planner.key, step)

    return ask_first(planner.session, endpoint, request, timeout=planner.timeout, prefix=planner.prefix, on_late=late,
                     **params)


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
    timeout: float = 30.0
    """seconds to wait for each answer"""
    ignored_replies: int = 0
    """replies after the first to one query (the first counts)"""

    @property
    def key(self) -> str:
        """where it answers, without the prefix"""
        return keys.ORACLE_BEST_ACTION.template.format(workspace=self.workspace)

    robot: str = "paper"
    """the robot profile it plans for (ScoreRequest.robot)"""

    def act(self, states, obs, index):
        req = BestActionRequest(poses=[s.pose for s in states], robot=self.robot)
        return ask_planner(self, keys.ORACLE_BEST_ACTION, req, states, workspace=self.workspace).actions


@dataclass
class TeacherPlanner:
    """The NNQL teacher's action from first-person images (``teacher/{ws}/act``): drawn at its own
    temperature with draws derived from each episode and step, so that a score does not depend on
    batching or retries; ``temperature`` 0 asks for the greedy one (the paper's)."""

    session: object
    workspace: str
    prefix: str | None = None
    fpv_size: int = 64
    name: str = "teacher"
    observe: ObserveSpec = field(default=None)  # type: ignore[assignment]
    timeout: float = PLANNER_CALL_TIMEOUT_S
    """seconds to wait for each answer"""
    ignored_replies: int = 0
    """replies after the first to one query (the first counts)"""
    temperature: float | None = None
    """the teacher's acting temperature (ActRequest); None: its own"""

    def __post_init__(self):
        if self.observe is None:
            self.observe = ObserveSpec(fpv=True, fpv_size=self.fpv_size, local_map=False)

    @property
    def key(self) -> str:
        return keys.TEACHER_ACT.template.format(workspace=self.workspace)

    def act(self, states, obs, index):
        safe = np.array([s.safe for s in states], dtype=bool)
        draws = episode_draws([s.episode for s in states], [s.step for s in states], salt=TEACHER_SALT)
        req = ActRequest(images=obs.fpv, safe=NDArray.of(safe), temperature=self.temperature, draws=NDArray.of(draws))
        return ask_planner(self, keys.TEACHER_ACT, req, states, workspace=self.workspace).actions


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
    timeout: float = PLANNER_CALL_TIMEOUT_S
    """seconds to wait for each answer"""
    ignored_replies: int = 0
    """replies after the first to one query (the first counts)"""
    temperature: float | None = None
    """the student's acting temperature (StudentActRequest); None: its own"""
    last_probs: NDArray | None = field(default=None, repr=False)
    """the last reply's ``probs`` (N, 13) for the states of the last ``act``, or None: what a recording shows"""

    def __post_init__(self):
        self.name = self.name or f"student:{self.student}"
        if self.observe is None:
            self.observe = ObserveSpec(fpv=False, local_map=True, local_map_size=self.local_map_size)

    @property
    def key(self) -> str:
        return keys.STUDENT_ACT.template.format(name=self.student, workspace=self.workspace)

    def act(self, states, obs, index):
        safe = np.array([s.safe for s in states], dtype=bool)
        # a student that draws its actions draws them from these: the same episodes act alike on every run
        draws = episode_draws([s.episode for s in states], [s.step for s in states], salt=STUDENT_SALT)
        req = StudentActRequest(local_maps=obs.local_map, safe=NDArray.of(safe), temperature=self.temperature,
                                draws=NDArray.of(draws))
        reply = ask_planner(self, keys.STUDENT_ACT, req, states, name=self.student, workspace=self.workspace)
        self.last_probs = reply.probs  # a reference, not a copy: read only by a recorder (run_episodes' recorder=)
        return reply.actions


@dataclass
class PpoPlanner:
    """A PPO baseline (services/ppo) run in this process, batched: its most probable safe action
    from the observation it was trained on (``{data_dir}/models/{ws}/ppo-{ppo}.zip``)."""

    workspace: str
    ppo: str
    data_dir: str = "data"
    name: str = ""
    observe: ObserveSpec = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        from services.ppo.policy import PpoPolicy

        self.policy = PpoPolicy(self.data_dir, self.workspace, self.ppo)  # PolicyError (a ValueError) if absent
        self.name = self.name or f"ppo:{self.ppo}"
        seen = self.policy.observation
        self.observe = ObserveSpec(fpv=seen in ("fpv", "both"), fpv_size=self.policy.fpv_size,
                                   local_map=seen in ("local_map", "both"), local_map_size=self.policy.local_map_size)

    @property
    def key(self) -> str:
        """where it lives: its file"""
        return str(self.policy.path)

    def act(self, states, obs, index):
        def raw(img):
            return None if img is None else img.array.to_numpy()
        safe = np.array([s.safe for s in states], dtype=bool)
        return self.policy.act(raw(obs.fpv), raw(obs.local_map), safe).tolist()


PLANNERS = "random, oracle, teacher, student:NAME or ppo:NAME"


def make_planner(text: str, session, workspace: str, prefix: str | None = None, seed: int = 0, fpv_size: int = 64,
                 timeout: float = 60.0, data_dir: str = "data", robot: str = "paper") -> Planner:
    """The planner a name stands for: ``random`` (seeded by ``seed``), ``oracle``, ``teacher`` (first-person
    images of ``fpv_size`` pixels), ``student:NAME`` (any student on the mesh) or ``ppo:NAME`` (a PPO
    model in ``data_dir``, run here). ValueError for any other, or for a PPO model that is not there."""
    if text.startswith("ppo:"):
        name = text.split(":", 1)[1]
        keys.check_param("ppo name", name)
        return PpoPlanner(workspace, name, data_dir)
    if text == "random":
        return RandomPlanner(seed=seed)
    if text == "oracle":
        return OraclePlanner(session, workspace, prefix, timeout=timeout, robot=robot)
    if text == "teacher":
        return TeacherPlanner(session, workspace, prefix, fpv_size=fpv_size, timeout=timeout)
    if text.startswith("student:"):
        name = text.split(":", 1)[1]
        keys.check_param("student name", name)
        return StudentPlanner(session, workspace, name, prefix, timeout=timeout)
    raise ValueError(f"planner {text!r} is not one of {PLANNERS}")


def fit_robot(planner: Planner, info, robot: str) -> None:
    """Check that the simulator (its ``InfoReply``) ships ``robot`` (ValueError, one sentence, if
    not) and size the planner's local maps by the robot's sensor where it fixes their size, so
    that batches stay under ``MAX_BATCH_BYTES`` (the simulator renders the sensor's size anyway)."""
    if robot == "paper":
        return
    robots = {r.name: r for r in info.robots}
    if robot not in robots:
        raise ValueError(f"robot {robot!r} is not one the simulator of {info.workspace!r} ships: {', '.join(sorted(robots)) or 'paper'}")
    size = robots[robot].local_map_size
    if size and planner.observe.local_map:
        planner.observe = planner.observe.model_copy(update={"local_map_size": size})


class PlannerFailed(RuntimeError):
    """A planner gave no usable answer in the middle of a run, after ``steps`` steps.

    ``code`` is what the evaluator answers: ``not_ready`` (nothing serves the planner's key, or it
    answered an ErrorReply: ``cause``) or ``bad_planner`` (``cause`` says how it misbehaved). The
    message is one sentence naming the planner, its key and the step.
    """

    def __init__(self, planner: Planner, steps: int, step_limit: int, cause: Exception | str, code: str = "not_ready"):
        key = getattr(planner, "key", "its key")
        if code == "bad_planner":
            text = f"planner {planner.name} on {key} at step {steps + 1} of {step_limit}: {cause}"
        else:
            verb = "failed" if isinstance(cause, RemoteError) else "stopped answering"
            text = f"planner {planner.name} {verb} on {key} after {steps} of {step_limit} steps: {cause}"
        super().__init__(text)
        self.planner = planner.name
        self.steps = steps
        self.cause = cause
        self.code = code

    @classmethod
    def of(cls, planner: Planner, steps: int, step_limit: int, exc: Exception) -> PlannerFailed:
        """The failure that a planner's exception on the mesh stands for."""
        if isinstance(exc, BadReply):
            return cls(planner, steps, step_limit, str(exc), "bad_planner")
        if isinstance(exc, NoReply) and exc.reason == "timeout":
            return cls(planner, steps, step_limit, f"it did not answer within its deadline of {getattr(planner, 'timeout', 0):g} s "
                       f"(ScoreRequest.planner_timeout_s, at most {PLANNER_CALL_TIMEOUT_S:g} s)", "bad_planner")
        return cls(planner, steps, step_limit, exc)


def action_problem(actions, episodes: list[str]) -> str | None:
    """What is wrong with a planner's ``actions`` for ``episodes`` (one action in 0..12 each, robot
    frame), as a phrase; None when nothing is."""
    if not isinstance(actions, (list, tuple)):
        return f"it answered {type(actions).__name__} instead of a list of actions"
    if len(actions) != len(episodes):
        return (f"it answered {len(actions)} actions for the {len(episodes)} episodes it was asked about "
                f"(one action in 0..{NUM_ACTIONS - 1} per episode)")
    for a, episode in zip(actions, episodes):
        if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
            return f"it answered {a!r} for episode {episode}, which is not an action (an integer in 0..{NUM_ACTIONS - 1})"
        if not 0 <= a < NUM_ACTIONS:
            return f"it answered action {a} for episode {episode}, outside 0..{NUM_ACTIONS - 1}"
    return None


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


def distances(session, workspace: str, poses: list[Pose], prefix: str | None = None,
              backoff: tuple[float, ...] | None = None, seen: set[str] | None = None, robot: str = "paper") -> list[float | None]:
    """Geodesic metres to the goal (None where unreachable) for the robot's body, waiting for a
    lost oracle (``seen``: services/mesh/retry.py)."""
    return retrying(lambda: ask(session, keys.ORACLE_DISTANCE, DistanceRequest(poses=poses, robot=robot), timeout=30.0, prefix=prefix,
                                workspace=workspace).distances_m, service_label("oracle", workspace), seen=seen, backoff=backoff)


def _tag(name: str) -> str:
    """An episode-id tag per planner and process: two evaluations at once never share episodes."""
    return f"eval.{re.sub(r'[^A-Za-z0-9_]', '_', name)[:16]}.{os.getpid()}"


def batch_size(observe: ObserveSpec, batch: int | None = None) -> int:
    """Episodes per step call: ``batch`` if given, else as many as keep the images under
    ``MAX_BATCH_BYTES``, at most ``MAX_BATCH``."""
    if batch:
        return max(1, int(batch))
    per_episode = (3 * observe.fpv_size ** 2 if observe.fpv else 0) + (3 * observe.local_map_size ** 2 if observe.local_map else 0)
    return max(1, min(MAX_BATCH, MAX_BATCH_BYTES // max(1, per_episode)))


def _start_batches(sim: SpreadEpisodes, planner: Planner, episodes: int, seed: int, step_limit: int,
                   batch: int, robot: str = "paper") -> list[Observations]:
    """The first observations, one ``Observations`` per batch of episodes in episode order. When
    one batch holds them all the reset renders the images; else the reset renders none and each
    batch's images come from ``sim/{ws}/render`` at its start poses (the same renderer, noise off)."""
    one = episodes <= batch
    obs = sim.reset(ResetRequest(count=episodes, seed=seed, step_limit=step_limit, observe=planner.observe if one else NO_IMAGES,
                                 tag=_tag(planner.name), robot=robot))
    if one:
        return [obs]
    out = []
    needs_images = planner.observe.fpv or planner.observe.local_map
    for lo in range(0, episodes, batch):
        states = obs.states[lo:lo + batch]
        fpv = local_map = None
        if needs_images:
            poses = np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in states], dtype=np.float64)
            r = sim.render(RenderRequest(poses=NDArray.of(poses), observe=planner.observe, robot=robot))
            fpv, local_map = r.fpv, r.local_map
        out.append(Observations(workspace=obs.workspace, states=states, fpv=fpv, local_map=local_map,
                                starts_redrawn=obs.starts_redrawn if lo == 0 else 0))
    return out


def _rows(img, index: list[int]) -> np.ndarray | None:
    """uint8 (len(index), H, W, 3) of an observation's images at ``index`` (a png one decoded)."""
    if img is None:
        return None
    if img.format == "raw":
        return img.array.to_numpy()[index]
    import cv2

    rgb = cv2.imdecode(np.frombuffer(img.png, dtype=np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    return rgb[None][[0] * len(index)]


def _record_step(recorder, planner: Planner, order: dict[str, int], before: Observations, actions, after: Observations) -> None:
    """Hand the recorder one step of the episodes it records: the images each saw where the planner
    sees them (None for a kind it does not: the recorder's ``flush`` renders those), the action, the
    planner's probabilities where it keeps them (``last_probs``) and the pose the step led to."""
    index = [i for i, s in enumerate(before.states) if recorder.wants(order[s.episode])]
    if not index:
        return
    fpv = _rows(before.fpv, index) if planner.observe.fpv else None
    local_map = _rows(before.local_map, index) if planner.observe.local_map else None
    probs = getattr(planner, "last_probs", None)
    probs = None if probs is None else probs.to_numpy()
    moved = {s.episode: s.pose for s in after.states}
    for n, i in enumerate(index):
        s = before.states[i]
        recorder.step(order[s.episode], s, int(actions[i]), moved[s.episode], None if fpv is None else fpv[n],
                      None if local_map is None else local_map[n], None if probs is None else probs[i])


RECORD_FLUSH_STEPS = 10
"""simulator steps between the recorder's renders of the images a planner does not see: one render
call per this many steps instead of one per step (benchmarks/timings/bench_record.py)"""


def run_episodes(session, workspace: str, planner: Planner, episodes: int, seed: int, step_limit: int = 50,
                 prefix: str | None = None, progress=None, batch: int | None = None,
                 planner_backoff: tuple[float, ...] = (), backoff: tuple[float, ...] | None = None,
                 robot: str = "paper", stats: dict | None = None, recorder=None) -> list[dict]:
    """Run ``episodes`` test episodes, stepped in batches of ``batch_size(planner.observe, batch)``;
    return one record per episode in episode order (see metrics.py).

    A lost simulator or oracle is waited for with ``backoff`` (services/mesh/retry.py); a restarted
    simulator's episodes are re-created with the same seed and actions (services/mesh/replay.py),
    so that the records equal an undisturbed run's. A planner that does not answer is waited for
    with ``planner_backoff`` (none by default: the evaluator scores what answers), then raises
    ``PlannerFailed``; a simulator or oracle lost through the whole back-off raises ``ServiceLost``.
    ``robot`` runs the episodes (ResetRequest.robot); ``stats`` gets ``starts_redrawn``.

    ``recorder`` (services/record/recorder.py ``EpisodeRecorder``, or anything with its hooks)
    gets every step of the episodes it ``wants`` (its first ``episodes``), with both images: the
    planner's own observation where it has them, else ``sim/{ws}/render`` at those poses with the
    same robot, asked by the recorder's ``flush`` every ``RECORD_FLUSH_STEPS`` steps (only the
    recorded episodes pay for it). Without one nothing here changes, and the records are the same
    with and without it (tests/mesh/test_recording.py).
    """
    size = batch_size(planner.observe, batch)
    seen: set[str] = set()
    sim = SpreadEpisodes(session, workspace, prefix, timeout=60.0, backoff=backoff, seen=seen)
    batches = _start_batches(sim, planner, episodes, seed, step_limit, size, robot)
    if stats is not None:
        stats["starts_redrawn"] = sum(b.starts_redrawn for b in batches)
    starts = [s.pose for b in batches for s in b.states]
    if recorder is not None:
        recorder.begin(planner.name, seed, step_limit, robot, planner.observe)
        order = {s.episode: k for k, s in enumerate(s for b in batches for s in b.states)}

        def render(poses: np.ndarray, observe: ObserveSpec):
            r = sim.render(RenderRequest(poses=NDArray.of(poses), observe=observe, robot=robot))
            return (None if r.fpv is None else r.fpv.array.to_numpy()), (None if r.local_map is None else r.local_map.array.to_numpy())
    shortest = distances(session, workspace, starts, prefix, backoff, seen, robot)
    final: dict[str, EpisodeState] = {}
    trajectories = {s.episode: [s.pose] for b in batches for s in b.states}
    for t in range(step_limit):
        stepped = False
        for j, obs in enumerate(batches):
            live = [i for i, s in enumerate(obs.states) if not s.done]
            for s in obs.states:
                if s.done:
                    final[s.episode] = s
            if not live:
                continue
            sub = _subset(obs, live)
            try:
                actions = retrying(lambda sub=sub, live=live: planner.act(sub.states, sub, live), f"planner {planner.name}",
                                   seen=seen, backoff=planner_backoff)
            except (NoReply, RemoteError, BadReply) as exc:
                raise PlannerFailed.of(planner, t, step_limit, exc.cause if isinstance(exc, ServiceLost) else exc) from None
            episode_ids = [s.episode for s in sub.states]
            problem = action_problem(actions, episode_ids)
            if problem:  # checked here, where the answer arrives, so that the simulator is asked only valid steps
                raise PlannerFailed(planner, t, step_limit, problem, "bad_planner")
            obs = sim.step(StepRequest(episodes=episode_ids, actions=[int(a) for a in actions], observe=planner.observe))
            if recorder is not None:
                _record_step(recorder, planner, order, sub, actions, obs)
            batches[j] = obs
            stepped = True
            for s in obs.states:
                trajectories[s.episode].append(s.pose)
        if not stepped:
            break
        if recorder is not None and (t + 1) % RECORD_FLUSH_STEPS == 0:
            recorder.flush(render)
        if progress is not None:
            progress(1)
    for obs in batches:
        for s in obs.states:
            final[s.episode] = s
    ordered = [final[e] for e in trajectories]
    end_d = distances(session, workspace, [s.pose for s in ordered], prefix, backoff, seen, robot)
    records = []
    for s, l_m, d_m in zip(ordered, shortest, end_d):
        records.append({
            "id": s.episode, "success": s.success, "shortest_path_m": float(l_m if l_m is not None else np.inf),
            "path_length_m": s.path_length_m, "final_distance_m": float(d_m if d_m is not None else np.inf),
            "collisions": s.collisions, "steps": s.step,
            "trajectory": [(p.x, p.y, p.psi) for p in trajectories[s.episode]],
        })
    if recorder is not None:
        recorder.flush(render)
        for k, r in enumerate(records):
            if recorder.wants(k):
                recorder.end(k, r)
    return records


def evaluate(session, workspace: str, planner: Planner, episodes: int, seed: int, step_limit: int = 50,
             prefix: str | None = None, progress=None, batch: int | None = None,
             planner_backoff: tuple[float, ...] = (), backoff: tuple[float, ...] | None = None,
             robot: str = "paper", recorder=None) -> tuple[dict, list[dict]]:
    """Score a planner: the summary dict (the JSON of ``lmdpgn eval``) and the records (waiting
    for lost services as ``run_episodes`` says; ``recorder`` records the first episodes, as there)."""
    stats: dict = {}
    records = run_episodes(session, workspace, planner, episodes, seed, step_limit, prefix, progress, batch,
                           planner_backoff, backoff, robot, stats, recorder)
    summary = {"workspace": workspace, "planner": planner.name, **summarise(records), "seed": seed, "step_limit": step_limit,
               "robot": robot, "starts_redrawn": stats.get("starts_redrawn", 0)}
    return summary, records
