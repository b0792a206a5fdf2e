"""``PointNavVectorEnv`` as a Stable-Baselines3 ``VecEnv``: many episodes, one simulator call per step.

Stable-Baselines3 does not take a Gymnasium ``VectorEnv``; ``DummyVecEnv`` over single
environments would step the episodes one simulator call each. This adapter keeps the batch and
speaks SB3's conventions: ``reset()`` returns the observations alone (infos in ``reset_infos``),
``step_wait()`` returns ``(obs, rewards, dones, infos)`` with one info dict per episode, and a
finished episode's info carries ``terminal_observation`` and ``TimeLimit.truncated`` (so that PPO
bootstraps the value at the step limit) and ``is_success``.

Seeding: ``seed(s)`` (SB3 gives ``s + i`` to environment i; the vector env uses ``s``: its
sub-environment i then runs episode k = i of seed s) applies at the next ``reset()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from services.gym.env import PointNavVectorEnv

INFO_KEYS = ("episode_id", "pose", "geodesic_distance_m", "collided", "success", "is_success", "steps", "path_length_m")


def _per_env(infos: dict[str, Any], j: int) -> dict[str, Any]:
    return {k: infos[k][j] for k in INFO_KEYS if k in infos}


class Sb3VecEnv(VecEnv):
    def __init__(self, venv: PointNavVectorEnv):
        self.venv = venv
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seed = self._seeds[0]
        obs, infos = self.venv.reset(seed=seed)
        self.reset_infos = [_per_env(infos, j) for j in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        out = []
        for j in range(self.num_envs):
            if dones[j]:
                info = dict(infos["final_info"])
                info = {k: info[k][j] for k in INFO_KEYS if k in info}
                info["terminal_observation"] = infos["final_obs"][j]
                info["TimeLimit.truncated"] = bool(truncated[j] and not terminated[j])
            else:
                info = _per_env(infos, j)
            out.append(info)
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise NotImplementedError("the episodes of a PointNavVectorEnv are not separate environments")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)
