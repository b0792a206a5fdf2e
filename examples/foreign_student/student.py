"""A foreign student: imports nothing of lmd-pgn, only zenoh, msgpack, numpy and the standard
library; it reads the wire contract at run time from ``protocol/schema/`` (``wire.py``).

1. download the data set page by page from ``{prefix}/kd/{ws}/dataset``;
2. fit its own model: a softmax regression from the local map descriptor (``KdSample.lmd``) to
   the 13 actions in the canonical frame of the map, by full-batch Adam on KL(target || model);
3. serve ``{prefix}/student/{name}/{ws}/act``: phi and descriptors of the maps from
   ``{prefix}/embed/{ws}/lmd``, the model's probabilities carried into the robot frame, an action
   drawn among the safe ones with probability proportional to p^(1/T) by the request's ``draws``
   (T = 0.2 where the request names none; argmax at 0); the token ``{prefix}/alive/student/{name}``
   and ``{prefix}/student/{name}/health`` announce it.

    python examples/foreign_student/student.py --name NAME --workspace W [--connect ENDPOINT]

Exit status 0 after SIGINT, SIGTERM or ``--max-seconds``; 2 when it cannot start (no router or
no data set within ``--wait`` seconds, the name taken, a data set it cannot use).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time

import numpy as np
import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # wire.py, also under python -I
from wire import NoReply, Wire, WireError, array

log = logging.getLogger("foreign-student")
VERSION = "foreign-student-0.2.0"
NUM_ACTIONS, N_TURNS = 13, 12  # 0 = theta_o (a random turn); k = 1..12 turn (k-1)*30 deg counter-clockwise
TEMPERATURE = 0.2  # this student's own, for a request that names none (StudentActRequest.temperature)


class Unavailable(Exception):
    """Not there yet (no router, no dataset service, an empty data set): worth another try."""


class Fatal(Exception):
    """Another try will not help."""


# ----------------------------------------------------------------------------------- 1. download
def download(session, wire: Wire, key: str, a: argparse.Namespace) -> dict:
    """Every usable sample of the data set, its arrays stacked; at most total/page + 3 pages."""
    lmd, target, safe, weight = [], [], [], []
    offset, pages, dropped, shift_ok, max_pages = 0, 0, 0, 0, 3
    while offset is not None and pages < max_pages:
        request = wire.encode("DatasetRequest", offset=offset, limit=a.page, merged=not a.raw)
        try:
            rep = wire.ask(session, key, request, "DatasetReply", a.timeout)
        except NoReply as exc:
            raise Unavailable(f"{exc}: is the transfer module (`lmdpgn serve distill`) running?") from None
        except WireError as exc:
            raise (Unavailable if exc.code in ("not_ready", "not_found") else Fatal)(exc.message) from None
        pages, max_pages = pages + 1, rep["total"] // a.page + 3  # a service that never says null cannot keep us
        for s in rep["samples"]:  # the schema checked them; their dtypes and shapes, said in words, here
            try:
                x, t, m = (array(s[f], f, d, 1) for f, d in (("lmd", "float32"), ("target", "float32"), ("safe", "bool")))
            except WireError:
                x = t = m = None
            if x is None or s["workspace"] != a.workspace or (lmd and x.shape != lmd[0].shape) or \
                    (t.size, m.size) != (NUM_ACTIONS, NUM_ACTIONS):
                dropped += 1
                continue
            shift_ok += int(shift_steps(s["phi_deg"])) == s["shift"]
            lmd.append(x), target.append(t), safe.append(m), weight.append(s.get("merged", 1))
        offset = rep["next_offset"]
    if offset is not None:
        raise Fatal(f"{key} has not ended after {pages} pages of {a.page}")
    if not lmd:
        raise Unavailable(f"the data set on {key} is empty ({dropped} unusable samples)")
    if dropped:
        log.warning("dropped %d unusable samples", dropped)
    if shift_ok != len(lmd):
        log.warning("%d of %d samples have a shift that is not floor(phi/30 + 0.5) mod 12: the frame convention differs",
                    len(lmd) - shift_ok, len(lmd))
    return {"lmd": np.stack(lmd).astype(np.float64), "target": np.stack(target).astype(np.float64),
            "safe": np.stack(safe), "merged": np.asarray(weight, dtype=np.float64), "pages": pages}


# ---------------------------------------------------------------------------------------- 2. fit
class SoftmaxRegression:
    """p(a | x) = softmax(x W + b) over the 13 actions of the canonical frame; x is the LMD."""

    def __init__(self, dim: int):
        self.W, self.b = np.zeros((dim, NUM_ACTIONS)), np.zeros(NUM_ACTIONS)

    def probs(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        z = x @ self.W + self.b
        z = z if mask is None else np.where(mask, z, -np.inf)
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)


def fit(data: dict, a: argparse.Namespace, stop: threading.Event) -> SoftmaxRegression:
    """Full-batch Adam (lr 0.05, L2 1e-4) on sum_i w_i KL(t_i || p_i), w_i the ``merged`` counts
    normalised. A sample's softmax runs over its safe actions (and any its target weighs), as the
    student restricts itself when it acts: nothing is spent on actions the bumper forbids."""
    x, t, w = data["lmd"], data["target"], data["merged"]
    keep = np.isfinite(x).all(axis=1) & np.isfinite(t).all(axis=1) & (t >= 0).all(axis=1) & (t.sum(axis=1) > 0)
    if not keep.any():
        raise Fatal("no sample of the data set has a usable target")
    x, t, w = x[keep], t[keep] / t[keep].sum(axis=1, keepdims=True), w[keep] / w[keep].sum()
    mask = data["safe"][keep] | (t > 0)
    model = SoftmaxRegression(x.shape[1])
    params, m1, m2, lr, l2 = [model.W, model.b], [0.0, 0.0], [0.0, 0.0], 0.05, 1e-4
    t0 = time.monotonic()
    for it in range(1, a.iters + 1):
        g = (model.probs(x, mask) - t) * w[:, None]  # d KL / d logits, weighted
        for i, grad in enumerate((x.T @ g + l2 * model.W, g.sum(axis=0))):
            m1[i] = 0.9 * m1[i] + 0.1 * grad
            m2[i] = 0.999 * m2[i] + 0.001 * grad * grad
            params[i] -= lr * (m1[i] / (1 - 0.9 ** it)) / (np.sqrt(m2[i] / (1 - 0.999 ** it)) + 1e-8)
        if stop.is_set() or time.monotonic() - t0 > a.train_seconds:
            break
    p = model.probs(x, mask)
    kl = float(w @ (t * (np.log(np.maximum(t, 1e-300)) - np.log(np.maximum(p, 1e-300)))).sum(axis=1))  # 0 log 0 = 0
    log.info("trained %d iterations in %.1f s on %d samples: KL %.4f, top-1 agreement %.3f", it, time.monotonic() - t0,
             len(x), kl, float(w @ (p.argmax(axis=1) == t.argmax(axis=1))))
    return model


# -------------------------------------------------------------------------------------- 3. serve
# KdSample.lmd, target and safe are in the canonical frame of the local map. phi (degrees,
# counter-clockwise, embed/{ws}/lmd's phi_deg) in whole 30-degree steps, m = floor(phi/30 + 0.5)
# mod 12, makes the change of frame a cyclic shift of actions 1..12 (0, theta_o, stays):
# canonical -> robot: robot k takes canonical 1 + ((k-1) - m) mod 12.
def shift_steps(phi_deg) -> np.ndarray:
    return np.mod(np.floor(np.asarray(phi_deg, dtype=np.float64) / 30.0 + 0.5), N_TURNS).astype(np.int64)


def canonical_to_robot(v: np.ndarray, phi_deg) -> np.ndarray:
    """(N, 13) rows in the canonical frame of their map -> the robot frame."""
    src = 1 + (np.arange(N_TURNS)[None, :] - shift_steps(phi_deg).reshape(-1, 1)) % N_TURNS
    out = v.copy()
    out[:, 1:] = np.take_along_axis(v, src, axis=1)
    return out


def choose(probs: np.ndarray, temperature: float, draws: np.ndarray) -> np.ndarray:
    """Actions (N,) of safe probabilities (N, 13): argmax at T = 0 (ties: the lowest index), else
    the first action whose cumulative weight p^(1/T) exceeds draw x total (StudentActRequest)."""
    if temperature == 0:
        return np.argmax(probs, axis=1)
    with np.errstate(divide="ignore"):
        logw = np.log(probs) / temperature
    top = logw.max(axis=1, keepdims=True)
    w = np.where(probs > 0, np.exp(logw - np.where(np.isfinite(top), top, 0.0)), 0.0)
    cum = np.cumsum(w, axis=1)
    pick = (cum <= draws[:, None] * cum[:, -1:]).sum(axis=1)
    last = w.shape[1] - 1 - np.argmax((w > 0)[:, ::-1], axis=1)  # a draw rounding carries to the total
    return np.where(cum[:, -1] > 0, np.minimum(pick, last), np.argmax(probs, axis=1))


class Student:
    """The act and health queryables and the liveliness token of one running student."""

    def __init__(self, session, wire: Wire, a: argparse.Namespace, model: SoftmaxRegression, alive_key: str):
        self.session, self.wire, self.a, self.model = session, wire, a, model
        self.embed_key = wire.key("embed/{workspace}/lmd", a.prefix, workspace=a.workspace)
        self.act_key = wire.key("student/{name}/{workspace}/act", a.prefix, name=a.name, workspace=a.workspace)
        self.health_key = wire.key("{service}/{instance}/health", a.prefix, service="student", instance=a.name)
        self.started, self.rng, self.lock = time.monotonic(), np.random.default_rng(), threading.Lock()
        self.served = [wire.serve(session, self.health_key, "HealthRequest", self.health),
                       wire.serve(session, self.act_key, "StudentActRequest", self.act)]
        self.token = session.liveliness().declare_token(alive_key)  # last: both endpoints answer

    def close(self) -> None:
        for thing in (self.token, *self.served):
            thing.undeclare()

    def health(self, _req: dict) -> bytes:
        return self.wire.encode("HealthReply", service="student", instance=self.a.name, version=VERSION,
                                uptime_s=time.monotonic() - self.started, workspaces=[self.a.workspace],
                                requests=sum(s.requests for s in self.served), errors=sum(s.errors for s in self.served),
                                endpoints=[self.health_key, self.act_key])

    def act(self, req: dict) -> bytes:
        maps = req["local_maps"]  # raw: uint8 (H, W, 3) or (N, H, W, 3); a png is one map
        shape = array(maps["array"], "local_maps.array", "uint8", (3, 4)).shape if maps["format"] == "raw" else (1, 1, 1)
        n = 1 if len(shape) == 3 else shape[0]
        safe = array(req["safe"], "safe", "bool", 2)
        if safe.shape != (n, NUM_ACTIONS):
            raise WireError("bad_request", f"safe: must be ({n}, 13) for {n} map(s), got {list(safe.shape)}", "safe")
        t = TEMPERATURE if req["temperature"] is None else float(req["temperature"])
        with self.lock:
            draws = self.rng.random(n) if req["draws"] is None else array(req["draws"], "draws", "float64", 1)
        if draws.shape != (n,) or not np.all((draws >= 0) & (draws < 1)):
            raise WireError("bad_request", f"draws: {n} numbers in [0, 1), one per map", "draws")
        phi, rre = self.embed(maps, n)
        robot = canonical_to_robot(self.model.probs(rre), phi) * safe
        probs = robot / np.maximum(robot.sum(axis=1, keepdims=True), 1e-300)  # a row with nothing safe stays 0
        actions = choose(probs, t, draws)
        actions[~safe.any(axis=1)] = 0  # nothing safe: theta_o, the simulator draws a free heading
        return self.wire.encode("StudentActReply", actions=actions.tolist(), probs=probs.astype(np.float32))

    def embed(self, maps: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
        """phi_deg (N,) and rre (N, D) of the local maps, from embed/{ws}/lmd."""
        try:
            rep = self.wire.ask(self.session, self.embed_key, self.wire.encode("LmdEmbedRequest", maps=maps, k=self.a.k),
                                "LmdEmbedReply", self.a.timeout)
        except NoReply as exc:
            raise WireError("not_ready", f"{exc}: the student needs the embedding service") from None
        except WireError as exc:
            if exc.code == "bad_request":  # their maps.x is our local_maps.x
                raise WireError("bad_request", exc.message, "local_maps" + (exc.field or "maps")[len("maps"):]) from None
            raise WireError("internal" if exc.code == "internal" else "not_ready", exc.message) from None
        try:
            rre = array(rep["rre"], "rre", "float32", 2)
            if len(rep["phi_deg"]) != n or rre.shape != (n, self.model.W.shape[0]):
                raise WireError("internal", f"{len(rep['phi_deg'])} phi and rre {list(rre.shape)} for {n} maps")
        except WireError as exc:
            raise WireError("internal", f"{self.embed_key} gave unusable phi_deg or rre: {exc.message}") from None
        return np.asarray(rep["phi_deg"], dtype=np.float64), rre.astype(np.float64)


# --------------------------------------------------------------------------------------- running
def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", required=True, help="the student's name in its keys")
    ap.add_argument("--workspace", required=True, help="the workspace whose data set it learns and whose maps it acts on")
    ap.add_argument("--connect", action="append", help="router endpoint(s) (env LMDPGN_CONNECT; tcp/127.0.0.1:7447)")
    ap.add_argument("--prefix", default=os.environ.get("LMDPGN_PREFIX") or "lmdpgn", help="key prefix (env LMDPGN_PREFIX)")
    ap.add_argument("--schema", default=None, help="folder of the schema files (default ../../protocol/schema)")
    ap.add_argument("--wait", type=float, default=120.0, help="seconds to wait for a router and a data set (default 120)")
    ap.add_argument("--max-seconds", type=float, default=0.0, help="stop after serving this long (0: until a signal)")
    ap.add_argument("--raw", action="store_true", help="learn from every raw sample, not the merged data set")
    ap.add_argument("--iters", type=int, default=400, help="full-batch Adam iterations (default 400)")
    ap.add_argument("--train-seconds", type=float, default=30.0, help="stop training after this long (default 30)")
    ap.add_argument("--page", type=int, default=1024, help="samples per DatasetRequest (default 1024)")
    ap.add_argument("--k", type=int, default=None, help="top-K asked of embed/{ws}/lmd (default: the service's own)")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply (default 10)")
    a = ap.parse_args(argv)
    a.connect = [e.strip() for v in a.connect or [os.environ.get("LMDPGN_CONNECT") or "tcp/127.0.0.1:7447"]
                 for e in v.split(",") if e.strip()]
    return a


def main(a: argparse.Namespace, stop: threading.Event) -> int:
    wire = Wire(a.schema)
    key = wire.key("kd/{workspace}/dataset", a.prefix, workspace=a.workspace)
    alive_key = wire.key("alive/{service}/{instance}", a.prefix, service="student", instance=a.name)
    conf = zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": a.connect},
                                               "scouting": {"multicast": {"enabled": False}}}))
    deadline, session = time.monotonic() + a.wait, None
    try:
        wire.message("DatasetRequest", limit=a.page)  # --page and --k within the schema's bounds
        wire.message("LmdEmbedRequest", maps={"format": "png", "png": b""}, k=a.k)
        while True:  # 1. a router and a non-empty data set within --wait seconds
            try:
                if session is None:
                    try:
                        session = zenoh.open(conf)
                    except zenoh.ZError as exc:  # no router there (yet)
                        raise Unavailable(f"no router at {', '.join(a.connect)} ({str(exc).split(' at ')[0]})") from None
                    if any(r.ok is not None for r in session.liveliness().get(alive_key, timeout=2.0)):
                        raise Fatal(f"{alive_key} is already live: choose another --name")
                data = download(session, wire, key, a)
                break
            except Unavailable as exc:
                if time.monotonic() >= deadline:
                    log.error("no usable data set on %s within --wait %g s (%s)", key, a.wait, exc)
                    return 2
                log.info("%s; trying again", exc)
                if stop.wait(min(2.0, max(0.0, deadline - time.monotonic()))):
                    return 0
        log.info("downloaded %d samples in %d page(s) from %s (they stand for %d raw samples)", len(data["lmd"]),
                 data["pages"], key, int(data["merged"].sum()))
        model = fit(data, a, stop)  # 2.
        if stop.is_set():
            return 0
        student = Student(session, wire, a, model, alive_key)  # 3.
        log.info("serving %s", student.act_key)
        stop.wait(a.max_seconds or None)
        student.close()
        log.info("stopped after %d requests", sum(s.requests for s in student.served))
        return 0
    except (Fatal, ValueError) as exc:  # ValueError: a request that would break the schema (--page, --k)
        log.error("%s", exc)
        return 2
    finally:
        if session is not None:
            session.close()


if __name__ == "__main__":
    args = parse_args()
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s %(levelname)s foreign-student {args.name}: %(message)s")
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    sys.exit(main(args, stopping))
