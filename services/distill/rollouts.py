"""Collect distillation samples: roll out the teacher, ask it for ranks at every visited state, and
pair each target with the local map's descriptor in its canonical frame (docs/design.md §7).

The algorithm takes its world as plain callables (a ``KdEnv``); ``collect.py`` backs them by the
mesh (``sim/{ws}/reset`` and ``step``, ``teacher/{ws}/ranks``, ``embed/{ws}/lmd``), tests by
in-process objects. It imports neither the teacher nor the student.

Episodes
--------
Rounds of ``parallel`` episodes from the simulator's seeded random starts (round r resets with
``services/core/seeds.training_reset_seed(seed, r)``, never a test seed, and tag ``kd``), at most
``step_limit`` steps. At every state the teacher's ranks give the target and its greedy action; with probability ``epsilon`` a uniform
safe action is taken instead, so that the data also covers states just off the teacher's path.

Behaviour ``student:NAME`` (DAgger, Ross et al. 2011) drives the episodes by a served student's
actions instead (``student/{NAME}/{ws}/act``, with the same epsilon) while the teacher still
labels every visited state: a student trained on the teacher's own paths meets states off them,
where its errors compound, and these rounds teach it there. A collection resumed with more
``--episodes`` and this behaviour adds its rounds to the same data set (new starts, new ids).

Samples and restarts
--------------------
A sample's id is ``{episode}/{step}``. A round's samples are added to the store, the store is
written atomically, and only then are they published: a round cut short (a service lost) is
redone from its reset, whose episodes are the same, so that no id is lost and none repeated.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, NamedTuple, NotRequired, Protocol, TypedDict

import numpy as np

from services.core.seeds import training_reset_seed
from services.distill.frames import to_canonical
from services.distill.store import KdStore, StoreError, store_path

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace to collect in (its simulator, teacher and embedding must be on the mesh)"""
    seed: int = 0
    """seed of the episode starts and of the epsilon draws"""
    episodes: int = 1024
    """episodes to roll out in all (a resumed collection counts those already done)"""
    parallel: int = 64
    """episodes stepped together, one mesh call per step for all of them"""
    step_limit: int = 30
    """steps per collection episode"""
    epsilon: float = 0.1
    """probability of a uniform safe action instead of the behaviour policy's"""
    behaviour: str = "teacher"
    """who drives the episodes: ``teacher`` (its greedy action) or ``student:NAME`` (a served
    student's action, DAgger); the teacher labels every state either way"""
    fpv_size: int = 64
    """first-person image side for the teacher, pixels"""
    local_map_size: int = 51
    """local map side for the embedding, pixels (51 = 0.1 m per pixel)"""
    data_dir: str = "data"
    """the data set goes to {data_dir}/kd/{workspace}/samples.npz"""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "seed": (0, 2**63 - 1), "episodes": (1, 10_000_000), "parallel": (1, 1024), "step_limit": (1, 10_000),
        "epsilon": (0, 1), "fpv_size": (16, 224), "local_map_size": (11, 255)}
    """the range of each number on the command line (services/core/configs.py): what one reset
    of the simulator takes and renders"""

    @property
    def path(self) -> Path:
        return store_path(self.data_dir, self.workspace)


class Batch(NamedTuple):
    ids: list[str]
    steps: np.ndarray
    """int64 (N,) steps taken so far"""
    safe: np.ndarray
    """bool (N, 13), robot frame"""
    done: np.ndarray
    fpv: np.ndarray
    local_map: np.ndarray


class KdEnv(Protocol):
    def reset(self, n: int, seed: int, step_limit: int) -> Batch: ...
    def step(self, ids: list[str], actions: np.ndarray) -> Batch: ...
    def ranks(self, fpv: np.ndarray, safe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q float (N, 13), targets float (N, 13)), robot frame"""
    def lmd(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(phi_deg (N,), descriptor float (N, D))"""
    def student_act(self, name: str, maps: np.ndarray, safe: np.ndarray, ids: list[str], steps: np.ndarray) -> np.ndarray:
        """int64 (N,) the served student ``name``'s actions, robot frame (behaviour ``student:NAME``),
        at the states of episodes ``ids`` after ``steps`` steps (a drawing student's draws depend on them)"""


def behaviour_student(behaviour: str) -> str | None:
    """The student's name of a ``student:NAME`` behaviour, None for ``teacher``; ValueError naming
    the field for anything else."""
    from protocol import keys

    if behaviour == "teacher":
        return None
    name = behaviour.removeprefix("student:")
    if behaviour.startswith("student:") and name:
        try:
            return keys.check_param("name", name)
        except keys.KeyParamError as exc:
            raise ValueError(f"behaviour: {exc}") from None
    raise ValueError(f"behaviour: want teacher or student:NAME, got {behaviour!r}")


def greedy_or_random(q: np.ndarray, safe: np.ndarray, eps: float, rng: np.random.Generator,
                     chosen: np.ndarray | None = None) -> np.ndarray:
    """The best safe action by Q (ties: lowest index), or ``chosen`` (N,) where given (another
    policy's actions); with probability eps a uniform safe one instead."""
    masked = np.where(safe, q, -np.inf)
    greedy = np.where(safe.any(axis=1), np.argmax(masked, axis=1), 0) if chosen is None else np.asarray(chosen, np.int64)
    u = rng.random(q.shape) * safe
    random_safe = np.where(safe.any(axis=1), np.argmax(u, axis=1), 0)
    return np.where(rng.random(len(q)) < eps, random_safe, greedy).astype(np.int64)


