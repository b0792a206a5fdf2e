"""The oracle service through a real router on loopback: it learns each workspace from the
simulator over the mesh and answers distances, rewards and best actions.

Both services are wired as their ``main`` functions wire them (the simulator hosting
'apartment' only), on the test's own port and key prefix; geodesic fields are not cached on disk.
"""

from __future__ import annotations

import pytest

from protocol import keys
from protocol.common import ErrorCode, Pose
from protocol.oracle import (
    BestActionReply,
    BestActionRequest,
    DistanceReply,
    DistanceRequest,
    RewardReply,
    RewardRequest,
    Transition,
)
from protocol.sim import Observations, ObserveSpec, ResetRequest, StepRequest
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, call, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim.workspaces import load_workspace

WS = "apartment"
NO_IMAGES = ObserveSpec(fpv=False, local_map=False)


@pytest.fixture
def oracle(router, mesh_cfg):
    """The oracle on every workspace (the wiring of ``services/oracle/service.py:main``)."""
    session = open_session(mesh_cfg)
    orc = Oracle(session, mesh_cfg.prefix, cache_dir=None)
    with Service(session, "oracle", prefix=mesh_cfg.prefix) as svc:
        serve_oracle(svc, orc)
        yield orc


@pytest.fixture
def mesh(sim, oracle, client, mesh_cfg):
    wait_for(client, ["sim", "oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
    return client


def _starts(session, mesh_cfg, count: int, seed: int) -> Observations:
    return call(session, keys.SIM_RESET.key(mesh_cfg.prefix, workspace=WS),
                ResetRequest(count=count, seed=seed, observe=NO_IMAGES), Observations, timeout=10.0)


def test_oracle_learns_the_workspace_from_the_simulator_and_the_goal_is_at_distance_zero(mesh, mesh_cfg, oracle):
    assert WS not in oracle.known
    gx, gy = load_workspace(WS).goal
    reply = call(mesh, keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace=WS),
                 DistanceRequest(poses=[Pose(x=gx, y=gy, psi=0.0)]), DistanceReply, timeout=30.0)
    assert reply.distances_m[0] == pytest.approx(0.0, abs=0.15)
    assert WS in oracle.known  # learnt from sim/apartment/info, not from a file


def test_moving_closer_to_the_goal_gives_a_positive_reward(mesh, mesh_cfg):
    obs = _starts(mesh, mesh_cfg, count=4, seed=2)
    before = [s.pose for s in obs.states]
    best = call(mesh, keys.ORACLE_BEST_ACTION.key(mesh_cfg.prefix, workspace=WS),
                BestActionRequest(poses=before), BestActionReply, timeout=30.0)
    after = call(mesh, keys.SIM_STEP.key(mesh_cfg.prefix, workspace=WS),
                 StepRequest(episodes=[s.episode for s in obs.states], actions=best.actions, observe=NO_IMAGES),
                 Observations, timeout=10.0)
    transitions = [Transition(before=b, after=s.pose) for b, s in zip(before, after.states)]
    reply = call(mesh, keys.ORACLE_REWARD.key(mesh_cfg.prefix, workspace=WS),
                 RewardRequest(transitions=transitions), RewardReply, timeout=30.0)
    assert all(r > 0 for r in reply.rewards_m), reply.rewards_m
    for r, d0, d1 in zip(reply.rewards_m, best.distances_m, reply.distances_m):
        assert r == pytest.approx(d0 - d1, abs=1e-9)  # r = d(before) - d(after), metres


def test_best_action_is_a_safe_action(mesh, mesh_cfg):
    obs = _starts(mesh, mesh_cfg, count=16, seed=3)
    reply = call(mesh, keys.ORACLE_BEST_ACTION.key(mesh_cfg.prefix, workspace=WS),
                 BestActionRequest(poses=[s.pose for s in obs.states]), BestActionReply, timeout=30.0)
    assert len(reply.actions) == 16
    for state, action in zip(obs.states, reply.actions):
        assert 0 <= action <= 12 and state.safe[action], (state.pose, action)


def test_without_a_simulator_the_oracle_answers_not_ready_naming_lmdpgn_serve_sim(oracle, client, mesh_cfg):
    wait_for(client, ["oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
    with pytest.raises(RemoteError) as info:
        call(client, keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace=WS),
             DistanceRequest(poses=[Pose(x=1.0, y=1.0, psi=0.0)]), DistanceReply, timeout=30.0)
    assert info.value.code == ErrorCode.not_ready
    assert "lmdpgn serve sim" in info.value.error.message
