"""Mesh fixtures: the real simulator serving 'apartment', wired as its ``main`` wires it."""

from __future__ import annotations

import pytest

from services.mesh.config import open_session
from services.mesh.runtime import Service
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace


@pytest.fixture
def sim(router, mesh_cfg):
    """The Simulator whose handlers serve 'apartment' on the test's mesh."""
    simulator = Simulator({"apartment": host(load_workspace("apartment"), cache_dir=None)})
    with Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix) as svc:
        serve_simulator(svc, simulator)
        yield simulator
