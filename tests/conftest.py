"""Shared fixtures: a real Zenoh router on a free loopback port (no mock of Zenoh)."""

from __future__ import annotations

import socket

import pytest

from services.mesh.config import MeshConfig, open_session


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
