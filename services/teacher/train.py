"""Train the NNQL teacher (docs/design.md §5): many 4-step episodes at once, epsilon-greedy over
safe actions, reward the oracle's geodesic progress. One file, top to bottom, as in CleanRL.

The algorithm takes its world as plain callables (a ``TeacherEnv``): ``services/teacher/jobs.py``
backs them by the mesh (``sim/{ws}/reset`` and ``step``, ``embed/{ws}/fpv``, ``oracle/{ws}/reward``),
tests back them by in-process objects, so that the algorithm is tested without a router.

Episodes
--------
``parallel`` episodes start together from the simulator's seeded random starts (round r resets
with ``services/core/seeds.training_reset_seed(seed, r)``, never a test seed), run for at most
``step_limit`` (4) steps, and are stepped in one call per step. The state is the 600-dim FPV reciprocal-rank embedding of the first-person
image. Reaching the goal (0.25 m) is terminal; the step limit is a truncation (the last
transition bootstraps from its next state).

Reward (metres)
---------------
``r = d(before) - d(after)``, the oracle's geodesic progress, plus ``success_bonus`` on the
transition that reaches the goal and minus ``collision_penalty`` on one whose move hit something.
Defaults, and why, in ``Config``.

Exploration
-----------
epsilon-greedy over the safe actions (theta_o included when safe), epsilon linear from
``eps_start`` to ``eps_end`` over the first ``eps_fraction`` of the episodes, then constant. The
number of episodes, and with it the decay, scales with the workspace: ``episodes_per_m2`` times
its free area, clipped to [``min_episodes``, ``max_episodes``], unless ``episodes`` is given.
``goal_share`` of the rounds (none by default) start within one episode's reach of the goal.

Checkpoints
-----------
Every ``checkpoint_s`` seconds, and when told to stop (SIGTERM, SIGINT), the table, the episode
count and the generator's state are written atomically to ``{data_dir}/checkpoints/{ws}/teacher.npz``;
``resume`` goes on from there with the same resets and draws as an undisturbed run. The trained
model goes to ``{data_dir}/models/{ws}/teacher.npz``, where the teacher service reads it.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal, NamedTuple, NotRequired, Protocol, TypedDict

import numpy as np

from protocol import keys
from protocol.actions import NUM_ACTIONS, STEP_M
from services.core.seeds import training_reset_seed
from services.teacher.nnql import NNQL, NNQLConfig, NNQLError

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace to train on (its simulator, oracle and embedding model must be on the mesh)"""
    seed: int = 0
    """seed of the episode starts, of the epsilon-greedy draws and of the simulator's theta_o"""
    episodes: int = 0
    """training episodes; 0: scaled to the workspace (episodes_per_m2 x free area, clipped)"""
    episodes_per_m2: float = 250.0
    """with episodes 0: episodes per square metre of free space (docs/decisions.md)"""
    min_episodes: int = 10_000
    """with episodes 0: at least this many"""
    max_episodes: int = 120_000
    """with episodes 0: at most this many, so that 250 per m^2 hold up to 480 m^2 (about 13 CPU minutes
    through the mesh here; docs/results/real-maps.md measures what the former 40,000 cost)"""
    parallel: int = 128
    """episodes stepped together, one mesh call per step for all of them"""
    step_limit: int = 4
    """steps per training episode (the paper's setup)"""
    goal_share: float = 0.0
    """share of the rounds whose episodes start within ``step_limit`` x 0.5 m (geodesic) of the goal, the
    reach of one training episode; 0: every start from the workspace's range, as the paper. Starts
    drawn over the whole floor land that near the goal at a share that falls as 1 / free area; a
    quarter did not help on average and left more failures at the goal (docs/results/last-half-metre.md)."""
    h: float = 0.2
    """NNQL bandwidth: a state farther than h (L2, embedding units) from every centre is a new centre"""
    k: int = 2
    """NNQL neighbours that vote (2: four blurred places whose best actions differ; docs/decisions.md)"""
    kernel: Literal["gaussian", "uniform"] = "gaussian"
    """NNQL kernel over the k nearest centres"""
    alpha: float = 0.1
    """Q-learning step size"""
    gamma: float = 0.9
    """discount factor"""
    init: Literal["neighbours", "zero"] = "neighbours"
    """a new centre's Q: the vote of its nearest centres, or zeros"""
    eps_start: float = 1.0
    """epsilon at the first episode"""
    eps_end: float = 0.1
    """epsilon after the decay"""
    eps_fraction: float = 0.7
    """fraction of the episodes over which epsilon falls linearly"""
    success_bonus: float = 1.0
    """reward added on reaching the goal, metres of progress"""
    collision_penalty: float = 0.0
    """reward subtracted when a move hits something (planners choose safe actions only, so
    only theta_o's drawn heading can collide)"""
    fpv_size: int = 64
    """side of the first-person images asked from the simulator, pixels"""
    checkpoint_s: float = 60.0
    """seconds between checkpoints"""
    data_dir: str = "data"
    """models/{ws}/teacher.npz, checkpoints/{ws}/teacher.npz and runs/{run}/ go here"""
    threads: int = 1
    """torch CPU threads of the nearest-neighbour search (the embedding service needs the other core)"""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "seed": (0, 2**63 - 1), "episodes": (0, 10_000_000), "episodes_per_m2": (0, 100_000),
        "min_episodes": (1, 10_000_000), "max_episodes": (1, 10_000_000), "parallel": (1, 1024), "step_limit": (1, 10_000),
        "goal_share": (0, 1),
        "h": (1e-6, 100), "k": (1, 64), "alpha": (0, 1), "gamma": (0, 1), "eps_start": (0, 1), "eps_end": (0, 1),
        "eps_fraction": (0, 1), "success_bonus": (-100, 100), "collision_penalty": (-100, 100), "fpv_size": (16, 224),
        "checkpoint_s": (0.1, 86_400), "threads": (1, 256)}
    """the range of each number on the command line (services/core/configs.py); parallel and
    step_limit are what one reset of the simulator takes, fpv_size what it renders"""

    def nnql(self) -> NNQLConfig:
        return NNQLConfig(h=self.h, k=self.k, kernel=self.kernel, alpha=self.alpha, gamma=self.gamma, init=self.init)

    @property
    def model_path(self) -> Path:
        return teacher_path(self.data_dir, self.workspace)

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.data_dir) / "checkpoints" / self.workspace / "teacher.npz"


