"""Simulator throughput: in-process, through the mesh, beside raw Zenoh; render time per image.

Printed in one run (nothing is asserted):

(a) steps per second of ``Simulator.step`` called directly, in this process pinned to one CPU,
    each step rendering a 64x64 first-person image and a 51x51 local map and applying the
    motion with the bumper, at batch sizes 1, 16, 64 (and 256, for the ratio in (b)) on
    'apartment'. Actions are uniform over each episode's safe mask; episodes use step_limit
    10,000, and one that reaches the goal is replaced by a fresh reset (not timed).
(b) the same steps through the mesh, 64 and 256 episodes per ``sim/{ws}/step`` request: the
    router and the simulator Service (wired as ``services/sim/service.py:main``) in a child
    process (multiprocessing spawn), the client here; and the ratio mesh / in-process.
(c) beside (b), a raw zenoh-python queryable in the same child replying pre-built bytes of the
    size of a step reply at that batch, to a get carrying as many bytes as the step request:
    raw round trip vs the step call, medians interleaved so that machine noise hits both alike.
(d) first-person render time per image in a batch of 16 at 224x224 (the paper profile) and at
    64x64, one CPU, best of several runs.

Targets, printed with a verdict: >= 2,000 steps/s in-process at 64x64 (batch 64); mesh
batched >= 50% of in-process at the same batch. BLAS/OpenMP threads are set to 1 before
numpy is imported; torch is not imported.

    python -m benchmarks.timings.bench_sim [--seconds 3] [--workspace apartment]
"""

from __future__ import annotations

from benchmarks import harness

harness.one_thread()  # before numpy: one core means one thread (the spawned child inherits it)

import argparse  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

PREFIX = "benchsim"
FPV_SIZE, LMAP_SIZE = 64, 51
STEP_LIMIT = 10_000
INPROC_BATCHES = [1, 16, 64, 256]
MESH_BATCHES = [64, 256]
TARGET_INPROC = 2000.0
TARGET_RATIO = 0.50


def _spec():
    from protocol.sim import ObserveSpec

    return ObserveSpec(fpv_size=FPV_SIZE, local_map_size=LMAP_SIZE)


class Episodes:
    """A fixed number of running episodes; a finished one is replaced by a fresh reset."""

    def __init__(self, reset, batch: int, seed: int):
        self._reset = reset  # ResetRequest -> Observations
        self._next_seed = seed + 1
        obs = reset(self._request(batch, seed))
        self.states = list(obs.states)
        self.rng = np.random.default_rng([seed, 99])

    def _request(self, count: int, seed: int):
        from protocol.sim import ObserveSpec, ResetRequest

        return ResetRequest(count=count, seed=seed, step_limit=STEP_LIMIT, observe=ObserveSpec(fpv=False, local_map=False))

    def ids(self) -> list[str]:
        return [s.episode for s in self.states]

    def actions(self) -> list[int]:
        return [int(self.rng.choice(np.flatnonzero(s.safe))) for s in self.states]

    def update(self, obs) -> int:
        """Take a step's states; reset the finished ones (untimed); return how many."""
        self.states = list(obs.states)
        n = 0
        for j, s in enumerate(self.states):
            if s.done:
                self.states[j] = self._reset(self._request(1, self._next_seed)).states[0]
                self._next_seed += 1
                n += 1
        return n


