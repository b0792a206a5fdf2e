"""Round-trip latency of ``call`` through the runtime beside a raw zenoh-python get/reply.

Both servers live in one child process behind a real router on a free loopback port; the
client is this process. Payloads (request and reply each) of 100 B, 10 KB and 150 KB. Printed:
median and p90 round trip in microseconds and the ratio runtime / raw, measured in the same run.
Target: the runtime adds at most 30% over raw Zenoh at 10 KB.

Where the overhead goes, also printed per size: ``server_us`` is a raw get carrying the encoded
request to the runtime's service, minus the raw round trip (the worker-thread hand-off, decode,
handler, encode on the server); ``codec_us`` is the client's encode + decode measured in process.

    python -m benchmarks.timings.bench_mesh [--n 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks import harness

SIZES = [100, 10_000, 150_000]
PREFIX = "bench"


def _serve(cfg) -> list:
    """In the child, beside the router: a raw queryable and the runtime's Service."""
    from protocol import keys
    from protocol.common import NDArray
    from protocol.embedding import LmdEmbedReply
    from services.mesh.config import open_session
    from services.mesh.runtime import Service

    raw_session = open_session(cfg)
    replies = {n: b"r" * n for n in SIZES}
    raw_q = raw_session.declare_queryable(f"{PREFIX}/raw/*", lambda q: q.reply(q.key_expr, replies[int(str(q.key_expr).rsplit("/", 1)[1])]),
                                          complete=True)
    svc = Service(open_session(cfg), "bench", instance="server", prefix=PREFIX)
    arrays = {n: NDArray.of(np.zeros(max(1, (n - 60) // 4), dtype=np.float32)) for n in SIZES}

    def handler(req, workspace):
        return LmdEmbedReply(phi_deg=[0.0], rre=arrays[int(workspace[1:])], top1=[0], k=1)

    svc.serve(keys.EMBED_LMD, handler)
    svc.ready()
    return [raw_session, raw_q, svc]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips per payload size and path")
    n = ap.parse_args().n
    with harness.router_in_child(_serve, prefix=PREFIX) as mesh, mesh.session(["bench"]) as session:
        run(session, n)


def run(session, n: int) -> None:
    from protocol import keys
    from protocol.codec import decode, encode
    from protocol.common import Image, NDArray
    from protocol.embedding import LmdEmbedReply, LmdEmbedRequest
    from services.mesh.runtime import call

    print(f"{'payload':>8} {'raw_us':>8} {'call_us':>8} {'raw_p90':>8} {'call_p90':>9} {'ratio':>6} {'server_us':>9} {'codec_us':>8}")
    ratios = {}
    for size in SIZES:
        side = max(1, int(np.sqrt(max(1, size - 80) / 3)))
        req = LmdEmbedRequest(maps=Image(format="raw", array=NDArray.of(np.zeros((1, side, side, 3), dtype=np.uint8))))
        raw_payload = b"q" * size
        raw_key = f"{PREFIX}/raw/{size}"
        key = keys.EMBED_LMD.key(PREFIX, workspace=f"s{size}")
        for _ in range(200):  # warm both paths
            list(session.get(raw_key, payload=raw_payload, timeout=5.0))
            call(session, key, req, LmdEmbedReply, timeout=5.0)
        encoded = encode(req)
        raw_t, call_t, svc_t = [], [], []
        for _ in range(n):  # interleave so that machine noise hits all alike
            t0 = time.perf_counter()
            for r in session.get(raw_key, payload=raw_payload, timeout=5.0):
                r.ok.payload.to_bytes()
            t1 = time.perf_counter()
            call(session, key, req, LmdEmbedReply, timeout=5.0)
            t2 = time.perf_counter()
            for r in session.get(key, payload=encoded, timeout=5.0):
                r.ok.payload.to_bytes()
            t3 = time.perf_counter()
            raw_t.append(t1 - t0)
            call_t.append(t2 - t1)
            svc_t.append(t3 - t2)
        reply_bytes = r.ok.payload.to_bytes()
        t0 = time.perf_counter()
        for _ in range(n):
            encode(req)
            decode(reply_bytes, LmdEmbedReply)
        codec_us = (time.perf_counter() - t0) / n * harness.US
        med_raw, med_call = harness.percentile(raw_t, 50, harness.US), harness.percentile(call_t, 50, harness.US)
        ratios[size] = harness.ratio(med_call, med_raw)
        server_us = harness.percentile(svc_t, 50, harness.US) - med_raw
        print(f"{size:>8} {med_raw:>8.0f} {med_call:>8.0f} {harness.percentile(raw_t, 90, harness.US):>8.0f} "
              f"{harness.percentile(call_t, 90, harness.US):>9.0f} {ratios[size]:>6.2f} {server_us:>9.0f} {codec_us:>8.0f}")
    verdict = "meets" if ratios[10_000] <= 1.30 else "MISSES"
    print(f"runtime overhead at 10 KB: {100 * (ratios[10_000] - 1):+.0f}% ({verdict} the <= +30% target)")


if __name__ == "__main__":
    main()
