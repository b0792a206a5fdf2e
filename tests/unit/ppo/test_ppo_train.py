"""A tiny PPO run (services/ppo/train.py) over the in-process Gymnasium environments: it trains,
saves its model and its curve, and its policy (services/ppo/policy.py) acts only among safe actions."""

from __future__ import annotations

import numpy as np

from services.gym.env import PointNavVectorEnv
from services.ppo.policy import PpoPolicy
from services.ppo.train import Config, train

WS = "apartment"


def test_a_tiny_ppo_trains_saves_its_curve_and_acts_only_among_safe_actions(tmp_path):
    config = Config(workspace=WS, observation="local_map", steps=256, n_envs=4, n_steps=64, batch_size=64, n_epochs=1,
                    name="tiny", data_dir=str(tmp_path))
    r = train(config)
    assert r["env_steps"] == 256 and (tmp_path / "models" / WS / "ppo-tiny.zip").is_file()
    assert (tmp_path / "runs").glob("*/curve.png") and list((tmp_path / "runs").glob("*/curve.csv"))
    policy = PpoPolicy(tmp_path, WS, "tiny")
    env = PointNavVectorEnv(16, WS, "local_map")
    obs, _ = env.reset(seed=1)
    actions = policy.act(None, obs["local_map"], obs["safe"].astype(bool))
    assert obs["safe"][np.arange(16), actions].all()
