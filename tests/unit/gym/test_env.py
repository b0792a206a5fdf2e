"""The Gymnasium environments (services/gym) in process: Gymnasium's own checker, the same
episodes as the simulator hands ``lmdpgn eval``, the reward as geodesic progress, termination
and truncation, the vector form and the Stable-Baselines3 adapter (services/gym/sb3.py)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import services.gym  # noqa: F401  registers lmdpgn/PointNav-v0
from services.core import geodesic
from services.gym.env import BLOCK, PointNavEnv, PointNavVectorEnv, block_seed
from services.oracle.planner import best_actions
from services.sim.episodes import EpisodeTable
from services.sim.workspaces import load_workspace

WS = "apartment"


@pytest.fixture(scope="module")
def world():
    ws = load_workspace(WS)
    return ws, geodesic.distance_field(ws)


def first_safe(obs) -> int:
    return int(np.flatnonzero(obs["safe"])[0])


@pytest.mark.parametrize("observation", ["fpv", "local_map", "both"])
def test_gymnasium_env_checker_passes(observation):
    env = gymnasium.make("lmdpgn/PointNav-v0", workspace=WS, observation=observation)
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_observation_is_a_dict_of_uint8_images_and_the_safe_mask():
    env = gymnasium.make("lmdpgn/PointNav-v0", workspace=WS, observation="both")
    obs, info = env.reset(seed=0)
    assert env.action_space == gymnasium.spaces.Discrete(13)
    assert obs["fpv"].shape == (64, 64, 3) and obs["fpv"].dtype == np.uint8
    assert obs["local_map"].shape == (51, 51, 3) and obs["local_map"].dtype == np.uint8
    assert obs["safe"].shape == (13,) and set(np.unique(obs["safe"])) <= {0, 1}
    assert {"pose", "geodesic_distance_m", "collided"} <= set(info)
    env.close()


def test_seeded_resets_give_the_episodes_the_simulator_gives_lmdpgn_eval(world):
    ws, field = world
    n = 6
    eval_starts = np.stack([e.start for e in EpisodeTable(ws, field).reset(n, seed=7, step_limit=50)])
    env = PointNavEnv(WS, "fpv")
    starts = [env.reset(seed=7)[1]["pose"]] + [env.reset()[1]["pose"] for _ in range(n - 1)]
    np.testing.assert_array_equal(np.stack(starts), eval_starts)


def test_episodes_across_reset_chunks_and_blocks_are_the_simulators(world):
    """k = 0..39 spans three of the in-process backend's reset chunks; k = 1022..1025 a block
    boundary, after which the episodes are the simulator's of the derived seed."""
    from services.gym.backends import InProcess, Sight
    from services.gym.env import EpisodeStream

    ws, field = world
    venv = PointNavVectorEnv(40, WS, "local_map")
    _, info = venv.reset(seed=11)
    np.testing.assert_array_equal(info["pose"], [e.start for e in EpisodeTable(ws, field).reset(40, 11, 50)])
    stream = EpisodeStream(InProcess(WS, Sight(fpv=False)), seed=11, step_limit=50, tag="t")
    stream.next = BLOCK - 2
    b, ks = stream.take(4)
    assert ks == [1022, 1023, 1024, 1025]
    want = [e.start for e in EpisodeTable(ws, field).reset(BLOCK, 11, 50)[-2:]] + \
        [e.start for e in EpisodeTable(ws, field).reset(2, block_seed(11, 1), 50)]
    np.testing.assert_array_equal(b.poses, want)


def test_the_same_seed_and_actions_give_the_same_trajectory_and_theta_o_draws(world):
    """theta_o draws from the episode's own generator, as in the simulator under evaluation."""
    ws, field = world
    table = EpisodeTable(ws, field)
    ep = table.reset(1, seed=3, step_limit=50)[0]
    env = PointNavEnv(WS, "fpv")
    obs, info = env.reset(seed=3)
    for t in range(10):
        action = 0 if t % 2 else first_safe(obs)
        want = table.step([ep.id], [action])[0]
        obs, _, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(info["pose"], want.pose)
        if terminated or truncated:
            break


def test_episodes_beyond_the_first_block_come_from_a_derived_seed():
    assert block_seed(5, 0) == 5
    assert block_seed(5, 1) == block_seed(5, 1) != block_seed(5, 2)
    assert 0 <= block_seed(2**62, 3) < 2**63


