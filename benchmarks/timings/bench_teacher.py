"""The teacher's ``ranks`` through the mesh beside in-process, and NNQL query time by table size.

(a) ``teacher/{ws}/ranks`` with states given as embeddings: latency p50/p99 of one state, and
states per second at batch 256. The router and a teacher ``Service`` run in a spawned child (its
own GIL, torch threads 1); the client is this process. In-process means the same ``Teacher``
handler called directly here on the same request. The table is synthetic but shaped like a
trained one: 20,000 centres of dim 600, each a reciprocal-rank vector (20 random classes of 600
with weights 1/r, L1-normalised: L2 norm 0.35, as the FPV embedding), random Q, written with
``NNQL.save`` where the service looks for it. A "where the time goes" line splits the one-state
mesh call into NNQL ``q_values``, the rest of the handler, the codec (encode + decode of request
and reply, measured here) and what is left: transport and the server's worker hand-off.

(b) NNQL ``query`` time at 1,000, 10,000 and 100,000 centres of the same kind, batch 1 and 256,
one thread (bench_nnql compares it with numpy baselines on uniform vectors).

Printed only: the machine is shared and noisy. BLAS/OpenMP threads are set to 1 before numpy is
imported, here and (by inheritance) in the child.

    python -m benchmarks.timings.bench_teacher [--centres 20000] [--seconds 10] [--nnql-sizes 1000 10000 100000]
"""

from __future__ import annotations

from benchmarks import harness

harness.one_thread()  # before numpy, here and (by inheritance) in the child

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

PREFIX = "bench"
WORKSPACE = "bench"
DIM = 600
RRE_K = 20
"""classes per reciprocal-rank vector, as the embedding's rre_k"""
BATCH = 256
NNQL_SIZES = [1_000, 10_000, 100_000]
LATENCY_CALLS = 300
TARGET_RATIO = 0.50
"""mesh / in-process at batch 256: the bar bench_sim sets for batched mesh calls (the teacher's
issue sets none of its own)"""


def rre_like(n: int, rng: np.random.Generator) -> np.ndarray:
    """float32 (n, 600): per row RRE_K distinct random classes with weights 1/r (r = 1..RRE_K),
    L1-normalised, zeros elsewhere."""
    w = (1.0 / np.arange(1, RRE_K + 1)).astype(np.float32)
    w /= w.sum()
    out = np.zeros((n, DIM), np.float32)
    for r0 in range(0, n, 10_000):  # chunks keep the random scratch small at 100k
        m = min(10_000, n - r0)
        cols = np.argpartition(rng.random((m, DIM), dtype=np.float32), RRE_K, axis=1)[:, :RRE_K]
        out[r0 + np.arange(m)[:, None], cols] = w
    return out


def safe_masks(n: int, rng: np.random.Generator) -> np.ndarray:
    """bool (n, 13), ~80% safe, at least one safe action per row."""
    from protocol.actions import NUM_ACTIONS

    safe = rng.random((n, NUM_ACTIONS)) < 0.8
    safe[~safe.any(axis=1), 0] = True
    return safe


def write_table(data_dir: Path, n_centres: int, rng: np.random.Generator) -> Path:
    from protocol.actions import NUM_ACTIONS
    from services.teacher.nnql import NNQL
    from services.teacher.train import teacher_path

    table = NNQL.from_arrays(rre_like(n_centres, rng), rng.normal(0.0, 1.0, (n_centres, NUM_ACTIONS)).astype(np.float32))
    return table.save(teacher_path(data_dir, WORKSPACE), meta={"workspace": WORKSPACE, "embedding_model": "synthetic"})


def _serve(cfg, data_dir: str) -> list:
    """In the child, beside the router: the teacher Service wired as its ``main`` wires it."""
    import torch

    from services.mesh.config import open_session
    from services.mesh.runtime import Service
    from services.teacher.service import Teacher, serve_teacher

    torch.set_num_threads(1)
    svc = Service(open_session(cfg), "teacher", prefix=PREFIX)
    serve_teacher(svc, Teacher(svc.session, data_dir, PREFIX))
    return [svc]


def bench_ranks(n_centres: int, seconds: float, rng: np.random.Generator) -> float:
    """Part (a); returns mesh / in-process throughput at batch 256. The table lives in a temporary
    folder, removed at the end."""
    with tempfile.TemporaryDirectory(prefix="bench_teacher_") as tmp:
        return _bench_ranks(Path(tmp), n_centres, seconds, rng)


