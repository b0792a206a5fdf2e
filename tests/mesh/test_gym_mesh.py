"""The Gymnasium environment on the mesh and the PPO baseline scored by the evaluator, through a
real router on loopback with the real simulator ('apartment'), oracle and evaluation service,
wired as their ``main`` functions wire them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from protocol import keys
from protocol.evaluate import ScoreRequest
from protocol.sim import ObserveSpec
from services.evaluate.episodes import STABLE_FIELDS, evaluate, make_planner
from services.gym.env import PointNavEnv, PointNavVectorEnv
from services.mesh.runtime import RemoteError, ask
from tests.mesh.conftest import one_router_per_module, scoring_services

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]
mesh_cfg, router = one_router_per_module("gym")


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """oracle and evaluator (data folder ``tmp_path``) beside conftest's simulator."""
    with scoring_services(client, mesh_cfg, tmp_path) as mesh:
        yield mesh


def policy(safe, t: int) -> int:
    """A deterministic policy that also takes theta_o (the simulator's random turn) now and then."""
    safe = np.flatnonzero(safe)
    return 0 if t % 3 == 2 or safe.size == 0 else int(safe[t % safe.size])


def test_the_mesh_backend_gives_the_in_process_observations_rewards_and_infos(mesh):
    on_mesh = PointNavEnv(WS, "both", backend="mesh", session=mesh.session, prefix=mesh.prefix)
    here = PointNavEnv(WS, "both")
    (om, im), (oi, ii) = on_mesh.reset(seed=2), here.reset(seed=2)
    for t in range(12):
        for k in ("fpv", "local_map", "safe"):
            np.testing.assert_array_equal(om[k], oi[k])
        assert im.keys() == ii.keys() and all(np.all(im[k] == ii[k]) for k in im if k != "episode_id")
        a = policy(om["safe"], t)
        om, rm, tm, um, im = on_mesh.step(a)
        oi, ri, ti, ui, ii = here.step(a)
        assert (rm, tm, um) == (pytest.approx(ri, abs=1e-12), ti, ui)
        if tm or um:
            break
    on_mesh.close()


def test_the_vector_env_on_the_mesh_steps_like_the_in_process_one(mesh):
    envs = [PointNavVectorEnv(3, WS, "local_map", backend=b, step_limit=2, session=mesh.session, prefix=mesh.prefix)
            for b in ("mesh", "inprocess")]
    outs = [e.reset(seed=5) for e in envs]
    for t in range(3):  # the third step autoresets into episodes k = 3..5
        actions = np.array([policy(s, t) for s in outs[0][0]["safe"]])
        outs = [e.step(actions) for e in envs]
        (om, rm, _, _, im), (oi, ri, _, _, ii) = outs
        np.testing.assert_array_equal(om["local_map"], oi["local_map"])
        np.testing.assert_allclose(rm, ri, atol=1e-12)
        np.testing.assert_array_equal(im["pose"], ii["pose"])
        outs = [(om,), (oi,)]
    assert list(envs[0].episode_index) == list(envs[1].episode_index) == [3, 4, 5]


@dataclass
class SameAsGym:
    """The test's policy as a ``Planner`` for ``evaluate``."""

    name: str = "same"
    observe: ObserveSpec = field(default_factory=lambda: ObserveSpec(fpv=False, local_map=False))

    def act(self, states, obs, index):
        return [policy(s.safe, s.step) for s in states]


@pytest.mark.parametrize("backend", ["inprocess", "mesh"])
def test_gym_episodes_are_the_episodes_of_lmdpgn_eval_for_the_same_seed(mesh, backend):
    _, records = evaluate(mesh.session, WS, SameAsGym(), episodes=4, seed=3, prefix=mesh.prefix)
    env = PointNavEnv(WS, "local_map", backend=backend, session=mesh.session, prefix=mesh.prefix)
    for k, record in enumerate(records):
        obs, info = env.reset(seed=3) if k == 0 else env.reset()
        poses, t = [tuple(info["pose"])], 0
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs["safe"], t))
            poses.append(tuple(info["pose"]))
            t += 1
            if terminated or truncated:
                break
        assert poses == [tuple(p) for p in record["trajectory"]]
        assert (info["success"], info["steps"]) == (record["success"], record["steps"])
        assert info["path_length_m"] == pytest.approx(record["path_length_m"])
    env.close()


def test_a_tiny_ppo_trained_by_the_command_is_scored_by_the_evaluator_as_ppo_name(mesh):
    cmd = [sys.executable, "-m", "services.cli", "train", "ppo", "--workspace", WS, "--steps", "256", "--observation",
           "local_map", "--name", "tiny", "--n-envs", "4", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
           "--data-dir", str(mesh.data_dir), "--json"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    trained = json.loads(done.stdout)
    assert (trained["env_steps"], trained["name"]) == (256, "tiny")
    reply = ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(planner="ppo:tiny", episodes=6, seed=1), timeout=120,
                prefix=mesh.prefix, workspace=WS)
    assert (reply.planner, reply.episodes, reply.collisions_per_episode) == ("ppo:tiny", 6, 0.0)  # safe actions only
    planner = make_planner("ppo:tiny", mesh.session, WS, mesh.prefix, data_dir=str(mesh.data_dir))
    here, _ = evaluate(mesh.session, WS, planner, episodes=6, seed=1, prefix=mesh.prefix)
    def as_lists(d):
        return {k: list(d[k]) if k == "success_ci95" else d[k] for k in STABLE_FIELDS}
    assert as_lists(here) == as_lists(reply.model_dump())


def test_a_ppo_model_that_is_not_there_is_bad_request_on_planner(mesh):
    with pytest.raises(RemoteError) as err:
        ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(planner="ppo:absent", episodes=2, seed=1), timeout=30,
            prefix=mesh.prefix, workspace=WS)
    assert (err.value.code.value, err.value.field) == ("bad_request", "planner")
    assert "lmdpgn train ppo" in str(err.value)