def teacher_path(data_dir: str | Path, workspace: str) -> Path:
    """The trained teacher of a workspace: ``{data_dir}/models/{workspace}/teacher.npz``; a workspace
    that cannot go into a key raises ``KeyParamError`` (no path from an unchecked wire value)."""
    return Path(data_dir) / "models" / keys.check_param("workspace", workspace) / "teacher.npz"


class Batch(NamedTuple):
    """Episode states after a reset or a step, in request order."""

    ids: list[str]
    poses: np.ndarray
    """float64 (N, 3): x m, y m, psi deg, world frame"""
    safe: np.ndarray
    """bool (N, 13), robot frame"""
    done: np.ndarray
    success: np.ndarray
    collided: np.ndarray
    fpv: np.ndarray
    """uint8 (N, S, S, 3) first-person images"""


class TeacherEnv(Protocol):
    """What the trainer needs from the world; the mesh gives it in jobs.py."""

    free_area_m2: float
    embedding_model: str
    """run name of the FPV embedding the states come from (stored in the teacher's metadata)"""

    def reset(self, n: int, seed: int, step_limit: int, fpv_size: int,
              start_distance: tuple[float, float] | None = None) -> Batch: ...
    def step(self, ids: list[str], actions: np.ndarray, fpv_size: int) -> Batch: ...
    def embed(self, images: np.ndarray) -> np.ndarray: ...
    def reward(self, before: np.ndarray, after: np.ndarray) -> np.ndarray: ...


