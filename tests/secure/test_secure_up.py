"""``make up SECURE=1``: the router and the services as processes, each presenting its own
credentials to a secure router, and ``lmdpgn status --secure`` listing them."""

from __future__ import annotations

import subprocess
import sys

from services.mesh import processes
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import alive
from tests.conftest import free_port


def test_up_with_the_secure_profile_starts_each_service_under_its_own_principal(creds, tmp_path):
    port = free_port()
    cfg = MeshConfig(connect=[f"tls/127.0.0.1:{port}"], prefix=f"secup{port}", secure=str(creds))
    try:
        started = processes.up(cfg, [], timeout=60.0, run_dir=tmp_path, services=[("oracle", "oracle", ["serve", "oracle"])])
        assert started == ["router", "oracle"]
        with open_session(cfg) as session:  # the operator
            assert {s for s, _ in alive(session, cfg.prefix)} == {"router", "oracle"}
        status = subprocess.run([sys.executable, "-m", "services.cli", "status", "--connect", cfg.connect[0], "--prefix",
                                 cfg.prefix, "--secure", str(creds)], check=False, cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert status.returncode == 0, status.stderr
        assert {line.split()[0] for line in status.stdout.splitlines()[1:]} == {"router", "oracle"}
    finally:
        stopped = processes.down(run_dir=tmp_path)
    assert sorted(stopped) == ["oracle", "router"]
