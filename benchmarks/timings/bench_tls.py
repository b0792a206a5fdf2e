"""The secure profile's cost: ``call`` round trips and throughput with TLS, mutual certificates,
user/password and the ACL on, beside plain TCP, measured in the same run.

A child process runs two routers on free loopback ports, a plain one (tcp/) and a secure one
(tls/, services/mesh/secure.py with credentials made here by deploy/certs/make_certs.sh), and on
each the runtime's ``Service`` answering ``embed/{ws}/lmd`` (principal ``embedding``); this
process calls both as a client (principal ``operator``), interleaved so that machine noise hits
both alike. Payloads (request and reply each) of 100 B, 10 KB and 150 KB. Printed per size:
median and p99 round trip (microseconds), throughput with ``--window`` calls in flight
(calls/s), and the ratios secure / plain.

On one host Zenoh moves payloads of 3 KB and more through shared memory, in both profiles;
the second run turns it off on both sides, as between hosts, where every byte crosses the link.

    python -m benchmarks.timings.bench_tls [--n 2000] [--window 16] [--shm on|off|both]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from benchmarks import harness

SIZES = [100, 10_000, 150_000]
PREFIX = "bench"


def _serve(plain: str, tls: str, creds: str, zenoh_file: str | None) -> list:
    """In the child: two routers, plain and secure, each with the runtime's Service on it."""
    from protocol import keys
    from protocol.common import NDArray
    from protocol.embedding import LmdEmbedReply
    from services.mesh.config import MeshConfig, open_session
    from services.mesh.runtime import Service

    arrays = {n: NDArray.of(np.zeros(max(1, (n - 60) // 4), dtype=np.float32)) for n in SIZES}

    def handler(req, workspace):
        return LmdEmbedReply(phi_deg=[0.0], rre=arrays[int(workspace[1:])], top1=[0], k=1)

    held = []
    try:
        for endpoint, secure in ((plain, None), (tls, creds)):
            held.append(harness.open_router(endpoint, PREFIX, secure=secure, config_file=zenoh_file))
            cfg = MeshConfig(connect=[endpoint], prefix=PREFIX, secure=secure, principal="embedding", config_file=zenoh_file)
            svc = Service(open_session(cfg), "embedding", instance="bench", prefix=PREFIX)
            svc.serve(keys.EMBED_LMD, handler)
            svc.ready()
            held.append(svc)
    except BaseException:
        harness.close_all(held)
        raise
    return held


def _throughput(session, key: str, payload: bytes, total: int, window: int) -> float:
    """Calls per second with ``window`` queries in flight (each reply read to its bytes)."""
    t0 = time.perf_counter()
    done = 0
    while done < total:
        batch = [session.get(key, payload=payload, timeout=10.0) for _ in range(min(window, total - done))]
        for replies in batch:
            for r in replies:
                r.ok.payload.to_bytes()
        done += len(batch)
    return total / (time.perf_counter() - t0)


def run(n: int, window: int, creds: Path, shm: bool) -> None:
    """One comparison: a server process with both routers, both client sessions here."""
    zenoh_file = None
    if not shm:
        zenoh_file = str(creds.parent / "no-shm.json5")
        Path(zenoh_file).write_text('{ scouting: { multicast: { enabled: false } }, transport: { shared_memory: { enabled: false } } }\n')
    plain_ep, tls_ep = harness.loopback("tcp"), harness.loopback("tls")
    with harness.serve_in_child(_serve, plain_ep, tls_ep, str(creds), zenoh_file), ExitStack() as sessions:
        plain = harness.Mesh(plain_ep, PREFIX).session(["embedding"], config_file=zenoh_file)
        sessions.enter_context(plain)
        secure = harness.Mesh(tls_ep, PREFIX).session(["embedding"], config_file=zenoh_file, secure=str(creds),
                                                      principal="operator")
        sessions.enter_context(secure)
        _compare({"plain": plain, "secure": secure}, n, window, shm)


def _compare(sessions: dict, n: int, window: int, shm: bool) -> None:
    from protocol import keys
    from protocol.codec import encode
    from protocol.common import Image, NDArray
    from protocol.embedding import LmdEmbedReply, LmdEmbedRequest
    from services.mesh.runtime import call

    print(f"call round trip, plain tcp/ vs secure tls/ + mutual certificates + user/password + ACL (n={n}, "
          f"throughput with {window} in flight, shared memory {'on, as on one host' if shm else 'off, as between hosts'})")
    print(f"{'payload':>8} {'tcp_p50':>8} {'tls_p50':>8} {'tcp_p99':>8} {'tls_p99':>8} {'p50_x':>6} {'p99_x':>6} "
          f"{'tcp_call/s':>10} {'tls_call/s':>10} {'thru_x':>6}")
    p50_ratio = {}
    for size in SIZES:
        side = max(1, int(np.sqrt(max(1, size - 80) / 3)))
        req = LmdEmbedRequest(maps=Image(format="raw", array=NDArray.of(np.zeros((1, side, side, 3), dtype=np.uint8))))
        key = keys.EMBED_LMD.key(PREFIX, workspace=f"s{size}")
        for session in sessions.values():  # warm both paths
            for _ in range(200):
                call(session, key, req, LmdEmbedReply, timeout=5.0)
        times = {name: [] for name in sessions}
        for _ in range(n):  # interleaved
            for name, session in sessions.items():
                t0 = time.perf_counter()
                call(session, key, req, LmdEmbedReply, timeout=5.0)
                times[name].append(time.perf_counter() - t0)
        thru = {name: _throughput(s, key, encode(req), n, window) for name, s in sessions.items()}
        p50 = {k: harness.percentile(v, 50, harness.US) for k, v in times.items()}
        p99 = {k: harness.percentile(v, 99, harness.US) for k, v in times.items()}
        p50_ratio[size] = harness.ratio(p50["secure"], p50["plain"])
        print(f"{size:>8} {p50['plain']:>8.0f} {p50['secure']:>8.0f} {p99['plain']:>8.0f} {p99['secure']:>8.0f} "
              f"{p50_ratio[size]:>6.2f} {harness.ratio(p99['secure'], p99['plain']):>6.2f} {thru['plain']:>10.0f} "
              f"{thru['secure']:>10.0f} {harness.ratio(thru['secure'], thru['plain']):>6.2f}")
    print(f"secure profile at 10 KB: median round trip {100 * (p50_ratio[10_000] - 1):+.0f}% over plain TCP")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips per payload size and profile")
    ap.add_argument("--window", type=int, default=16, help="calls in flight in the throughput runs")
    ap.add_argument("--shm", choices=["on", "off", "both"], default="both",
                    help="shared memory on both sides (one host), off (as between hosts), or both runs (default)")
    a = ap.parse_args()
    from services.mesh import secure

    creds = Path(tempfile.mkdtemp(prefix="bench-tls-")) / "out"
    subprocess.run(["bash", str(harness.ROOT / "deploy" / "certs" / "make_certs.sh"), "--out", str(creds), secure.OPERATOR, "embedding"],
                   check=True, capture_output=True, timeout=60)
    try:
        for shm in {"on": [True], "off": [False], "both": [True, False]}[a.shm]:
            run(a.n, a.window, creds, shm)
    finally:
        shutil.rmtree(creds.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