# -- (a) in-process ------------------------------------------------------------------------
def bench_inprocess(workspace: str, seconds: float) -> tuple[dict[int, float], dict[int, float], dict[int, tuple[int, int]]]:
    """steps/s and handler ms per call at each batch; wire sizes (request, reply) per batch."""
    from protocol.codec import encode
    from protocol.sim import StepRequest
    from services.sim.service import Simulator, host
    from services.sim.workspaces import load_workspace

    sim = Simulator({workspace: host(load_workspace(workspace), cache_dir=None)})
    reset = lambda req: sim.reset(req, workspace=workspace)  # noqa: E731
    spec = _spec()
    rate, call_ms, sizes = {}, {}, {}
    print(f"\n(a) in-process Simulator.step, one CPU, fpv {FPV_SIZE}x{FPV_SIZE} + local map {LMAP_SIZE}x{LMAP_SIZE} "
          f"+ motion, '{workspace}'")
    print(f"{'batch':>6} {'steps/s':>9} {'ms/call':>8} {'calls':>6} {'resets':>6} {'reply_KB':>9}")
    for batch in INPROC_BATCHES:
        eps = Episodes(reset, batch, seed=1000 + batch)
        for _ in range(3):  # warm: tables, scratch buffers
            eps.update(sim.step(StepRequest(episodes=eps.ids(), actions=eps.actions(), observe=spec), workspace=workspace))
        times, resets = [], 0
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline or len(times) < 5:
            req = StepRequest(episodes=eps.ids(), actions=eps.actions(), observe=spec)
            t0 = time.perf_counter()
            obs = sim.step(req, workspace=workspace)
            times.append(time.perf_counter() - t0)
            resets += eps.update(obs)
        rate[batch] = batch * len(times) / sum(times)
        call_ms[batch] = harness.percentile(times, 50, harness.MS)
        sizes[batch] = (len(encode(req)), len(encode(obs)))
        print(f"{batch:>6} {rate[batch]:>9.0f} {call_ms[batch]:>8.2f} {len(times):>6} {resets:>6} {sizes[batch][1] / 1024:>9.0f}")
    return rate, call_ms, sizes


# -- (b), (c) through the mesh -------------------------------------------------------------
def _serve(cfg, workspace: str, reply_sizes: list[int]) -> list:
    """Child, beside the router: the simulator Service wired as main wires it, and a raw queryable."""
    from services.mesh.config import open_session
    from services.mesh.runtime import Service
    from services.sim.service import Simulator, host, serve_simulator
    from services.sim.workspaces import load_workspace

    replies = {n: b"r" * n for n in reply_sizes}  # pre-built before any query
    raw_session = open_session(cfg)
    raw_q = raw_session.declare_queryable(
        f"{PREFIX}/raw/*", lambda q: q.reply(q.key_expr, replies[int(str(q.key_expr).rsplit("/", 1)[1])]), complete=True)
    hosted = {workspace: host(load_workspace(workspace), cache_dir=None)}
    sim = Simulator(hosted)
    svc = Service(open_session(cfg), "sim", prefix=PREFIX)
    serve_simulator(svc, sim)
    return [raw_session, raw_q, svc]


def bench_mesh(workspace: str, seconds: float, inproc: dict[int, float], handler_ms: dict[int, float],
               sizes: dict[int, tuple[int, int]]) -> dict[int, float]:
    from protocol import keys
    from protocol.sim import Observations, StepRequest
    from services.mesh.runtime import call

    ratios = {}
    with harness.router_in_child(_serve, workspace, [sizes[b][1] for b in MESH_BATCHES], prefix=PREFIX) as mesh, \
            mesh.session(["sim"], timeout=30.0) as session:
        step_key = keys.SIM_STEP.key(PREFIX, workspace=workspace)
        reset_key = keys.SIM_RESET.key(PREFIX, workspace=workspace)
        reset = lambda req: call(session, reset_key, req, Observations, timeout=60.0)  # noqa: E731
        spec = _spec()
        print("\n(b) through the mesh: router + sim Service in a spawned child, client here; "
              "(c) raw zenoh get/reply of the same sizes in the same child")
        print(f"{'batch':>6} {'req_B':>6} {'reply_KB':>9} {'mesh st/s':>10} {'in-proc st/s':>13} {'ratio':>6} "
              f"{'call_ms':>8} {'raw_ms':>7} {'handler_ms':>11} {'call-handler-raw':>17}")
        for batch in MESH_BATCHES:
            req_bytes, reply_bytes = sizes[batch]
            raw_key, raw_payload = f"{PREFIX}/raw/{reply_bytes}", b"q" * req_bytes
            eps = Episodes(reset, batch, seed=5000 + batch)
            for _ in range(3):  # warm both paths
                eps.update(call(session, step_key, StepRequest(episodes=eps.ids(), actions=eps.actions(), observe=spec),
                                Observations, timeout=60.0))
                for r in session.get(raw_key, payload=raw_payload, timeout=10.0):
                    r.ok.payload.to_bytes()
            call_t, raw_t = [], []
            deadline = time.perf_counter() + seconds
            while time.perf_counter() < deadline or len(call_t) < 5:
                req = StepRequest(episodes=eps.ids(), actions=eps.actions(), observe=spec)
                t0 = time.perf_counter()
                obs = call(session, step_key, req, Observations, timeout=60.0)
                t1 = time.perf_counter()
                for r in session.get(raw_key, payload=raw_payload, timeout=10.0):
                    r.ok.payload.to_bytes()
                t2 = time.perf_counter()
                call_t.append(t1 - t0)
                raw_t.append(t2 - t1)
                eps.update(obs)
            mesh_rate = batch * len(call_t) / sum(call_t)
            ratios[batch] = harness.ratio(mesh_rate, inproc[batch])
            med_call, med_raw = harness.percentile(call_t, 50, harness.MS), harness.percentile(raw_t, 50, harness.MS)
            print(f"{batch:>6} {req_bytes:>6} {reply_bytes / 1024:>9.0f} {mesh_rate:>10.0f} {inproc[batch]:>13.0f} "
                  f"{ratios[batch]:>6.2f} {med_call:>8.2f} {med_raw:>7.2f} {handler_ms[batch]:>11.2f} "
                  f"{med_call - handler_ms[batch] - med_raw:>17.2f}")
    return ratios


