"""The transfer module's rollouts on the mesh: a ``KdEnv`` (rollouts.py) backed by
``sim/{ws}/reset`` and ``step``, ``teacher/{ws}/ranks`` and ``embed/{ws}/lmd``, and the
``lmdpgn distill`` job around it, which publishes every round on ``kd/{ws}/samples``.
"""

from __future__ import annotations

import logging
import signal
import threading
from dataclasses import dataclass

import numpy as np

from protocol import keys
from protocol.common import Image, NDArray
from protocol.distill import KdSample
from protocol.embedding import LmdEmbedRequest
from protocol.sim import ObserveSpec, ResetRequest, StepRequest
from protocol.student import StudentActRequest
from protocol.teacher import RanksRequest
from services.core.draws import episode_draws
from services.distill import rollouts
from services.distill.rollouts import Batch
from services.mesh import retry
from services.mesh.replicas import SpreadEpisodes
from services.mesh.runtime import ask, publish

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

TAG = "kd"

STUDENT_SALT = 37
"""keys the uniform draws handed to a student that drives the episodes (services/core/draws.py)"""


def _raw(a: np.ndarray) -> Image:
    return Image(format="raw", array=NDArray.of(np.ascontiguousarray(a)))


@dataclass
class MeshKdEnv:
    session: object
    workspace: str
    config: rollouts.Config
    prefix: str | None = None
    timeout: float = 60.0

    def __post_init__(self):
        # episodes spread over the workspace's simulator replicas; a lost replica's are re-created
        # on another (services/mesh/replicas.py); with one simulator, exactly its shared keys
        self.sim = SpreadEpisodes(self.session, self.workspace, self.prefix, timeout=self.timeout)

    def _ask(self, endpoint, request):
        return ask(self.session, endpoint, request, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)

    def _batch(self, obs) -> Batch:
        s = obs.states
        return Batch(ids=[e.episode for e in s], steps=np.array([e.step for e in s], dtype=np.int64),
                     safe=np.array([e.safe for e in s], dtype=bool).reshape(-1, 13),
                     done=np.array([e.done for e in s], dtype=bool),
                     fpv=np.array(obs.fpv.array.to_numpy()), local_map=np.array(obs.local_map.array.to_numpy()))

    @property
    def _spec(self) -> ObserveSpec:
        return ObserveSpec(fpv=True, fpv_size=self.config.fpv_size, local_map=True, local_map_size=self.config.local_map_size)

    def reset(self, n, seed, step_limit) -> Batch:
        return self._batch(self.sim.reset(ResetRequest(count=n, seed=seed, step_limit=step_limit, observe=self._spec, tag=TAG)))

    def step(self, ids, actions) -> Batch:
        return self._batch(self.sim.step(StepRequest(episodes=list(ids), actions=[int(a) for a in actions], observe=self._spec)))

    def ranks(self, fpv, safe):
        r = self._ask(keys.TEACHER_RANKS, RanksRequest(images=_raw(fpv), safe=NDArray.of(np.asarray(safe, dtype=bool))))
        return r.q.to_numpy(), r.targets.to_numpy()

    def student_act(self, name, maps, safe, ids, steps):
        draws = episode_draws(list(ids), [int(t) for t in steps], salt=STUDENT_SALT)  # reproducible, as in evaluation
        req = StudentActRequest(local_maps=_raw(maps), safe=NDArray.of(np.asarray(safe, dtype=bool)), draws=NDArray.of(draws))
        r = ask(self.session, keys.STUDENT_ACT, req, timeout=self.timeout, prefix=self.prefix, name=name, workspace=self.workspace)
        return np.asarray(r.actions, dtype=np.int64)

    def lmd(self, maps):
        r = self._ask(keys.EMBED_LMD, LmdEmbedRequest(maps=_raw(maps)))
        self.lmd_model = r.model  # the data set records which classifier made its descriptors
        return np.asarray(r.phi_deg, dtype=np.float64), r.rre.to_numpy()


def kd_sample(workspace: str, s: tuple, merged: int = 1) -> KdSample:
    """The wire form of a sample ``(episode, step, lmd, phi, target, safe)`` (canonical frame)."""
    from protocol.actions import shift_steps

    episode, step, lmd, phi, target, safe = s
    return KdSample(workspace=workspace, episode=episode, step=int(step), lmd=NDArray.of(np.asarray(lmd, dtype=np.float32)),
                    phi_deg=float(phi), shift=int(shift_steps(phi)), target=NDArray.of(np.asarray(target, dtype=np.float32)),
                    safe=NDArray.of(np.asarray(safe, dtype=bool)), merged=int(merged))


def on_lost(exc: Exception, attempt: int) -> float:
    """A round failed: the seconds to wait before redoing it from its reset (the same episodes, so
    lost episodes are re-created too), by the mesh's one back-off (services/mesh/retry.py); raises
    what waiting will not cure, and ``ServiceLost`` once the back-off is spent."""
    return retry.on_lost(exc, attempt, "a service of the round")


def run_collection(session, config: rollouts.Config, prefix: str | None = None,
                   show_progress: bool = True) -> rollouts.CollectionResult:
    """``lmdpgn distill``: collect with a progress bar, publish each round, stop cleanly on SIGTERM."""
    from tqdm import tqdm

    env = MeshKdEnv(session, config.workspace, config, prefix)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}

    def send(samples: list[tuple]) -> None:
        for s in samples:
            publish(session, keys.KD_SAMPLES, kd_sample(config.workspace, s), prefix=prefix, workspace=config.workspace)

    try:
        with tqdm(total=config.episodes, desc=f"distill {config.workspace}", unit="ep", disable=not show_progress or None) as bar:
            def progress(n: int, row: dict) -> None:
                bar.update(n)
                bar.set_postfix(samples=row["samples"], queries=row["queries"], refresh=False)

            result = rollouts.collect(config, env, publish=send, stop=stop, progress=progress, on_lost=on_lost)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    from services.distill.merge import merge
    from services.distill.store import KdStore

    a = KdStore.open(config.data_dir, config.workspace).arrays()
    result["merged_samples"] = int(len(merge(a["lmd"], a["target"], a["safe"]).merged)) if len(a["step"]) else 0
    # a signal is a person's Ctrl-C (or a supervisor's SIGTERM): the command says it stopped (exit 3) even
    # when the last round finished the work, so that a caller such as `lmdpgn demo` stops too
    result["interrupted"] = stop.is_set()
    return result