def planned_episodes(config: Config, free_area_m2: float) -> int:
    """The episodes of a run: ``config.episodes``, else scaled to the free area, in whole rounds."""
    if config.episodes:
        return int(math.ceil(config.episodes / config.parallel) * config.parallel)
    n = int(np.clip(round(config.episodes_per_m2 * free_area_m2), config.min_episodes, config.max_episodes))
    rounds = min(math.ceil(n / config.parallel), max(1, config.max_episodes // config.parallel))  # never past max_episodes
    return int(rounds * config.parallel)


def goal_round(config: Config, round_index: int) -> bool:
    """Whether round ``round_index`` starts near the goal: ``goal_share`` of the rounds, spread evenly."""
    share = config.goal_share
    return math.floor((round_index + 1) * share) > math.floor(round_index * share)


def epsilon(config: Config, episodes_done: int, total: int) -> float:
    """Linear from eps_start to eps_end over the first eps_fraction of ``total`` episodes."""
    span = max(1.0, config.eps_fraction * total)
    return float(max(config.eps_end, config.eps_start - (config.eps_start - config.eps_end) * episodes_done / span))


def epsilon_greedy(q: np.ndarray, safe: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    """int64 (N,): with probability eps a uniform safe action, else the best safe one by Q."""
    from services.teacher.ranks import best_safe_action

    n = len(q)
    greedy = best_safe_action(q, safe)
    explore = rng.random(n) < eps
    u = rng.random((n, NUM_ACTIONS)) * safe  # a uniform draw over the safe actions: the largest key
    random_safe = np.where(safe.any(axis=1), np.argmax(u, axis=1), 0)
    return np.where(explore, random_safe, greedy).astype(np.int64)


def run_name(config: Config) -> str:
    return f"{config.workspace}__nnql__{config.seed}__{int(time.time())}"


BUDGET_FIELDS = ("episodes", "episodes_per_m2", "min_episodes", "max_episodes")
"""the Config fields that together give a run its number of episodes (``planned_episodes``)"""

ABSENT_MEANT = {"goal_share": 0.0}
"""what a Config field that a model saved before it existed had in effect"""

RESUME_MAY_CHANGE = ("checkpoint_s", "data_dir", "threads")
"""Config fields a resumed run takes from the new command line; the others come from the checkpoint."""

CURVE_FIELDS = ("episodes", "transitions", "epsilon", "return_m", "success_rate", "centres", "td_error", "seconds")


class TeacherResult(TypedDict):
    """What a teacher training returns (``lmdpgn train teacher --json`` prints it)."""

    workspace: str
    episodes: int
    """episodes trained, all runs of a resumed training together"""
    transitions: int
    centres: int
    """NNQL centres at the end"""
    train_seconds: float
    epsilon: float
    """the exploration rate reached"""
    model: str
    """the teacher file, or the checkpoint when the training stopped early"""
    finished: bool
    run_dir: str
    time_s: dict[str, float]
    """seconds spent per part: sim, embedding, oracle, nnql"""
    interrupted: NotRequired[bool]
    """set by the mesh job: a signal stopped it"""


def train(config: Config, env: TeacherEnv, resume: bool = False, stop: threading.Event | None = None,
          progress: Callable[[int, dict], None] | None = None) -> TeacherResult:
    """Run (or resume) a training; return the summary (the fields of ``--json``).

    ``stop``, when set, ends the run after the current round with a checkpoint (the summary then
    has ``finished: False``). ``progress(episodes, postfix)`` is called after every round.
    """
    import torch

    torch.set_num_threads(config.threads)
    stop = stop or threading.Event()
    total = planned_episodes(config, env.free_area_m2)
    rng = np.random.default_rng([config.seed, 41])
    nnql = NNQL(config.nnql())
    done_episodes = transitions = 0
    name = run_name(config)
    times = {"sim": 0.0, "embedding": 0.0, "oracle": 0.0, "nnql": 0.0}
    seconds_before = 0.0
    if resume and config.checkpoint_path.is_file():
        nnql, meta = NNQL.load(config.checkpoint_path)
        if meta.get("workspace") != config.workspace:
            raise NNQLError(f"the checkpoint at {config.checkpoint_path} is of {meta.get('workspace')!r}, not {config.workspace!r}")
        # A resumed run goes on as the run that was checkpointed: its seed, schedule and NNQL
        # settings, whatever the new command line says (only where files go and how often
        # checkpoints are written may change).
        saved = {k: v for k, v in meta["config"].items() if k not in RESUME_MAY_CHANGE}
        changed = {k: (getattr(config, k), v) for k, v in saved.items() if getattr(config, k) != v}
        if changed:
            log.warning("resuming with the checkpoint's settings, not the command line's: %s",
                        ", ".join(f"{k} {new!r} -> {old!r}" for k, (new, old) in changed.items()))
            config = dataclasses.replace(config, **saved)
        done_episodes, transitions, total = int(meta["episodes"]), int(meta["transitions"]), int(meta["planned_episodes"])
        rng.bit_generator.state = meta["rng_state"]
        name, times, seconds_before = meta["run_name"], dict(meta["time_s"]), float(meta["train_seconds"])
        log.info("resuming %s at episode %d of %d (%d centres)", name, done_episodes, total, nnql.n_centres)
    elif resume:
        log.info("no checkpoint at %s: starting afresh", config.checkpoint_path)
    run_dir = Path(config.data_dir) / "runs" / name
    run_dir.mkdir(parents=True, exist_ok=True)
    curve_path = run_dir / "curve.csv"
    log.info("run %s: %d episodes of <= %d steps, %d at once", name, total, config.step_limit, config.parallel)
    log.info("config %s", dataclasses.asdict(config))

    def meta(finished: bool) -> dict:
        return {"workspace": config.workspace, "embedding_model": env.embedding_model, "seed": config.seed,
                "episodes": done_episodes, "planned_episodes": total, "transitions": transitions,
                "finished": finished, "run_name": name, "rng_state": rng.bit_generator.state, "time_s": times,
                "train_seconds": seconds_before + (time.monotonic() - t_start), "config": dataclasses.asdict(config)}

    t_start = time.monotonic()
    last_checkpoint = t_start
    new_curve = not (resume and curve_path.is_file())
    if not new_curve:  # rows written after the checkpoint (a killed run) are redone: drop them
        with open(curve_path, newline="") as fh:
            kept = [r for r in csv.reader(fh)]
        kept = kept[:1] + [r for r in kept[1:] if r and int(r[0]) <= done_episodes]
        with open(curve_path, "w", newline="") as fh:
            csv.writer(fh).writerows(kept)
    with open(curve_path, "w" if new_curve else "a", newline="") as fh:
        writer = csv.writer(fh)
        if new_curve:
            writer.writerow(CURVE_FIELDS)
        while done_episodes < total and not stop.is_set():
            round_index = done_episodes // config.parallel
            n = min(config.parallel, total - done_episodes)
            eps = epsilon(config, done_episodes, total)
            t = time.monotonic()
            near = (0.0, config.step_limit * STEP_M) if goal_round(config, round_index) else None
            b = env.reset(n, training_reset_seed(config.seed, round_index), config.step_limit, config.fpv_size, near)
            times["sim"] += time.monotonic() - t
            t = time.monotonic()
            states = np.array(env.embed(b.fpv), dtype=np.float32)  # rows are replaced in place below
            times["embedding"] += time.monotonic() - t
            returns = np.zeros(n)
            success = np.zeros(n, dtype=bool)
            live = ~b.done
            ids, poses, safe = np.array(b.ids), np.array(b.poses, dtype=np.float64), np.array(b.safe, dtype=bool)
            td_sum, td_n = 0.0, 0
            for _ in range(config.step_limit):
                idx = np.flatnonzero(live)
                if idx.size == 0:
                    break
                t = time.monotonic()
                actions = epsilon_greedy(nnql.q_values(states[idx]), safe[idx], eps, rng)
                times["nnql"] += time.monotonic() - t
                t = time.monotonic()
                nb = env.step(list(ids[idx]), actions, config.fpv_size)
                times["sim"] += time.monotonic() - t
                t = time.monotonic()
                next_states = env.embed(nb.fpv)
                times["embedding"] += time.monotonic() - t
                t = time.monotonic()
                r = env.reward(poses[idx], nb.poses)
                times["oracle"] += time.monotonic() - t
                r = r + config.success_bonus * nb.success - config.collision_penalty * nb.collided
                t = time.monotonic()
                td = nnql.update(states[idx], actions, r, next_states, nb.safe, nb.success)
                times["nnql"] += time.monotonic() - t
                td_sum, td_n = td_sum + td * idx.size, td_n + idx.size
                returns[idx] += r
                success[idx] |= nb.success
                states[idx], poses[idx], safe[idx] = next_states, nb.poses, nb.safe
                live[idx] = ~nb.done
                transitions += idx.size
            done_episodes += n
            row = {"episodes": done_episodes, "transitions": transitions, "epsilon": round(eps, 4),
                   "return_m": round(float(returns.mean()), 4), "success_rate": round(float(success.mean()), 4),
                   "centres": nnql.n_centres, "td_error": round(td_sum / max(1, td_n), 5),
                   "seconds": round(seconds_before + time.monotonic() - t_start, 2)}
            writer.writerow([row[f] for f in CURVE_FIELDS])
            fh.flush()
            if progress is not None:
                progress(n, row)
            if time.monotonic() - last_checkpoint >= config.checkpoint_s and done_episodes < total:
                nnql.save(config.checkpoint_path, meta(False))
                last_checkpoint = time.monotonic()
                log.info("checkpoint at episode %d (%d centres) -> %s", done_episodes, nnql.n_centres, config.checkpoint_path)
    finished = done_episodes >= total
    if finished:
        nnql.save(config.model_path, meta(True))
        config.checkpoint_path.unlink(missing_ok=True)
        log.info("trained %s: %d episodes, %d transitions, %d centres -> %s", name, done_episodes, transitions,
                 nnql.n_centres, config.model_path)
    else:
        nnql.save(config.checkpoint_path, meta(False))
        log.info("stopped at episode %d of %d; checkpoint %s (continue with --resume)", done_episodes, total,
                 config.checkpoint_path)
    plot_curve(curve_path, run_dir / "curve.png", f"NNQL teacher, {config.workspace}, seed {config.seed}")
    return {"workspace": config.workspace, "episodes": done_episodes, "transitions": transitions,
            "centres": nnql.n_centres, "train_seconds": seconds_before + time.monotonic() - t_start,
            "epsilon": epsilon(config, done_episodes, total), "model": str(config.model_path if finished else config.checkpoint_path),
            "finished": finished, "run_dir": str(run_dir), "time_s": {k: round(v, 2) for k, v in times.items()}}


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """Success rate and return per round against episodes, as a PNG beside the CSV."""
    from services.core.plot import line_plot

    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    x = [int(r["episodes"]) for r in rows]
    line_plot(png_path, x, {"success rate (per round)": [float(r["success_rate"]) for r in rows],
                            "epsilon": [float(r["epsilon"]) for r in rows]},
              xlabel="training episodes", ylabel="rate", title=title,
              right={"centres": [int(r["centres"]) for r in rows]})