def test_rewards_add_up_to_the_geodesic_progress_of_the_episode():
    env = PointNavEnv(WS, "local_map")
    obs, info = env.reset(seed=2)
    d0, total = info["geodesic_distance_m"], 0.0
    for _ in range(50):
        obs, r, terminated, truncated, info = env.step(first_safe(obs))
        total += r
        if terminated or truncated:
            break
    assert total == pytest.approx(d0 - info["geodesic_distance_m"], abs=1e-9)


def test_reaching_the_goal_terminates_with_the_success_bonus(world):
    ws, field = world
    env = PointNavEnv(WS, "local_map", success_bonus=1.0)
    _, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(50):
        before = info["geodesic_distance_m"]
        action = int(best_actions(ws, field, info["pose"][None], rng)[0])
        _, r, terminated, truncated, info = env.step(action)
        if terminated:
            break
    assert terminated and not truncated and info["success"]
    assert info["geodesic_distance_m"] <= 0.25
    assert r == pytest.approx(before - info["geodesic_distance_m"] + 1.0)


def test_the_step_limit_truncates():
    env = PointNavEnv(WS, "local_map", step_limit=3)
    obs, _ = env.reset(seed=4)
    ends = []
    for _ in range(3):
        obs, _, terminated, truncated, info = env.step(first_safe(obs))
        ends.append((terminated, truncated))
    assert ends[-1] == (False, True) and ends[:2] == [(False, False)] * 2 and info["steps"] == 3


def test_an_unsafe_action_is_carried_out_and_reported_as_a_collision():
    env = PointNavEnv(WS, "local_map")
    obs, _ = env.reset(seed=0)
    for _ in range(200):  # walk until some fixed action is unsafe, then take it
        unsafe = np.flatnonzero(obs["safe"][1:] == 0)
        if unsafe.size:
            break
        obs, _, terminated, truncated, _ = env.step(first_safe(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    obs, _, _, _, info = env.step(int(unsafe[0]) + 1)
    assert info["collided"]


def test_the_vector_env_runs_the_single_envs_episodes_and_autoresets_in_the_same_step():
    venv = gymnasium.make_vec("lmdpgn/PointNav-v0", num_envs=4, vectorization_mode="vector_entry_point", workspace=WS,
                              observation="local_map", step_limit=2)
    assert isinstance(venv, PointNavVectorEnv)
    obs, info = venv.reset(seed=9)
    single = PointNavEnv(WS, "local_map", step_limit=2)
    want = [single.reset(seed=9)[1]["pose"]] + [single.reset()[1]["pose"] for _ in range(7)]
    np.testing.assert_array_equal(info["pose"], np.stack(want[:4]))
    first = np.array([first_safe({"safe": s}) for s in obs["safe"]])
    venv.step(first)
    obs, _, terminated, truncated, info = venv.step(np.zeros(4, np.int64))
    assert (terminated | truncated).all() and info["_final_obs"].all()
    assert set(info["final_obs"][0]) == {"local_map", "safe"}
    np.testing.assert_array_equal(info["pose"], np.stack(want[4:8]))  # the next episodes, k = 4..7
    assert list(venv.unwrapped.episode_index) == [4, 5, 6, 7]


def test_a_vector_step_is_one_simulator_call_for_every_episode(monkeypatch):
    venv = PointNavVectorEnv(8, WS, "fpv")
    venv.reset(seed=0)
    calls = []
    real = venv.backend.step
    monkeypatch.setattr(venv.backend, "step", lambda ids, a: calls.append(len(ids)) or real(ids, a))
    venv.step(np.ones(8, np.int64))
    assert calls == [8]


def test_the_sb3_adapter_marks_time_limits_and_keeps_the_terminal_observation():
    from services.gym.sb3 import Sb3VecEnv

    vec = Sb3VecEnv(PointNavVectorEnv(2, WS, "local_map", step_limit=1))
    vec.seed(5)
    obs = vec.reset()
    assert obs["local_map"].shape == (2, 51, 51, 3)
    vec.step_async(np.array([first_safe({"safe": s}) for s in obs["safe"]]))
    obs, rewards, dones, infos = vec.step_wait()
    assert dones.all() and rewards.dtype == np.float32
    for info in infos:
        assert info["TimeLimit.truncated"] != info["is_success"]
        assert set(info["terminal_observation"]) == {"local_map", "safe"}
    vec.close()


def test_block_size_is_what_one_simulator_reset_starts():
    from protocol.sim import ResetRequest

    assert BLOCK == ResetRequest.model_fields["count"].metadata[1].le
