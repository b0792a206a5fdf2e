"""Simulator replicas: two simulators of one workspace in process, on a real router on loopback.
Clients address each replica by its instance, spread episodes over the live ones, and redo on
another replica the episodes of one that goes away (services/mesh/replicas.py)."""

from __future__ import annotations

import logging
from contextlib import ExitStack

import pytest
import zenoh

from protocol import keys
from protocol.codec import decode, encode
from protocol.sim import InfoReply, InfoRequest, ResetRequest, StepRequest
from services.evaluate.episodes import OraclePlanner, evaluate
from services.mesh.config import open_session
from services.mesh.processes import default_services
from services.mesh.replicas import SpreadEpisodes, sim_replicas, split
from services.mesh.runtime import Service, ask, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim.episodes import EpisodeTable
from services.sim.service import Hosted, Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace
from tests.mesh.conftest import one_router_per_module

mesh_cfg, router = one_router_per_module("replicas")

WS = "apartment"
EPISODES = 8
FAST = (0.05, 0.1, 0.2, 0.4, 0.8)
"""back-off of these tests' clients, seconds"""


@pytest.fixture(scope="module")
def hosted():
    return host(load_workspace(WS), cache_dir=None)


class Mesh(ExitStack):
    """An oracle and simulator replicas (each its own ``Simulator`` and episode table) of 'apartment'."""

    def __init__(self, cfg, hosted, client):
        super().__init__()
        self.cfg, self.hosted, self.client = cfg, hosted, client
        self.replicas: dict[str, tuple[Service, Simulator]] = {}
        session = open_session(cfg)
        serve_oracle(self.enter_context(Service(session, "oracle", prefix=cfg.prefix)), Oracle(session, cfg.prefix, cache_dir=None))

    def add_sim(self) -> str:
        h = self.hosted
        simulator = Simulator({WS: Hosted(ws=h.ws, field=h.field, table=EpisodeTable(h.ws, h.field))})
        # in one process every Service would be named {host}-{pid}: replicas are processes of their own
        name = f"replica{len(self.replicas) + 1}"
        svc = self.enter_context(Service(open_session(self.cfg), "sim", instance=name, prefix=self.cfg.prefix))
        serve_simulator(svc, simulator)
        self.replicas[svc.instance] = (svc, simulator)
        # "sim" is live as soon as the first replica is: wait for this one's own token too, or a client
        # made next may not see it on a loaded machine
        wait_for(self.client, ["oracle", ("sim", name)], timeout=10.0, prefix=self.cfg.prefix)
        return svc.instance

    def held(self, instance: str) -> int:
        """episodes the replica holds"""
        return len(self.replicas[instance][1].hosted[WS].table)


@pytest.fixture
def mesh(router, mesh_cfg, hosted):
    client = open_session(mesh_cfg)
    with Mesh(mesh_cfg, hosted, client) as m:
        yield m
    client.close()


def scores(m: Mesh, planner=None):
    planner = planner or OraclePlanner(m.client, WS, m.cfg.prefix)
    return evaluate(m.client, WS, planner, episodes=EPISODES, seed=5, step_limit=30, prefix=m.cfg.prefix, backoff=FAST)


def test_each_replica_answers_at_its_instance_and_a_shared_key_query_gets_exactly_one_reply(mesh):
    a, b = mesh.add_sim(), mesh.add_sim()
    assert sim_replicas(mesh.client, WS, mesh.cfg.prefix) == sorted([a, b])
    for instance in (a, b):
        reply = ask(mesh.client, keys.SIM_AT_INFO, InfoRequest(include_grid=False), prefix=mesh.cfg.prefix, workspace=WS,
                    instance=instance)
        assert reply.workspace == WS
    # stateless endpoints need nothing more: the default target (BEST_MATCHING) picks one complete queryable
    for _ in range(5):
        got = list(mesh.client.get(keys.SIM_INFO.key(mesh.cfg.prefix, workspace=WS), payload=encode(InfoRequest(include_grid=False)),
                                   timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE))
        assert len(got) == 1 and decode(got[0].ok.payload.to_bytes(), InfoReply).workspace == WS


