"""Mesh fixtures: the real simulator serving 'apartment', wired as its ``main`` wires it."""

from __future__ import annotations

import itertools
import os
from contextlib import ExitStack, contextmanager
from pathlib import Path
from types import SimpleNamespace

import pytest

from protocol.limits import PLANNER_CALL_TIMEOUT_S
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, wait_for
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace


@pytest.fixture
def sim(router, mesh_cfg):
    """The Simulator whose handlers serve 'apartment' on the test's mesh."""
    simulator = Simulator({"apartment": host(load_workspace("apartment"), cache_dir=None)})
    with Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix) as svc:
        serve_simulator(svc, simulator)
        yield simulator


@contextmanager
def scoring_services(client, mesh_cfg: MeshConfig, data_dir: Path, planner_timeout_s: float = PLANNER_CALL_TIMEOUT_S):
    """The oracle and the evaluator (data folder ``data_dir``) beside the test's simulator, as their
    ``main`` functions wire them; yields (session, prefix, cfg, data_dir, evaluator's Service) once
    all three are live."""
    from services.evaluate.service import Evaluator, serve_evaluator
    from services.oracle.service import Oracle, serve_oracle

    with ExitStack() as stack:
        oracle_svc = stack.enter_context(Service(open_session(mesh_cfg), "oracle", prefix=mesh_cfg.prefix))
        serve_oracle(oracle_svc, Oracle(oracle_svc.session, mesh_cfg.prefix, cache_dir=None))
        eval_svc = stack.enter_context(Service(open_session(mesh_cfg), "evaluate", prefix=mesh_cfg.prefix))
        serve_evaluator(eval_svc, Evaluator(eval_svc.session, mesh_cfg.prefix, data_dir, planner_timeout_s=planner_timeout_s))
        wait_for(client, ["sim", "oracle", "evaluate"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield SimpleNamespace(session=client, prefix=mesh_cfg.prefix, cfg=mesh_cfg, data_dir=data_dir, evaluator=eval_svc)


@pytest.fixture(scope="module")
def module_router():
    """(config, session) of a router on a free loopback port, for a whole module (opening one takes
    about 0.5 s here): modules with many tests share it through ``one_router_per_module``."""
    from tests.conftest import free_port

    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{free_port()}"])
    session = open_session(MeshConfig(listen=cfg.connect, prefix="unused"), mode="router")
    yield cfg, session
    session.close()


def one_router_per_module(label: str):
    """``(mesh_cfg, router)`` fixtures for a module to assign at its top level: they override
    tests/conftest.py's so that the module's tests share ``module_router``, each still with a
    fresh key prefix of its own."""
    count = itertools.count()

    @pytest.fixture
    def mesh_cfg(module_router):
        cfg, _ = module_router
        return MeshConfig(connect=cfg.connect, prefix=f"{label}{os.getpid()}-{next(count)}")

    @pytest.fixture
    def router(module_router):
        return module_router[1]

    return mesh_cfg, router


TINY_FPV_SIZE = 32
"""side of the tiny FPV classifier's images, pixels"""


@pytest.fixture(scope="module")
def fpv_model(tmp_path_factory):
    """The file of a tiny FPV classifier of the apartment (one image per class, one epoch, 32 px),
    trained once per module in process, for tests that need a real embedding service cheaply."""
    from services.core import motion
    from services.embedding import train_fpv
    from services.embedding.artefacts import artefact_path
    from services.embedding.places import PlaceGrid
    from services.sim import render

    ws = load_workspace("apartment")
    data_dir = tmp_path_factory.mktemp("fpv")
    config = train_fpv.Config(workspace="apartment", data_dir=str(data_dir), epochs=1, per_class=1, val_per_class=1,
                              threads=1, width=8, image_size=TINY_FPV_SIZE, augment=False)
    train_fpv.train(config, lambda poses, kind, *, size, noise=False, seed=0: render.render_fpv(ws, poses, size=size),
                    PlaceGrid.from_bbox(ws.free_bbox()), lambda x, y: motion.disk_fits(ws, x, y))
    return artefact_path(config.models_dir, "apartment", "fpv")
