"""A client's episodes that survive a simulator restart.

A simulator keeps its episodes in memory: killed and restarted, it knows none of them, and a
client's next ``step`` answers ``not_found`` (or nothing, while it is down). ``SimEpisodes``
keeps what re-creates them exactly: the last ``reset`` and every action sent since. After a loss
it waits for the simulator (services/mesh/retry.py), resets with the same request (same seed,
count and tag: the same ids and the same per-episode generators) and replays the actions in
order, without images; then it sends the step that was lost. Because an episode's start and its
theta_o draws come from its own generator (services/sim/episodes.py), the replayed episodes are
the ones that were lost, bit for bit, and the job's result equals an undisturbed run's.
"""

from __future__ import annotations

import logging

from protocol import keys
from protocol.sim import (
    Observations,
    ObserveSpec,
    RenderReply,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from services.mesh.retry import retrying, service_label
from services.mesh.runtime import ask

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

_AT = {keys.SIM_RESET: keys.SIM_AT_RESET, keys.SIM_STEP: keys.SIM_AT_STEP, keys.SIM_INFO: keys.SIM_AT_INFO}
"""a workspace's shared endpoint -> the same at one replica's address"""
NO_IMAGES = ObserveSpec(fpv=False, local_map=False)
REPLAY_BATCH = 1024
"""episodes per replayed step call (the most a StepRequest carries)"""


class SimEpisodes:
    """``reset``, ``step`` and ``render`` on one workspace's simulator, with waiting and replay."""

    def __init__(self, session, workspace: str, prefix: str | None = None, timeout: float = 60.0,
                 backoff: tuple[float, ...] | None = None, stop=None, seen: set[str] | None = None,
                 instance: str | None = None, pick=None):
        """``backoff`` (default the process's), ``stop`` and ``seen`` (the job's services that have
        answered, shared): as services/mesh/retry.py's ``retrying`` takes them.

        ``instance``: the simulator replica that holds these episodes (``sim/{ws}/at/{instance}/...``);
        None asks the workspace's shared keys, whichever simulator serves them. ``pick(instance)``
        (with an instance): the replica to go on with after a loss (the same one while it lives,
        else another live one: the episodes are then re-created there)."""
        self.session = session
        self.workspace = workspace
        self.prefix = prefix
        self.timeout = timeout
        self.backoff = backoff
        self.stop = stop
        self.what = service_label("sim", workspace)
        self.seen = set() if seen is None else seen
        self.recoveries = 0
        """times the episodes were re-created"""
        self.instance = instance
        self.pick = pick
        self._reset: ResetRequest | None = None
        self._actions: dict[str, list[int]] = {}

    def _ask(self, endpoint, request):
        if self.instance is None:
            return ask(self.session, endpoint, request, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace)
        return ask(self.session, _AT[endpoint], request, timeout=self.timeout, prefix=self.prefix, workspace=self.workspace,
                   instance=self.instance)

    def _retrying(self, fn, stateful: bool = False):
        if self.pick is not None:  # after any loss: go on with a live replica, the episodes re-created there
            return retrying(fn, self.what, seen=self.seen, recover=self._rehome, stateful=True, backoff=self.backoff,
                            stop=self.stop)
        return retrying(fn, self.what, seen=self.seen, recover=self._recreate if self._reset is not None else None,
                        stateful=stateful, backoff=self.backoff, stop=self.stop)

    def _rehome(self) -> None:
        """Go on with the replica ``pick`` names (raises NoReply while none lives) and re-create the
        episodes there, unless it is the one that still holds them."""
        home = self.pick(self.instance)
        if home != self.instance:
            log.warning("simulator replica %s of %s is gone; its episodes go to replica %s", self.instance,
                        self.workspace, home)
            self.instance = home
        if self._reset is not None:
            self._recreate()

    def reset(self, req: ResetRequest) -> Observations:
        """Start episodes (a reset replaces episodes of the same ids, so asking again is safe); the
        episodes of an earlier reset are forgotten."""
        self._reset, self._actions = None, {}
        obs = self._retrying(lambda: self._ask(keys.SIM_RESET, req))
        self._reset = req
        self._actions = {s.episode: [] for s in obs.states}
        return obs

    def step(self, req: StepRequest) -> Observations:
        obs = self._retrying(lambda: self._ask(keys.SIM_STEP, req), stateful=True)
        for episode, action in zip(req.episodes, req.actions):
            self._actions[episode].append(int(action))
        return obs

    def render(self, req: RenderRequest, timeout: float | None = None) -> RenderReply:
        return retrying(lambda: ask(self.session, keys.SIM_RENDER, req, timeout=timeout or self.timeout, prefix=self.prefix,
                                    workspace=self.workspace), self.what, seen=self.seen, backoff=self.backoff, stop=self.stop)

    def _recreate(self) -> None:
        """Reset as before and replay every action sent since, in order (raises as ``ask`` does)."""
        assert self._reset is not None
        replay = self._reset.model_copy(update={"observe": NO_IMAGES})
        self._ask(keys.SIM_RESET, replay)
        depth = max((len(a) for a in self._actions.values()), default=0)
        for t in range(depth):
            due = [(e, a[t]) for e, a in self._actions.items() if len(a) > t]
            for lo in range(0, len(due), REPLAY_BATCH):
                chunk = due[lo:lo + REPLAY_BATCH]
                self._ask(keys.SIM_STEP, StepRequest(episodes=[e for e, _ in chunk], actions=[a for _, a in chunk],
                                                     observe=NO_IMAGES))
        self.recoveries += 1
        log.warning("re-created %d episodes on %s with the same seed (%d steps replayed)", len(self._actions), self.what, depth)
