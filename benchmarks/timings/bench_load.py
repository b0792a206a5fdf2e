"""The mesh under load: 8 concurrent clients for 30 s on each of ``oracle/{ws}/distance``,
``sim/{ws}/step``, ``teacher/{ws}/ranks`` and ``student/mlp/{ws}/act``, beside one client on
the same endpoint in the same run (issue 10).

Everything runs here, on a free loopback port: a router and the services (sim, oracle,
embedding, teacher, student), each a process of its own as ``make up`` starts them
(benchmarks/harness.py ``mesh_processes``), serving tiny models made in a temporary folder
first (a 32 px FPV classifier and an LMD classifier trained for one epoch on one image per
class, a teacher table of 2,048 hand-made centres, an untrained student MLP: the costs of the
mesh, not of big networks). The clients are threads of this process, each with its
own Zenoh session, each sending its next request as soon as the last is answered:

- distance: one pose;
- step: one episode of the client's own (a tag per client), with the default images (64 px
  first-person, 51 px local map); the next episode once it ends;
- ranks: one 32 px first-person image and its safe mask (the teacher asks the embedding
  service for its descriptor);
- act: one 51 px local map and its safe mask (the student asks the embedding service for phi
  and the descriptor).

Printed per endpoint and client count: requests, errors, p50 and p99 round trip (ms) and
throughput (requests/s); then the ratios 8 clients / 1 client; then one client's ``sim/step``
alone and while another client asks the largest render the limits allow, over and over (no
starvation, issue 10 item 4). Every error is counted, and the run exits 1 if there was any.

    python -m benchmarks.timings.bench_load [--seconds 30] [--clients 8] [--endpoints ...]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import harness

WS = "apartment"
PREFIX = "benchload"
ENDPOINTS = ("oracle/distance", "sim/step", "teacher/ranks", "student/act")
SERVICES = ("sim", "oracle", "embedding", "teacher", "student")
"""the services of the mesh under load (rows of services/mesh/table.py)"""
TEACHER_CENTRES = 2048
FPV_SIZE = 32
"""first-person side of the tiny classifier, pixels"""


def make_models(data_dir: Path) -> None:
    """Tiny artefacts of every kind the services serve, in ``data_dir``."""
    import torch

    from services.core import motion
    from services.embedding import train_fpv, train_lmd
    from services.embedding.artefacts import artefact_path, load_artefact
    from services.embedding.places import PlaceGrid
    from services.sim import localmap, render
    from services.sim.workspaces import load_workspace
    from services.student.mlp import build_mlp
    from services.student.train import FORMAT, save_student, student_path
    from services.teacher.nnql import NNQL
    from services.teacher.train import teacher_path

    ws = load_workspace(WS)
    grid = PlaceGrid.from_bbox(ws.free_bbox())

    def draw(poses, kind, *, size, noise=False, seed=0):
        return render.render_fpv(ws, poses, size=size) if kind == "fpv" else localmap.render_local_map(ws, poses, size=size)

    def fits(x, y):
        return motion.disk_fits(ws, x, y)

    tiny = {"workspace": WS, "data_dir": str(data_dir), "epochs": 1, "per_class": 1, "val_per_class": 1, "threads": 1,
            "augment": False}
    train_fpv.train(train_fpv.Config(**tiny, width=8, image_size=FPV_SIZE), draw, grid, fits)
    train_lmd.train(train_lmd.Config(**tiny, width=8, batch_size=16), draw, grid, fits)  # a few steps, not one
    rng = np.random.default_rng(0)
    centres = np.zeros((TEACHER_CENTRES, 600), np.float32)  # shaped as FPV embeddings: 1/r over 20 classes
    w = 1.0 / np.arange(1, 21)
    for row in centres:
        row[rng.choice(600, 20, replace=False)] = w / w.sum()
    NNQL.from_arrays(centres, rng.normal(0, 1, (TEACHER_CENTRES, 13)).astype(np.float32)).save(
        teacher_path(data_dir, WS), {"workspace": WS, "episodes": 0})
    torch.manual_seed(0)
    d_in = int(load_artefact(artefact_path(data_dir / "models", WS, "lmd"), WS, "lmd").meta["n_classes"])  # the LMD's length
    save_student(student_path(data_dir, WS, "mlp"), build_mlp(d_in), {"format": FORMAT, "workspace": WS, "name": "mlp",
                                                                      "d_in": d_in})


# -- the clients -----------------------------------------------------------------------------------

class Client:
    """One client: its own session, and the next request of its endpoint."""

    def __init__(self, cfg, endpoint: str, index: int, inputs: dict):
        from services.mesh.config import open_session

        self.session = open_session(cfg)
        self.endpoint = endpoint
        self.index = index
        self.inputs = inputs
        self.rng = np.random.default_rng(index)
        self.pool: list[str] = []
        self.round = 0

    def _ask(self, endpoint, request, **params):
        from services.mesh.runtime import ask

        return ask(self.session, endpoint, request, timeout=30.0, prefix=PREFIX, **params)

    def once(self) -> None:
        from protocol import keys
        from protocol.common import Image, NDArray, Pose
        from protocol.oracle import DistanceRequest
        from protocol.sim import ObserveSpec, ResetRequest, StepRequest
        from protocol.student import StudentActRequest
        from protocol.teacher import RanksRequest

        i = int(self.rng.integers(len(self.inputs["poses"])))
        if self.endpoint == "oracle/distance":
            x, y, psi = self.inputs["poses"][i]
            self._ask(keys.ORACLE_DISTANCE, DistanceRequest(poses=[Pose(x=x, y=y, psi=psi)]), workspace=WS)
        elif self.endpoint == "sim/step":
            if not self.pool:  # new episodes of this client's own, without images (not timed apart)
                self.round += 1
                obs = self._ask(keys.SIM_RESET, ResetRequest(count=16, seed=self.round, step_limit=50, tag=f"load{self.index}",
                                                             observe=ObserveSpec(fpv=False, local_map=False)), workspace=WS)
                self.pool = [s.episode for s in obs.states]
            reply = self._ask(keys.SIM_STEP, StepRequest(episodes=[self.pool[0]], actions=[int(self.rng.integers(13))]),
                              workspace=WS)
            if reply.states[0].done:
                self.pool.pop(0)
        elif self.endpoint == "teacher/ranks":
            fpv = self.inputs["fpv"][i:i + 1]
            self._ask(keys.TEACHER_RANKS, RanksRequest(images=Image(format="raw", array=NDArray.of(fpv)),
                                                       safe=NDArray.of(self.inputs["safe"][i:i + 1])), workspace=WS)
        else:
            maps = self.inputs["local_map"][i:i + 1]
            self._ask(keys.STUDENT_ACT, StudentActRequest(local_maps=Image(format="raw", array=NDArray.of(maps)),
                                                          safe=NDArray.of(self.inputs["safe"][i:i + 1])),
                      name="mlp", workspace=WS)

    def close(self) -> None:
        self.session.close()


def run_phase(cfg, endpoint: str, clients: int, seconds: float, inputs: dict) -> dict:
    """``clients`` clients on ``endpoint`` for ``seconds``: round trips (s) and errors."""
    pool = [Client(cfg, endpoint, 100 * clients + k, inputs) for k in range(clients)]
    times: list[list[float]] = [[] for _ in pool]
    errors: list[list[str]] = [[] for _ in pool]
    for k, c in enumerate(pool):  # warm up: first-use loading in the services, and each client's connection
        try:
            c.once()
        except Exception as exc:  # noqa: BLE001 - counted and shown like the others
            errors[k].append(f"{type(exc).__name__}: {exc}")
    start = threading.Barrier(len(pool) + 1)
    deadline = [0.0]

    def loop(k: int) -> None:
        start.wait()
        while time.perf_counter() < deadline[0]:
            t0 = time.perf_counter()
            try:
                pool[k].once()
            except Exception as exc:  # noqa: BLE001 - every failure is counted and shown
                errors[k].append(f"{type(exc).__name__}: {exc}")
                continue
            times[k].append(time.perf_counter() - t0)

    threads = [threading.Thread(target=loop, args=(k,), daemon=True) for k in range(len(pool))]
    for t in threads:
        t.start()
    deadline[0] = time.perf_counter() + seconds
    t_start = time.perf_counter()
    start.wait()
    for t in threads:
        t.join(seconds + 60.0)
    wall = time.perf_counter() - t_start
    for c in pool:
        c.close()
    rt = np.array([t for ts in times for t in ts])
    errs = [e for es in errors for e in es]
    return {"endpoint": endpoint, "clients": clients, "requests": int(rt.size), "errors": len(errs), "first_error": errs[0] if errs else "",
            "p50_ms": harness.percentile(rt, 50, harness.MS), "p99_ms": harness.percentile(rt, 99, harness.MS),
            "per_s": rt.size / wall}


def starvation(cfg, seconds: float, inputs: dict) -> tuple[np.ndarray, np.ndarray, int]:
    """One client's ``sim/step`` round trips (s) alone, then while another client renders the
    largest render the limits allow (4096 poses, 64 px images and 51 px local maps) over and over;
    and how many such renders were answered meanwhile."""
    from protocol import keys, limits
    from protocol.common import NDArray
    from protocol.sim import ObserveSpec, RenderRequest
    from services.mesh.runtime import ask

    cheap, heavy = Client(cfg, "sim/step", 900, inputs), Client(cfg, "sim/step", 901, inputs)
    poses = np.array(inputs["poses"])[np.arange(limits.MAX_BATCH) % len(inputs["poses"])]
    request = RenderRequest(poses=NDArray.of(poses), observe=ObserveSpec())

    def timed(until: float) -> list[float]:
        out = []
        while time.perf_counter() < until:
            t0 = time.perf_counter()
            cheap.once()
            out.append(time.perf_counter() - t0)
        return out

    alone = timed(time.perf_counter() + seconds)
    stop, renders = threading.Event(), [0]

    def render_loop() -> None:
        while not stop.is_set():
            ask(heavy.session, keys.SIM_RENDER, request, timeout=120.0, prefix=PREFIX, workspace=WS)
            renders[0] += 1
    thread = threading.Thread(target=render_loop, daemon=True)
    thread.start()
    during = timed(time.perf_counter() + seconds)
    stop.set()
    thread.join(120.0)
    cheap.close()
    heavy.close()
    return np.array(alone), np.array(during), renders[0]


def inputs_for_clients() -> dict:
    """Free poses of the apartment with their images and safe masks (rendered here, once)."""
    from services.core import motion
    from services.sim import localmap, render
    from services.sim.workspaces import load_workspace

    ws = load_workspace(WS)
    x0, y0, x1, y1 = ws.free_bbox()
    rng = np.random.default_rng(7)
    poses = np.stack([rng.uniform(x0, x1, 512), rng.uniform(y0, y1, 512), rng.uniform(0, 360, 512)], axis=1)
    poses = poses[motion.disk_fits(ws, poses[:, 0], poses[:, 1])][:64]
    return {"poses": [tuple(map(float, p)) for p in poses], "fpv": render.render_fpv(ws, poses, size=FPV_SIZE),
            "local_map": localmap.render_local_map(ws, poses), "safe": motion.safe_mask(ws, poses)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--seconds", type=float, default=30.0, help="duration of each phase, seconds (default 30)")
    ap.add_argument("--clients", type=int, default=8, help="concurrent clients of the loaded phase (default 8)")
    ap.add_argument("--endpoints", nargs="+", choices=ENDPOINTS, default=list(ENDPOINTS),
                    help="endpoints to load (default all four)")
    args = ap.parse_args()
    if args.seconds <= 0 or args.clients < 1:
        ap.error("--seconds must be > 0 and --clients >= 1")
    with tempfile.TemporaryDirectory(prefix="bench_load_") as tmp:
        t0 = time.perf_counter()
        make_models(Path(tmp))
        print(f"tiny models made in {time.perf_counter() - t0:.0f} s in {tmp}", flush=True)
        with harness.mesh_processes([WS], SERVICES, data_dir=tmp, prefix=PREFIX, timeout=120.0) as mesh:
            return measure(mesh.config(), args)


def measure(cfg, args) -> int:
    """The phases, the ratios and the starvation check against the running mesh of ``cfg``."""
    inputs = inputs_for_clients()
    rows = []
    print(f"{'endpoint':<16} {'clients':>7} {'requests':>8} {'errors':>6} {'p50_ms':>8} {'p99_ms':>8} {'req/s':>8}", flush=True)
    for ep in args.endpoints:
        for n in (1, args.clients):
            r = run_phase(cfg, ep, n, args.seconds, inputs)
            rows.append(r)
            print(f"{ep:<16} {n:>7} {r['requests']:>8} {r['errors']:>6} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} "
                  f"{r['per_s']:>8.1f}", flush=True)
            if r["errors"]:
                print(f"  first error: {r['first_error']}", flush=True)
    print(f"\nratios, {args.clients} clients / 1 client ({args.seconds:g} s each):")
    print(f"{'endpoint':<16} {'p50':>6} {'p99':>6} {'req/s':>6}")
    for one, many in zip(rows[::2], rows[1::2]):
        print(f"{one['endpoint']:<16} {harness.ratio(many['p50_ms'], one['p50_ms']):>6.2f} "
              f"{harness.ratio(many['p99_ms'], one['p99_ms']):>6.2f} {harness.ratio(many['per_s'], one['per_s']):>6.2f}")
    alone, during, renders = starvation(cfg, args.seconds, inputs)
    print(f"\nsim/step, one client, while another renders the largest render ({renders} answered in {args.seconds:g} s):")
    print(f"{'':<16} {'p50_ms':>8} {'p99_ms':>8} {'max_ms':>8}")
    for label, rt in (("alone", alone), ("during renders", during)):
        print(f"{label:<16} {harness.percentile(rt, 50, harness.MS):>8.2f} {harness.percentile(rt, 99, harness.MS):>8.2f} "
              f"{rt.max() * harness.MS:>8.1f}")
    total_errors = sum(r["errors"] for r in rows)
    print(f"errors: {total_errors}")
    return 1 if total_errors else 0

if __name__ == "__main__":
    raise SystemExit(main())
