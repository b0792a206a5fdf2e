"""Rollout throughput with one and with two simulator replicas, measured in the same run.

A router in this process, simulator processes (two ``lmdpgn serve sim --workspace apartment``) on it,
and this process as the client: ``SpreadEpisodes`` (services/mesh/replicas.py), as the teacher's
trainer and the transfer module use it, resets ``--episodes`` episodes and steps them
``--steps`` times with a random safe action, each step rendering what the transfer module asks
for (first-person 64 x 64 and local map 51 x 51). Printed: episode-steps per second on one and on
two replicas, and the ratio. Both simulators run throughout; a round on one replica addresses one of them (the
other idles), a round on two spreads its episodes over both; rounds alternate, each seed run on
one and on two, and their final poses are checked equal (spreading changes no result).

On a machine of C cores shared with other work, two replicas gain at most min(2, C) over one, less
the client's own share (decoding the images, merging the replies) on the same cores.

    .venv/bin/python benchmarks/bench_replicas.py [--episodes 64] [--steps 20] [--rounds 6] [--fpv-size 64]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WS = "apartment"
PREFIX = "benchreplicas"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_sim(endpoint: str, cwd: str) -> subprocess.Popen:
    # cwd: a scratch folder, so that the simulator's geodesic cache (data/geodesic) goes there
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "sim", "--workspace", WS, "--connect", endpoint,
                             "--prefix", PREFIX], cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_replicas(session, n: int, timeout: float = 120.0) -> list[str]:
    from services.mesh.replicas import sim_replicas

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        live = sim_replicas(session, WS, PREFIX)
        if len(live) == n:
            return live
        time.sleep(0.2)
    raise SystemExit(f"bench_replicas: {n} simulator replicas not live after {timeout:g} s")


def rollouts(session, replicas: int, episodes: int, steps: int, seed: int, fpv_size: int = 64) -> tuple[int, float, np.ndarray]:
    """One round on ``replicas`` of the live simulators: (episode-steps, seconds, final poses)."""
    from protocol.sim import ObserveSpec, ResetRequest, StepRequest
    from services.mesh.replicas import SpreadEpisodes

    spec = ObserveSpec(fpv=True, fpv_size=fpv_size, local_map=True, local_map_size=51)
    sim = SpreadEpisodes(session, WS, PREFIX, timeout=60.0, replicas=replicas)
    rng = np.random.default_rng([seed, 11])
    done_steps = 0
    t0 = time.perf_counter()
    obs = sim.reset(ResetRequest(count=episodes, seed=seed, step_limit=steps, observe=spec, tag="bench"))
    assert len({g.instance for g in sim.groups}) == replicas
    for _ in range(steps):
        live = [s for s in obs.states if not s.done]
        if not live:
            break
        actions = [int(rng.choice(np.flatnonzero(s.safe))) if any(s.safe) else 0 for s in live]
        obs = sim.step(StepRequest(episodes=[s.episode for s in live], actions=actions, observe=spec))
        done_steps += len(live)
    return done_steps, time.perf_counter() - t0, np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in obs.states])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=64, help="episodes per reset (default 64)")
    ap.add_argument("--steps", type=int, default=20, help="steps per episode (default 20)")
    ap.add_argument("--fpv-size", type=int, default=64, help="first-person image side, pixels (default 64, as distillation)")
    ap.add_argument("--rounds", type=int, default=6, help="rounds (one reset each) per replica count (default 6)")
    a = ap.parse_args()

    from services.mesh.config import MeshConfig, open_session

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = open_session(MeshConfig(listen=[endpoint], prefix=PREFIX), mode="router")
    client = open_session(MeshConfig(connect=[endpoint], prefix=PREFIX))
    procs: list[subprocess.Popen] = []
    scratch = tempfile.mkdtemp(prefix="bench_replicas_")
    try:
        procs += [_start_sim(endpoint, scratch), _start_sim(endpoint, scratch)]
        _wait_replicas(client, 2)
        for n in (1, 2):
            rollouts(client, n, 4, 2, 0)  # warm-up: imports, caches, the first connections
        totals = {1: [0, 0.0], 2: [0, 0.0]}
        same = True
        for r in range(a.rounds):  # interleaved, so that the shared machine's load hits both alike
            poses = {}
            for n in (1, 2) if r % 2 == 0 else (2, 1):
                steps, seconds, poses[n] = rollouts(client, n, a.episodes, a.steps, 100 + r, a.fpv_size)
                totals[n][0] += steps
                totals[n][1] += seconds
            same = same and np.array_equal(poses[1], poses[2])
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        client.close()
        router.close()
    print(f"rollouts on {WS}: {a.episodes} episodes x {a.steps} steps, {a.rounds} rounds interleaved, first-person {a.fpv_size} px and "
          f"local map 51 px each step, random safe actions; {os.cpu_count()} CPU cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    rate = {n: steps / seconds for n, (steps, seconds) in totals.items()}
    for n in (1, 2):
        print(f"  {n} replica{'s' if n > 1 else ' '}  {rate[n]:9.0f} episode-steps/s")
    print(f"  2 replicas / 1 replica: {rate[2] / rate[1]:.2f}x   (final poses equal: {same})")
    return 0 if same else 1

if __name__ == "__main__":
    sys.exit(main())
