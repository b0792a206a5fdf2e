"""Episodes spread over the simulator replicas of a workspace.

Several simulators may serve one workspace (``lmdpgn up --sim-replicas N``, or one per host). An
episode lives in the replica that started it, so replicas are addressed explicitly: each one
answers ``sim/{ws}/at/{instance}/reset|step|info`` besides the shared ``sim/{ws}/...`` keys, under
the instance its liveliness token ``alive/sim/{instance}`` names. (The other way, one shared key
answered by every replica for its own episodes only, needs every query to reach every replica and
the client to pick the one useful reply among refusals: more traffic and a reply to guess.)

``SpreadEpisodes`` has the interface of ``SimEpisodes`` (services/mesh/replay.py). At each reset
it finds the live replicas of the workspace (liveliness, then each one's ``info``); with one it is
exactly ``SimEpisodes`` on the shared keys (the same requests as without replicas). With R > 1 it
cuts the reset into R parts of consecutive episode indices, k = first..first+n-1 (``ResetRequest.
first``: episode k of a seed is the same on any replica), one *group* per replica, and sends every
step's episodes to their groups at once, in threads, the replies put back in the request's order.

A replica that dies takes only its group with it: the group's ``SimEpisodes`` goes on with
another live replica and re-creates the episodes there with the same reset and actions (replay),
its requests unchanged, so that the run equals an undisturbed one with the same replicas. Episode
ids are those of one reset, whatever R is; with the planners and noise-free images the results do
not depend on R at all (image noise is seeded per request, so noisy images do).
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from protocol import keys
from protocol.common import Image, NDArray
from protocol.sim import (
    InfoRequest,
    Observations,
    RenderReply,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from services.mesh.replay import SimEpisodes
from services.mesh.runtime import NoReply, RemoteError, alive, ask

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


def sim_replicas(session, workspace: str, prefix: str | None = None, timeout: float = 2.0) -> list[str]:
    """The instances of the live simulators that host ``workspace``, sorted."""
    out = []
    for _, instance in alive(session, prefix, service="sim", timeout=timeout):
        try:
            ask(session, keys.SIM_AT_INFO, InfoRequest(include_grid=False), timeout=timeout, prefix=prefix,
                workspace=workspace, instance=instance)
        except (NoReply, RemoteError):
            continue  # it hosts other workspaces, or is going down
        out.append(instance)
    return out


def split(count: int, parts: int) -> list[tuple[int, int]]:
    """``count`` consecutive indices in ``parts`` runs (lo, n) whose sizes differ by one at most,
    the larger first; no empty run."""
    parts = max(1, min(int(parts), int(count)))
    size, extra = divmod(int(count), parts)
    out, lo = [], 0
    for j in range(parts):
        n = size + (1 if j < extra else 0)
        out.append((lo, n))
        lo += n
    return out


def merge(parts: list[tuple[list[int], Observations]], n: int, workspace: str) -> Observations:
    """One ``Observations`` of ``n`` episodes from parts, each (positions in the whole, its reply)."""
    states = [None] * n
    images: dict[str, np.ndarray | None] = {}
    for kind in ("fpv", "local_map"):
        arrays = [(pos, getattr(obs, kind)) for pos, obs in parts]
        if any(img is None for _, img in arrays):
            images[kind] = None
            continue
        first = arrays[0][1].array.to_numpy()
        whole = np.empty((n, *first.shape[1:]), dtype=first.dtype)
        for pos, img in arrays:
            whole[pos] = img.array.to_numpy()
        images[kind] = whole
    for pos, obs in parts:
        for p, s in zip(pos, obs.states):
            states[p] = s
    return Observations(workspace=workspace, states=states,
                        **{k: None if a is None else Image(format="raw", array=NDArray.of(a)) for k, a in images.items()})


class SpreadEpisodes:
    """``reset``, ``step`` and ``render`` of one workspace over its live simulator replicas (see the
    module docstring); ``replicas`` caps how many are used (None: all; given, even one replica is
    addressed by its instance, as a benchmark comparing 1 and 2 of the same live ones needs)."""

    def __init__(self, session, workspace: str, prefix: str | None = None, timeout: float = 60.0,
                 backoff: tuple[float, ...] | None = None, stop=None, seen: set[str] | None = None,
                 replicas: int | None = None):
        self.session = session
        self.workspace = workspace
        self.prefix = prefix
        self.timeout = timeout
        self.backoff = backoff
        self.stop = stop
        self.seen = set() if seen is None else seen
        self.replicas = replicas
        self.shared = SimEpisodes(session, workspace, prefix, timeout, backoff, stop, self.seen)
        """the workspace's shared keys: the one group with one replica, and every render"""
        self.groups: list[SimEpisodes] = [self.shared]
        self._owner: dict[str, int] = {}
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0

    @property
    def recoveries(self) -> int:
        """times a group's episodes were re-created"""
        return sum(g.recoveries for g in self.groups)

    def _live(self) -> list[str]:
        live = sim_replicas(self.session, self.workspace, self.prefix, timeout=min(2.0, self.timeout))
        return live[:self.replicas] if self.replicas else live

    def _pick(self, current: str | None) -> str:
        """``current`` while it lives, else the live replica holding the fewest groups."""
        live = self._live()
        if current in live:
            return current
        if not live:
            raise NoReply(f"no simulator replica of {self.workspace!r} is live")
        load = {r: sum(g.instance == r for g in self.groups) for r in live}
        return min(live, key=lambda r: (load[r], r))

    def _each(self, calls: list) -> list:
        """Run the calls at once (one thread each) and return their results in order."""
        if len(calls) == 1:
            return [calls[0]()]
        if self._pool is None or self._pool_size < len(calls):
            if self._pool is not None:
                self._pool.shutdown(wait=False)
            self._pool, self._pool_size = ThreadPoolExecutor(len(calls), thread_name_prefix="replicas"), len(calls)
        return [f.result() for f in [self._pool.submit(c) for c in calls]]

    def reset(self, req: ResetRequest) -> Observations:
        """Start the episodes of ``req``, spread over the live replicas (the earlier ones forgotten)."""
        live = self._live() if req.count > 1 else []
        # one replica: its shared keys, exactly as without replicas (unless a cap asks for addressing)
        if len(live) == 0 or (len(live) == 1 and self.replicas is None):
            self.groups = [self.shared]
            obs = self.shared.reset(req)
            self._owner = {s.episode: 0 for s in obs.states}
            return obs
        runs = split(req.count, len(live))
        self.groups = [SimEpisodes(self.session, self.workspace, self.prefix, self.timeout, self.backoff, self.stop,
                                   self.seen, instance=r, pick=self._pick) for r in live[:len(runs)]]
        parts = [req.model_copy(update={"count": n, "first": req.first + lo,
                                        "starts": None if req.starts is None else req.starts[lo:lo + n]})
                 for lo, n in runs]
        replies = self._each([lambda g=g, p=p: g.reset(p) for g, p in zip(self.groups, parts)])
        self._owner = {s.episode: j for j, obs in enumerate(replies) for s in obs.states}
        log.debug("%d episodes of %s over replicas %s", req.count, self.workspace, [g.instance for g in self.groups])
        return merge([(list(range(lo, lo + n)), obs) for (lo, n), obs in zip(runs, replies)], req.count, self.workspace)

    def step(self, req: StepRequest) -> Observations:
        """One action for each episode of ``req``, each asked of its group's replica."""
        if len(self.groups) == 1:
            return self.groups[0].step(req)
        if req.observe.image_format == "png" and (req.observe.fpv or req.observe.local_map) and len(req.episodes) > 1:
            raise ValueError("image_format png carries one image: ask raw images for a batch of episodes")
        by_group: dict[int, list[int]] = {}
        for i, episode in enumerate(req.episodes):
            by_group.setdefault(self._owner.get(episode, 0), []).append(i)
        work = [(j, pos, req.model_copy(update={"episodes": [req.episodes[i] for i in pos],
                                                "actions": [req.actions[i] for i in pos]}))
                for j, pos in sorted(by_group.items())]
        replies = self._each([lambda j=j, sub=sub: self.groups[j].step(sub) for j, _, sub in work])
        return merge([(pos, obs) for (_, pos, _), obs in zip(work, replies)], len(req.episodes), self.workspace)

    def render(self, req: RenderRequest, timeout: float | None = None) -> RenderReply:
        """Rendering holds no episode: any replica (Zenoh picks one of the shared key's queryables)."""
        return self.shared.render(req, timeout)