def _bench_ranks(tmp: Path, n_centres: int, seconds: float, rng: np.random.Generator) -> float:
    from protocol import keys
    from protocol.codec import decode, encode
    from protocol.common import NDArray
    from protocol.teacher import RanksReply, RanksRequest
    from services.mesh.runtime import ask
    from services.teacher.service import Teacher

    t = time.perf_counter()
    path = write_table(tmp, n_centres, rng)
    print(f"(a) teacher/{WORKSPACE}/ranks, states as embeddings: {n_centres:,} synthetic RRE-like centres of dim "
          f"{DIM} at {path} ({path.stat().st_size / 1e6:.0f} MB, {time.perf_counter() - t:.1f} s to build); "
          "router + teacher Service in a spawned child, client here; torch threads 1 on both sides")

    with harness.router_in_child(_serve, str(tmp), prefix=PREFIX, name="teacher server") as mesh, \
            mesh.session(["teacher"], timeout=30.0) as session:
        local = Teacher(None, tmp, PREFIX)  # the session is used only for images, not sent here
        nnql, _ = local.model(WORKSPACE)

        def request(n: int) -> tuple[RanksRequest, np.ndarray]:
            x = rre_like(n, rng)
            return RanksRequest(states=NDArray.of(x), safe=NDArray.of(safe_masks(n, rng))), x

        def through_mesh(req: RanksRequest) -> RanksReply:
            return ask(session, keys.TEACHER_RANKS, req, timeout=60.0, prefix=PREFIX, workspace=WORKSPACE)

        req1, x1 = request(1)
        got, want = through_mesh(req1), local.ranks(req1, WORKSPACE)
        assert np.array_equal(got.ranks.to_numpy(), want.ranks.to_numpy()), "mesh and in-process answers differ"

        mesh_lat = harness.latencies(lambda: through_mesh(req1), LATENCY_CALLS, seconds)
        local_lat = harness.latencies(lambda: local.ranks(req1, WORKSPACE), LATENCY_CALLS, seconds)
        q_lat = harness.latencies(lambda: nnql.q_values(x1), LATENCY_CALLS, seconds)
        reply1 = local.ranks(req1, WORKSPACE)

        def codec() -> None:
            decode(encode(req1), RanksRequest)
            decode(encode(reply1), RanksReply)

        codec_lat = harness.latencies(codec, LATENCY_CALLS, seconds)
        p = lambda a, q: harness.percentile(a, q, harness.MS)  # noqa: E731
        print(f"{'one state':<10} {'calls':>5} {'p50_ms':>7} {'p99_ms':>7}")
        print(f"{'in-proc':<10} {len(local_lat):>5} {p(local_lat, 50):>7.2f} {p(local_lat, 99):>7.2f}")
        print(f"{'mesh':<10} {len(mesh_lat):>5} {p(mesh_lat, 50):>7.2f} {p(mesh_lat, 99):>7.2f}")
        print(f"mesh / in-process latency: p50 x{harness.ratio(p(mesh_lat, 50), p(local_lat, 50)):.1f}, "
              f"p99 x{harness.ratio(p(mesh_lat, 99), p(local_lat, 99)):.1f}")
        rest = p(mesh_lat, 50) - p(local_lat, 50) - p(codec_lat, 50)
        print(f"where the one-state p50 goes (ms): NNQL q_values {p(q_lat, 50):.2f}, rest of the handler "
              f"{p(local_lat, 50) - p(q_lat, 50):.2f}, codec {p(codec_lat, 50):.2f}, "
              f"transport + hand-off {rest:.2f}")

        req_b, _ = request(BATCH)
        local_rate = harness.rate(lambda: local.ranks(req_b, WORKSPACE), BATCH, seconds / 2, min_calls=3)
        mesh_rate = harness.rate(lambda: through_mesh(req_b), BATCH, seconds / 2, min_calls=3)
        print(f"\n{'batch':>5} {'in-proc st/s':>13} {'mesh st/s':>10} {'ratio':>6}")
        print(f"{BATCH:>5} {local_rate:>13.0f} {mesh_rate:>10.0f} {harness.ratio(mesh_rate, local_rate):>6.2f}")
    return harness.ratio(mesh_rate, local_rate)


def bench_nnql(rng: np.random.Generator, sizes: list[int]) -> None:
    """Part (b), at each table size of ``sizes``."""
    from protocol.actions import NUM_ACTIONS
    from services.teacher.nnql import NNQL

    print(f"\n(b) NNQL query (k nearest + weights), RRE-like centres of dim {DIM}, one thread; "
          "median and best over the repetitions")
    print(f"{'centres':>8} {'batch':>5} {'reps':>4} {'median_ms':>10} {'best_ms':>8} {'states/s':>9}")
    for size in sizes:
        table = NNQL.from_arrays(rre_like(size, rng), np.zeros((size, NUM_ACTIONS), np.float32))
        for batch in (1, BATCH):
            x = rre_like(batch, rng)
            calls = 50 if batch == 1 else (5 if size <= 10_000 else 3)
            t = harness.latencies(lambda: table.query(x), calls, 5.0) if batch == 1 else _few(lambda: table.query(x), calls)
            med = float(np.median(t))
            print(f"{size:>8} {batch:>5} {len(t):>4} {med * 1e3:>10.2f} {t.min() * 1e3:>8.2f} {batch / med:>9.0f}")


def _few(fn, calls: int) -> np.ndarray:
    """Seconds per call over ``calls`` calls after one warm-up (for the slow, batched queries)."""
    fn()
    out = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--centres", type=int, default=20_000, help="centres in the served table")
    ap.add_argument("--seconds", type=float, default=10.0, help="upper bound on each one-state latency run, s")
    ap.add_argument("--nnql-sizes", type=int, nargs="+", default=NNQL_SIZES, help="(b): table sizes (default 1000 10000 100000)")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    print(f"bench_teacher: torch {torch.__version__}, threads {torch.get_num_threads()}, {os.cpu_count()} cores")
    ratio = bench_ranks(a.centres, a.seconds, rng)
    bench_nnql(rng, a.nnql_sizes)
    print("\ntargets")
    v = "meets" if ratio >= TARGET_RATIO else "MISSES"
    print(f"  mesh / in-process throughput at batch {BATCH}: {100 * ratio:.0f}% ({v} the >= {100 * TARGET_RATIO:.0f}% "
          "bar of bench_sim; the teacher's issue sets no number)")
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
