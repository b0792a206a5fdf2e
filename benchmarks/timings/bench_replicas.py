"""Rollout throughput with one and with two simulator replicas, measured in the same run.

A router and two simulators (``lmdpgn serve sim --workspace apartment``, as ``lmdpgn up
--sim-replicas 2`` starts them) as processes on a free loopback port, and this process as the
client: ``SpreadEpisodes`` (services/mesh/replicas.py), as the teacher's trainer and the transfer
module use it, resets ``--episodes`` episodes and steps them ``--steps`` times with a random safe
action, each step rendering what the transfer module asks for (first-person 64 x 64 and local map
51 x 51). Printed: episode-steps per second on one replica (the baseline) and on two, and the
ratio. Both simulators run throughout; a round on one replica addresses one of them (the other
idles), a round on two spreads its episodes over both; rounds alternate, each seed run on one and
on two, and their final poses are checked equal (spreading changes no result).

On a machine of C cores shared with other work, two replicas gain at most min(2, C) over one, less
the client's own share (decoding the images, merging the replies) on the same cores.

    python -m benchmarks.timings.bench_replicas [--episodes 64] [--steps 20] [--rounds 6] [--fpv-size 64]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from benchmarks import harness

WS = "apartment"
PREFIX = "benchreplicas"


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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--episodes", type=int, default=64, help="episodes per reset (default 64)")
    ap.add_argument("--steps", type=int, default=20, help="steps per episode (default 20)")
    ap.add_argument("--fpv-size", type=int, default=64, help="first-person image side, pixels (default 64, as distillation)")
    ap.add_argument("--rounds", type=int, default=6, help="rounds (one reset each) per replica count (default 6)")
    a = ap.parse_args()

    from services.mesh.replicas import sim_replicas

    # the simulators run in the harness's scratch folder: their geodesic caches (data/geodesic) go there
    with harness.mesh_processes([WS], ["sim"], sim_replicas=2, prefix=PREFIX) as mesh, mesh.session(["sim"]) as client:
        live = sim_replicas(client, WS, PREFIX)
        if len(live) != 2:
            raise harness.NotReady(f"bench_replicas: {len(live)} simulator replicas of {WS} answer, not 2: {live}")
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
    print(f"rollouts on {WS}: {a.episodes} episodes x {a.steps} steps, {a.rounds} rounds interleaved, first-person {a.fpv_size} px and "
          f"local map 51 px each step, random safe actions; {os.cpu_count()} CPU cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    harness.print_against([("1 replica", totals[1][0] / totals[1][1]), ("2 replicas", totals[2][0] / totals[2][1])],
                          "steps/s", digits=0)
    print(f"final poses equal on 1 and on 2 replicas: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
