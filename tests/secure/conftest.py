"""Secure-profile fixtures: credentials made by deploy/certs/make_certs.sh (openssl) once per test
session, and a real router with TLS, mutual certificates, passwords and the ACL on a free
loopback port, one per module (its ACL names the module's key prefix)."""

from __future__ import annotations

import itertools
import os
import subprocess
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from services.mesh import secure
from services.mesh.config import MeshConfig, open_session
from tests.conftest import free_port
from tests.mesh.conftest import fpv_model  # noqa: F401  (a fixture of tests/mesh, used here too)

ROOT = Path(__file__).resolve().parents[2]
MAKE_CERTS = ROOT / "deploy" / "certs" / "make_certs.sh"
STUDENTS = ("mlp", "rogue")
"""a student that plays by the rules, and one whose principal attacks the mesh"""
_count = itertools.count()


def make_certs(out: Path, *principals: str, hosts: str = "") -> Path:
    subprocess.run(["bash", str(MAKE_CERTS), "--out", str(out), "--hosts", hosts, *principals], check=True,
                   capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="session")
def creds(tmp_path_factory) -> Path:
    """The mesh's credentials: CA, router, every principal with students mlp and rogue."""
    return make_certs(tmp_path_factory.mktemp("certs") / "out", *secure.principals(STUDENTS))


@pytest.fixture(scope="session")
def other_ca(tmp_path_factory) -> Path:
    """Credentials of another CA, with the same principal names (what a stranger can make)."""
    return make_certs(tmp_path_factory.mktemp("other") / "out", *secure.principals(STUDENTS))


@dataclass
class SecureMesh:
    endpoint: str
    prefix: str
    creds: Path
    router: object
    """the router's own session: local to the router, so the ACL does not filter it; it sees
    what passed the ACL's ingress checks"""

    def cfg(self, principal: str) -> MeshConfig:
        return MeshConfig(connect=[self.endpoint], prefix=self.prefix, secure=str(self.creds), principal=principal)

    def open(self, principal: str, **changes):
        return open_session(replace(self.cfg(principal), **changes))


@pytest.fixture(scope="module")
def secure_mesh(creds):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    prefix = f"sec{os.getpid()}-{next(_count)}"
    router = open_session(MeshConfig(listen=[endpoint], prefix=prefix, secure=str(creds)), mode="router")
    yield SecureMesh(endpoint, prefix, creds, router)
    router.close()
