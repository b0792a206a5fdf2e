"""Shared fixtures: a real Zenoh router on a free loopback port (no mock of Zenoh)."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from services.mesh.config import MeshConfig, open_session

HERE = Path(__file__).resolve().parent
ROUTER_FOLDERS = ("mesh", "secure", "smoke")
"""folders of tests/ whose every test starts a Zenoh router (or a whole mesh) on 127.0.0.1"""


def pytest_collection_modifyitems(config, items):
    """Mark each test of ``ROUTER_FOLDERS`` ``router``, so that ``pytest -m "not router"`` runs the rest.

    A test file directly in tests/unit/ is refused: pytest (import mode prepend, no ``__init__.py``)
    would put tests/unit/ on ``sys.path``, and its folders, named as the packages they test, would
    import as namespace packages: Stable-Baselines3 then takes tests/unit/gym/ for OpenAI Gym.
    """
    for item in items:
        path = Path(item.path).resolve()
        if path.parent == HERE / "unit":
            raise pytest.UsageError(f"{path}: a unit test goes into tests/unit/<package>/, not tests/unit/ itself")
        if HERE in path.parents and path.relative_to(HERE).parts[0] in ROUTER_FOLDERS:
            item.add_marker(pytest.mark.router)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mesh_cfg() -> MeshConfig:
    """A mesh config for one test: its own port and its own key prefix."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    return MeshConfig(connect=[ep], prefix=f"t{port}")


@pytest.fixture
def router(mesh_cfg):
    """A zenoh-python session in router mode on the test's port."""
    session = open_session(MeshConfig(listen=mesh_cfg.connect, prefix=mesh_cfg.prefix), mode="router")
    yield session
    session.close()


@pytest.fixture
def client(router, mesh_cfg):
    session = open_session(mesh_cfg)
    yield session
    session.close()