def test_a_reset_over_two_replicas_starts_the_episodes_of_one_reset_half_on_each(mesh):
    a = mesh.add_sim()
    one = SpreadEpisodes(mesh.client, WS, mesh.cfg.prefix).reset(ResetRequest(count=6, seed=3, tag="one"))
    b = mesh.add_sim()
    spread = SpreadEpisodes(mesh.client, WS, mesh.cfg.prefix)
    two = spread.reset(ResetRequest(count=6, seed=3, tag="one"))
    assert [s.episode for s in two.states] == [s.episode for s in one.states] == [f"one-3-{k}" for k in range(6)]
    assert two.states == one.states
    assert (two.fpv.array.to_numpy() == one.fpv.array.to_numpy()).all()
    assert [g.instance for g in spread.groups] == sorted([a, b])
    assert mesh.held(a) == 6 and mesh.held(b) == 3  # a still holds the first reset's six (three replaced)
    stepped = spread.step(StepRequest(episodes=["one-3-5", "one-3-0"], actions=[1, 2]))
    assert [s.episode for s in stepped.states] == ["one-3-5", "one-3-0"] and all(s.step == 1 for s in stepped.states)


def test_an_evaluation_spread_over_two_replicas_scores_exactly_as_over_one(mesh):
    a = mesh.add_sim()
    summary_one, records_one = scores(mesh)
    b = mesh.add_sim()
    before = mesh.held(b)
    summary_two, records_two = scores(mesh)
    assert mesh.held(b) - before == EPISODES // 2  # b ran half of them
    assert summary_two == summary_one and records_two == records_one
    assert mesh.held(a) >= EPISODES


class ClosingPlanner(OraclePlanner):
    """The oracle, which closes a replica's service before its ``at``-th answer (mid-episode)."""

    def __init__(self, m: Mesh, instance: str, at: int):
        super().__init__(m.client, WS, m.cfg.prefix)
        self.m, self.instance, self.at, self.calls = m, instance, at, 0

    def act(self, states, obs, index):
        self.calls += 1
        if self.calls == self.at:
            self.m.replicas[self.instance][0].close()
        return super().act(states, obs, index)


def test_a_replica_closed_mid_evaluation_takes_only_its_episodes_which_are_redone_on_the_other(mesh, caplog):
    a, b = sorted([mesh.add_sim(), mesh.add_sim()])
    undisturbed = scores(mesh)
    caplog.set_level(logging.WARNING)
    disturbed = scores(mesh, ClosingPlanner(mesh, b, at=4))
    assert disturbed == undisturbed
    moved = [r.getMessage() for r in caplog.records if "its episodes go to replica" in r.getMessage()]
    recreated = [r.getMessage() for r in caplog.records if r.getMessage().startswith("re-created")]
    assert moved == [f"simulator replica {b} of {WS} is gone; its episodes go to replica {a}"]
    assert recreated and all(m.startswith(f"re-created {EPISODES // 2} episodes") for m in recreated)
    assert sim_replicas(mesh.client, WS, mesh.cfg.prefix) == [a]


def test_split_cuts_consecutive_runs_that_differ_by_one_at_most():
    assert split(8, 2) == [(0, 4), (4, 4)]
    assert split(7, 3) == [(0, 3), (3, 2), (5, 2)]
    assert split(2, 5) == [(0, 1), (1, 1)]


def test_up_with_sim_replicas_starts_more_simulators_of_the_same_workspaces():
    plan = default_services(["apartment"], sim_replicas=3)
    sims = [(name, args) for name, svc, args in plan if svc == "sim"]
    assert [name for name, _ in sims] == ["sim", "sim-2", "sim-3"]
    assert all(args == sims[0][1] for _, args in sims)
    assert [n for n, s, _ in plan if s != "sim"] == [n for n, s, _ in default_services(["apartment"]) if s != "sim"]
