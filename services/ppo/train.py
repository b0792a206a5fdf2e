"""Train the PPO baseline (Stable-Baselines3) on ``lmdpgn/PointNav-v0``: the end-to-end learner a
navigation researcher would pick instead of the teacher and its student, as Habitat's
PointNav baselines do. One file, top to bottom, as in CleanRL.

Environment
-----------
``PointNavVectorEnv`` (services/gym): ``n_envs`` episodes of ``step_limit`` (50, as evaluation)
steps, stepped in one simulator call, handed to SB3 by ``services.gym.sb3.Sb3VecEnv`` and
``VecMonitor``. Observation: the first-person image (``fpv``) or the local map (``local_map``),
and the safe mask. Training episodes are the simulator's starts of seed ``TRAIN_SEED + seed``,
never one of the small seeds ``lmdpgn eval`` tests on.

Reward (metres)
---------------
The teacher's (services/teacher/train.py): geodesic progress ``d(before) - d(after)`` plus
``success_bonus`` (1.0) on reaching the goal, minus ``collision_penalty`` (0) on a move that hit
something; so both learners are paid alike.

Policy and hyperparameters
--------------------------
SB3's ``MultiInputPolicy``: NatureCNN (Mnih et al. 2015) on the image (channels moved first by
SB3, pixels / 255), the safe mask flattened beside it, shared 2 x 64 heads. Hyperparameters are
RL Zoo's PPO for Atari (images, discrete actions): 128 steps per environment per rollout,
minibatches of 256, 4 epochs, lr 2.5e-4, clip 0.1, entropy 0.01, gamma 0.99, GAE lambda 0.95;
16 episodes at once (2,048 steps a rollout). The budget is whole rollouts: ``steps`` rounded up.
CPU only, ``threads`` (1) torch threads. The policy learns without the safe mask (plain PPO);
when scored it takes its most probable safe action (services/ppo/policy.py).

Files
-----
The model, ``{data_dir}/models/{ws}/ppo-{name}.zip``, and its metadata, ``ppo-{name}.json``
(environment steps, wall and CPU time, Config), written atomically; the learning curve (success of the
training episodes that ended in each rollout, against environment steps) as ``curve.csv`` and
``curve.png`` in ``{data_dir}/runs/{run}/``, as the teacher's.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from protocol import keys
from services.core import seeds
from services.core.atomic import write_atomic
from services.ppo.policy import FORMAT, meta_path, model_path

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

TRAIN_SEED = seeds.TRAINING
"""training episodes use simulator seeds from here on: far from the evaluation's seeds (0, 1, ...)"""


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace to train on"""
    observation: Literal["fpv", "local_map", "both"] = "fpv"
    """what the policy sees besides the safe mask: first-person images, local maps or both"""
    steps: int = 100_000
    """environment steps to train for (simulator steps over all parallel episodes; whole rollouts)"""
    name: str = ""
    """the model's name: models/{ws}/ppo-{name}.zip, scored as ppo:{name} (default: the observation)"""
    seed: int = 0
    """seed of the weights, the action sampling and the training episodes"""
    n_envs: int = 16
    """episodes stepped together, one simulator call per step"""
    n_steps: int = 128
    """steps per episode slot per rollout (RL Zoo Atari); a rollout is n_envs x n_steps steps"""
    batch_size: int = 256
    """minibatch size of the PPO updates"""
    n_epochs: int = 4
    """passes over each rollout"""
    learning_rate: float = 2.5e-4
    """Adam learning rate, constant"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_range: float = 0.1
    """PPO clipping of the probability ratio"""
    ent_coef: float = 0.01
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient clipping (L2 norm)"""
    success_bonus: float = 1.0
    """reward added on reaching the goal, metres of progress (the teacher's)"""
    collision_penalty: float = 0.0
    """reward subtracted when a move hits something (the teacher's: none)"""
    step_limit: int = 50
    """steps per training episode (as evaluation)"""
    fpv_size: int = 64
    """first-person image side, pixels"""
    local_map_size: int = 51
    """local map side, pixels (51 = 0.1 m per pixel)"""
    backend: Literal["inprocess", "mesh"] = "inprocess"
    """where the episodes run: the simulator's modules in this process, or the sim and oracle services"""
    threads: int = 1
    """torch CPU threads (the machine's other core serves others)"""
    data_dir: str = "data"
    """models/{ws}/ppo-{name}.zip and runs/{run}/ go here"""

    def __post_init__(self):
        self.name = self.name or self.observation
        keys.check_param("name", self.name)
        keys.check_param("workspace", self.workspace)
        for f in ("steps", "n_envs", "n_steps", "batch_size", "n_epochs", "step_limit"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")

    @property
    def model_path(self) -> Path:
        return model_path(self.data_dir, self.workspace, self.name)


def run_name(config: Config) -> str:
    return f"{config.workspace}__ppo_{config.name}__{config.seed}__{int(time.time())}"


CURVE_FIELDS = ("env_steps", "episodes", "success_rate", "return_m", "episode_steps", "seconds")


def make_env(config: Config, **mesh):
    """The SB3 vector environment of a config (``mesh``: ``session``/``connect``/``prefix`` for the mesh backend)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from services.gym.env import PointNavVectorEnv
    from services.gym.sb3 import Sb3VecEnv

    venv = PointNavVectorEnv(config.n_envs, config.workspace, config.observation, backend=config.backend,
                             step_limit=config.step_limit, fpv_size=config.fpv_size, local_map_size=config.local_map_size,
                             success_bonus=config.success_bonus, collision_penalty=config.collision_penalty, **mesh)
    return VecMonitor(Sb3VecEnv(venv))


def train(config: Config, progress: Callable[[int, dict], None] | None = None, **mesh) -> dict:
    """Train, save the model, its metadata and its curve; return the summary (the fields of ``--json``).

    ``progress(steps, row)`` is called after every rollout with the steps it added and its curve row.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(config.threads)
    name = run_name(config)
    run_dir = Path(config.data_dir) / "runs" / name
    run_dir.mkdir(parents=True, exist_ok=True)
    log.info("run %s: PPO on %s from %s, %d steps, %d episodes at once", name, config.workspace, config.observation,
             config.steps, config.n_envs)
    log.info("config %s", dataclasses.asdict(config))
    env = make_env(config, **mesh)
    t_start, cpu_start = time.monotonic(), time.process_time()

    class Curve(BaseCallback):
        """One curve row per rollout: the training episodes that ended in it."""

        def __init__(self, fh):
            super().__init__()
            self.fh, self.writer = fh, csv.writer(fh)
            self.ended: list[tuple[bool, float, int]] = []
            self.episodes = 0
            self.last_steps = 0
            self.rows: list[dict] = []

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done:
                    self.ended.append((bool(info["is_success"]), float(info["episode"]["r"]), int(info["episode"]["l"])))
            return True

        def _on_rollout_end(self) -> None:
            ok = np.array([e[0] for e in self.ended], dtype=float)
            self.episodes += len(self.ended)
            row = {"env_steps": int(self.num_timesteps), "episodes": self.episodes,
                   "success_rate": round(float(ok.mean()), 4) if ok.size else 0.0,
                   "return_m": round(float(np.mean([e[1] for e in self.ended])), 4) if self.ended else 0.0,
                   "episode_steps": round(float(np.mean([e[2] for e in self.ended])), 2) if self.ended else 0.0,
                   "seconds": round(time.monotonic() - t_start, 2)}
            self.writer.writerow([row[f] for f in CURVE_FIELDS])
            self.fh.flush()
            self.rows.append(row)
            self.ended = []
            if progress is not None:
                progress(int(self.num_timesteps) - self.last_steps, row)
            self.last_steps = int(self.num_timesteps)

    try:
        model = PPO("MultiInputPolicy", env, learning_rate=config.learning_rate, n_steps=config.n_steps,
                    batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
                    gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                    vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm, seed=config.seed, device="cpu", verbose=0)
        env.seed(TRAIN_SEED + config.seed)  # after PPO's own env.seed(seed): training starts are not test starts
        with open(run_dir / "curve.csv", "w", newline="") as fh:
            curve = Curve(fh)
            curve.writer.writerow(CURVE_FIELDS)
            model.learn(total_timesteps=config.steps, callback=curve)
    finally:
        env.close()
    seconds, cpu_seconds = time.monotonic() - t_start, time.process_time() - cpu_start
    buf = io.BytesIO()
    model.save(buf)
    write_atomic(config.model_path, lambda f: f.write(buf.getvalue()))
    last = curve.rows[-1] if curve.rows else {"success_rate": 0.0}
    meta = {"format": FORMAT, "workspace": config.workspace, "name": config.name, "observation": config.observation,
            "fpv_size": config.fpv_size, "local_map_size": config.local_map_size, "env_steps": int(model.num_timesteps),
            "episodes": curve.episodes, "train_seconds": round(seconds, 2), "cpu_seconds": round(cpu_seconds, 2),
            "run_name": name, "final_train_success": last["success_rate"], "config": dataclasses.asdict(config)}
    write_atomic(meta_path(config.data_dir, config.workspace, config.name),
                 lambda f: f.write(json.dumps(meta, indent=1).encode()))
    plot_curve(run_dir / "curve.csv", run_dir / "curve.png",
               f"PPO from {config.observation}, {config.workspace}, seed {config.seed}")
    log.info("trained %s: %d steps, %d episodes, %.0f s (%.0f s CPU) -> %s", name, model.num_timesteps, curve.episodes,
             seconds, cpu_seconds, config.model_path)
    return {"workspace": config.workspace, "name": config.name, "observation": config.observation,
            "env_steps": int(model.num_timesteps), "episodes": curve.episodes, "train_seconds": round(seconds, 2),
            "cpu_seconds": round(cpu_seconds, 2), "final_train_success": last["success_rate"],
            "model": str(config.model_path), "run_dir": str(run_dir)}


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """Success of the training episodes per rollout against environment steps, as a PNG beside the CSV."""
    from services.core.plot import line_plot

    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    line_plot(png_path, [int(r["env_steps"]) for r in rows],
              {"success rate (training episodes, per rollout)": [float(r["success_rate"]) for r in rows]},
              xlabel="environment steps", ylabel="rate", title=title,
              right={"return (m)": [float(r["return_m"]) for r in rows]}, right_label="return, metres")


if __name__ == "__main__":  # python -m services.ppo.train --workspace apartment --steps 4096
    from services.core.configs import parse_config

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print(json.dumps(train(parse_config(Config))))
