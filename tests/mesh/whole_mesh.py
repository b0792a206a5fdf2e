"""Every service of the mesh in one process, on a test's router, cheaply: the real handlers, wired as
each service's ``main`` wires them, over tiny models written into a data folder.

- sim: 'apartment' (no geodesic cache on disk);
- oracle: learns 'apartment' from the simulator on its first request;
- embedding: a tiny FPV classifier (the ``fpv_model`` fixture's file) and a tiny LMD classifier
  (``tiny_lmd_model``: one map per cell, one epoch, width 8);
- teacher: a table of 16 random centres over 600-dim states (``NNQL.from_arrays``);
- distill: a store of 24 samples of 6 places;
- student ``mlp``: the untrained MLP over the tiny LMD classifier's descriptor (its answers are not
  the point here, their shape is);
- evaluate: the evaluator, its planner timeout 1.5 s.

Used by the error-code tests and the fuzz test (tests/mesh/test_error_codes.py, test_fuzz.py).
"""

from __future__ import annotations

import shutil
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from protocol import keys
from protocol.actions import NUM_ACTIONS
from protocol.mesh import HealthRequest
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, ask, wait_for

WS = "apartment"
STUDENT = "mlp"
SERVICES = ("sim", "oracle", "embedding", "teacher", "distill", "student", "evaluate")


def tiny_lmd_model(data_dir: Path) -> Path:
    """Train the tiny LMD classifier of the apartment in process; the artefact's path."""
    from services.core import motion
    from services.embedding import train_lmd
    from services.embedding.artefacts import artefact_path
    from services.embedding.places import PlaceGrid
    from services.sim import localmap
    from services.sim.workspaces import load_workspace

    ws = load_workspace(WS)
    config = train_lmd.Config(workspace=WS, data_dir=str(data_dir), epochs=1, per_class=1, val_per_class=1, threads=1,
                              width=8, augment=False)

    def render(poses, kind, *, size, noise=False, seed=0):
        return localmap.render_local_map(ws, poses, size=size)

    train_lmd.train(config, render, PlaceGrid.from_bbox(ws.free_bbox()), lambda x, y: motion.disk_fits(ws, x, y))
    return artefact_path(config.models_dir, WS, "lmd")


def write_models(data_dir: Path, fpv_model: Path, lmd_model: Path) -> None:
    """The files every service reads, under ``data_dir``."""
    import torch

    from services.distill.store import KdStore, store_path
    from services.embedding.artefacts import artefact_path
    from services.student.mlp import build_mlp
    from services.student.train import FORMAT, save_student, student_path
    from services.teacher.nnql import NNQL
    from services.teacher.train import teacher_path

    for kind, src in (("fpv", fpv_model), ("lmd", lmd_model)):
        dst = artefact_path(data_dir / "models", WS, kind)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, dst)
    rng = np.random.default_rng(0)
    centres = rng.dirichlet(np.ones(600) * 0.05, 16).astype(np.float32)
    NNQL.from_arrays(centres, rng.normal(0.0, 1.0, (16, NUM_ACTIONS)).astype(np.float32)).save(
        teacher_path(data_dir, WS), {"workspace": WS, "episodes": 0})
    store = KdStore(workspace=WS, meta={"rounds": 1})
    base = rng.dirichlet(np.ones(50) * 0.1, 6).astype(np.float32)
    for i in range(24):
        t = rng.random(NUM_ACTIONS).astype(np.float32)
        store.add(f"kd-0-{i // 4}", i % 4, base[i % 6], float(rng.uniform(-180, 180)), t / t.sum(), rng.random(NUM_ACTIONS) < 0.6)
    store.save(store_path(data_dir, WS))
    d_in = int(torch.load(lmd_model, map_location="cpu", weights_only=True)["meta"]["n_classes"])  # the descriptor's length
    save_student(student_path(data_dir, WS, STUDENT), build_mlp(d_in),
                 {"format": FORMAT, "workspace": WS, "name": STUDENT, "d_in": d_in})


@contextmanager
def whole_mesh(cfg: MeshConfig, data_dir: Path):
    """Serve every service on ``cfg``'s router over ``data_dir`` (``write_models`` first); yields
    ``(client session, {service name: Service})`` once every service is live."""
    from services.distill.service import Datasets, serve_datasets
    from services.embedding.service import Embedder, serve_embedder
    from services.evaluate.service import Evaluator, serve_evaluator
    from services.oracle.service import Oracle, serve_oracle
    from services.sim.service import Simulator, host, serve_simulator
    from services.sim.workspaces import load_workspace
    from services.student.service import Student, serve_student
    from services.teacher.service import Teacher, serve_teacher

    with ExitStack() as stack:
        def service(name: str, instance: str | None = None) -> Service:
            return stack.enter_context(Service(open_session(cfg), name, instance=instance, prefix=cfg.prefix))

        svcs = {name: service(name, STUDENT if name == "student" else None) for name in SERVICES}
        serve_simulator(svcs["sim"], Simulator({WS: host(load_workspace(WS), cache_dir=None)}))
        serve_oracle(svcs["oracle"], Oracle(svcs["oracle"].session, cfg.prefix, cache_dir=None))
        serve_embedder(svcs["embedding"], Embedder(data_dir))
        serve_teacher(svcs["teacher"], Teacher(svcs["teacher"].session, data_dir, cfg.prefix))
        serve_datasets(svcs["distill"], Datasets(data_dir))
        serve_student(svcs["student"], Student(svcs["student"].session, STUDENT, data_dir, cfg.prefix))
        serve_evaluator(svcs["evaluate"], Evaluator(svcs["evaluate"].session, cfg.prefix, data_dir, planner_timeout_s=1.5))
        client = stack.enter_context(open_session(cfg))
        wait_for(client, SERVICES, timeout=30.0, prefix=cfg.prefix)
        wait_served(client, svcs)
        yield SimpleNamespace(session=client, services=svcs, prefix=cfg.prefix, data_dir=data_dir)


def wait_served(client, svcs: dict[str, Service], timeout: float = 30.0) -> None:
    """Return once every endpoint of every service answers through the router (a liveliness token
    is up before the endpoints declared after it have reached the router)."""
    deadline = time.monotonic() + timeout
    for name, svc in svcs.items():
        reply = ask(client, keys.HEALTH, HealthRequest(), timeout=10.0, prefix=svc.prefix, service=name, instance=svc.instance)
        for ke in reply.endpoints:
            key = ke.replace("*", WS)  # every `*` a service declares stands for a workspace
            while not list(client.get(key, payload=b"", timeout=2.0)):  # an error reply (bad_request) is an answer
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{key} is not served after {timeout:g} s")
                time.sleep(0.05)