def _rows(b: Batch, keep: np.ndarray) -> Batch:
    return Batch(ids=[i for i, k in zip(b.ids, keep) if k], steps=b.steps[keep], safe=b.safe[keep], done=b.done[keep],
                 fpv=b.fpv[keep], local_map=b.local_map[keep])


def collect_round(config: Config, env: KdEnv, round_index: int, spent: list[int] | None = None) -> list[tuple]:
    """One round's samples ``(episode, step, lmd, phi, target, safe)``, canonical frame. Every state
    sent to the teacher adds 1 to ``spent[0]``, also in a round that fails midway (the teacher's cost
    is spent all the same). Raises whatever the env raises (the caller redoes the round)."""
    spent = spent if spent is not None else [0]
    student = behaviour_student(config.behaviour)
    rng = np.random.default_rng([config.seed, round_index, 7])
    b = env.reset(config.parallel, training_reset_seed(config.seed, round_index), config.step_limit)
    out: list[tuple] = []
    ids = np.array(b.ids)
    live = np.flatnonzero(~b.done)
    cur = _rows(b, ~b.done)  # an episode done at its reset (a start at the goal) teaches nothing
    for _ in range(config.step_limit):
        if live.size == 0:
            break
        q, targets = env.ranks(cur.fpv, cur.safe)
        spent[0] += len(cur.ids)
        phi, desc = env.lmd(cur.local_map)
        t_can, s_can, _ = to_canonical(targets, cur.safe, phi)
        for j in range(len(cur.ids)):
            if cur.safe[j].any():  # a state with no safe action teaches nothing
                out.append((cur.ids[j], int(cur.steps[j]), desc[j], float(phi[j]), t_can[j], s_can[j]))
        chosen = None if student is None else env.student_act(student, cur.local_map, cur.safe, list(cur.ids), cur.steps)
        actions = greedy_or_random(np.asarray(q), cur.safe, config.epsilon, rng, chosen)
        nb = env.step(list(ids[live]), actions)
        keep = ~nb.done
        live = live[keep]
        cur = _rows(nb, keep)
    return out


class CollectionResult(TypedDict):
    """What a collection returns (``lmdpgn distill --json`` prints most of it)."""

    workspace: str
    raw_samples: int
    """samples in the data set now, of every round"""
    teacher_queries: int
    episodes: int
    seconds: float
    path: str
    finished: bool
    merged_samples: NotRequired[int]
    """set by the mesh job: the set's size after merging"""
    interrupted: NotRequired[bool]
    """set by the mesh job: a signal stopped it"""


def collect(config: Config, env: KdEnv, publish: Callable[[list[tuple]], None] | None = None,
            stop: threading.Event | None = None, progress: Callable[[int, dict], None] | None = None,
            on_lost: Callable[[Exception, int], float] | None = None) -> CollectionResult:
    """Collect until ``config.episodes`` episodes are done (resuming the store's rounds).

    ``publish(samples)`` is called with each round's new samples after the store is written;
    ``on_lost(exc, attempt)`` decides what to do when a round fails: it returns the seconds to wait
    before redoing the round, or raises to give up (the store keeps every finished round).
    """
    stop = stop or threading.Event()
    behaviour_student(config.behaviour)  # a bad behaviour fails before any work
    store = KdStore.open(config.data_dir, config.workspace)
    rounds_total = -(-config.episodes // config.parallel)
    done = int(store.meta.get("rounds", 0))
    queries = int(store.meta.get("teacher_queries", 0))
    t0 = time.monotonic()
    log.info("collecting %s: rounds %d..%d of %d episodes, %d samples already", config.workspace, done, rounds_total,
             config.parallel, len(store))
    while done < rounds_total and not stop.is_set():
        attempt = 0
        spent = [0]
        while True:
            try:
                samples = collect_round(config, env, done, spent)
                break
            except Exception as exc:
                if on_lost is None:
                    raise
                attempt += 1
                wait = on_lost(exc, attempt)
                if stop.wait(wait):
                    break
        queries += spent[0]
        if stop.is_set():
            store.meta["teacher_queries"] = queries  # spent on a round that is not kept
            store.save(config.path)
            break
        model = getattr(env, "lmd_model", None)
        if model and store.meta.get("lmd_model", model) != model:
            raise StoreError(f"{config.path} was collected with the LMD classifier {store.meta['lmd_model']}, but "
                             f"{model} answers now: its descriptors would not mix; move the file aside to collect anew")
        if model:
            store.meta["lmd_model"] = model
        store.meta.setdefault("seed", config.seed)  # the demo retrains a data set collected with another seed
        new = [s for s in samples if store.add(*s)]
        done += 1
        by = dict(store.meta.get("rounds_by_behaviour", {}))
        by[config.behaviour] = int(by.get(config.behaviour, 0)) + 1
        store.meta.update({"rounds": done, "teacher_queries": queries, "episodes": done * config.parallel,
                           "config": dataclasses.asdict(config), "rounds_by_behaviour": by})
        store.save(config.path)
        if publish is not None and new:
            publish(new)
        if progress is not None:
            progress(config.parallel, {"samples": len(store), "new": len(new), "queries": queries})
    return {"workspace": config.workspace, "raw_samples": len(store), "teacher_queries": queries,
            "episodes": done * config.parallel, "seconds": time.monotonic() - t0, "path": str(config.path),
            "finished": done >= rounds_total}
