"""Steps per second of the Gymnasium environments: one episode per call against many, in process
against the mesh, and the PPO update beside them (what a learner pays per step).

    python -m benchmarks.timings.bench_gym [--workspace apartment] [--seconds 5] [--ppo-steps 4096]

Baseline: ``PointNavEnv`` in process (one episode, one simulator call per step), measured in the
same run; the other rows print their ratio to it. The mesh rows start their own router, simulator
and oracle (free loopback port, own prefix) as processes (benchmarks/harness.py), and stop them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from benchmarks import harness


def rate(env, seconds: float, vector: bool) -> float:
    """Environment steps per second with uniformly random actions (fixed seed)."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if vector:
            env.step(rng.integers(0, 13, env.num_envs))
            n += env.num_envs
        else:
            _, _, terminated, truncated, _ = env.step(int(rng.integers(13)))
            n += 1
            if terminated or truncated:
                env.reset()
    return n / (time.perf_counter() - t0)


def ppo_rate(workspace: str, observation: str, steps: int) -> float:
    import torch
    from stable_baselines3 import PPO

    from services.ppo.train import Config, make_env

    torch.set_num_threads(1)
    config = Config(workspace=workspace, observation=observation)
    env = make_env(config)
    model = PPO("MultiInputPolicy", env, n_steps=config.n_steps, batch_size=config.batch_size, n_epochs=config.n_epochs,
                device="cpu", seed=0)
    t0 = time.perf_counter()
    model.learn(steps)
    env.close()
    return model.num_timesteps / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--seconds", type=float, default=5.0, help="measuring time per row")
    ap.add_argument("--ppo-steps", type=int, default=4096, help="PPO steps per PPO row (0: no PPO rows)")
    a = ap.parse_args()
    from services.gym.env import PointNavEnv, PointNavVectorEnv

    print(f"bench_gym: {a.workspace}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, {a.seconds:g} s a row")
    rows = []
    for obs in ("fpv", "local_map"):
        rows.append((f"single, in process, {obs}", rate(PointNavEnv(a.workspace, obs), a.seconds, False)))
        rows.append((f"vector x16, in process, {obs}", rate(PointNavVectorEnv(16, a.workspace, obs), a.seconds, True)))
        rows.append((f"vector x256, in process, {obs}", rate(PointNavVectorEnv(256, a.workspace, obs), a.seconds, True)))
    with harness.mesh_processes([a.workspace], ["sim", "oracle"], prefix=f"bgym{os.getpid()}") as mesh, \
            mesh.session(["sim", "oracle"]) as session:
        for obs in ("fpv", "local_map"):
            on_mesh = {"backend": "mesh", "session": session, "prefix": mesh.prefix}
            rows.append((f"single, mesh, {obs}", rate(PointNavEnv(a.workspace, obs, **on_mesh), a.seconds, False)))
            rows.append((f"vector x16, mesh, {obs}", rate(PointNavVectorEnv(16, a.workspace, obs, **on_mesh), a.seconds, True)))
            rows.append((f"vector x256, mesh, {obs}", rate(PointNavVectorEnv(256, a.workspace, obs, **on_mesh), a.seconds, True)))
    if a.ppo_steps:
        for obs in ("fpv", "local_map"):
            rows.append((f"PPO learn (x16, 1 thread), {obs}", ppo_rate(a.workspace, obs, a.ppo_steps)))
    harness.print_against(rows, "steps/s", digits=0)
    return 0

if __name__ == "__main__":
    sys.exit(main())