# -- (d) rendering -------------------------------------------------------------------------
def bench_render(workspace: str, repeats: int = 7) -> None:
    from services.core.geodesic import StartSampler
    from services.sim import render
    from services.sim.service import host
    from services.sim.workspaces import load_workspace

    h = host(load_workspace(workspace), cache_dir=None)
    poses = StartSampler(h.ws, h.field, h.ws.start_distance).sample(16, np.random.default_rng(0))
    print(f"\n(d) first-person render, batch of {len(poses)}, one CPU, best of {repeats}")
    print(f"{'size':>8} {'ms/image':>9}")
    for size in (224, 64):
        render.render_fpv(h.ws, poses, size=size)  # warm
        best = harness.best_of(lambda: render.render_fpv(h.ws, poses, size=size), repeats)
        print(f"{size:>4}x{size:<3} {harness.MS * best / len(poses):>9.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="timed seconds per batch size and path")
    ap.add_argument("--workspace", default="apartment")
    a = ap.parse_args()
    started = time.perf_counter()
    all_cpus = os.sched_getaffinity(0)
    one = {min(all_cpus)}
    print(f"bench_sim: workspace {a.workspace}, {a.seconds:g} s per measurement, {len(all_cpus)} CPUs, "
          f"BLAS/OpenMP threads {os.environ['OMP_NUM_THREADS']}")

    os.sched_setaffinity(0, one)
    inproc, handler_ms, sizes = bench_inprocess(a.workspace, a.seconds)
    os.sched_setaffinity(0, all_cpus)  # before spawning: the child would inherit one CPU
    ratios = bench_mesh(a.workspace, a.seconds, inproc, handler_ms, sizes)
    os.sched_setaffinity(0, one)
    bench_render(a.workspace)
    os.sched_setaffinity(0, all_cpus)

    print("\ntargets")
    v = "meets" if inproc[64] >= TARGET_INPROC else "MISSES"
    print(f"  in-process at {FPV_SIZE}x{FPV_SIZE}, batch 64: {inproc[64]:.0f} steps/s ({v} the >= {TARGET_INPROC:,.0f} target; "
          f"best batch {max(inproc, key=inproc.get)}: {max(inproc.values()):.0f})")
    for b, r in ratios.items():
        v = "meets" if r >= TARGET_RATIO else "MISSES"
        print(f"  mesh / in-process at batch {b}: {100 * r:.0f}% ({v} the >= {100 * TARGET_RATIO:.0f}% target)")
    print(f"torch imported: {'torch' in sys.modules}; total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
