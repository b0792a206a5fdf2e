"""Services as real processes: liveliness after SIGKILL, clean exit on SIGTERM, up/down."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from services.mesh import processes
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import NoReply, alive, wait_for
from tests.conftest import free_port


def _lmdpgn(*args: str, cfg: MeshConfig) -> subprocess.Popen:
    argv = [sys.executable, "-m", "services.cli", *args, "--connect", ",".join(cfg.connect), "--prefix", cfg.prefix]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


@pytest.fixture
def oracle_process(router, client, mesh_cfg):
    proc = _lmdpgn("serve", "oracle", cfg=mesh_cfg)
    wait_for(client, ["oracle"], timeout=30.0, prefix=mesh_cfg.prefix)
    yield proc
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def test_sigkilled_service_disappears_from_liveliness(oracle_process, client, mesh_cfg):
    oracle_process.send_signal(signal.SIGKILL)
    t0 = time.monotonic()
    while any(s == "oracle" for s, _ in alive(client, mesh_cfg.prefix, timeout=1.0)):
        assert time.monotonic() - t0 < 10.0, "a killed service still listed after 10 s"
        time.sleep(0.001)
    gone_s = time.monotonic() - t0
    print(f"liveliness token gone {1000 * gone_s:.1f} ms after SIGKILL")
    assert gone_s < 10.0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_or_sigint_exits_zero_and_leaves_the_mesh(oracle_process, client, mesh_cfg, sig):
    oracle_process.send_signal(sig)
    assert oracle_process.wait(timeout=15) == 0
    assert all(s != "oracle" for s, _ in alive(client, mesh_cfg.prefix))


def test_status_lists_a_live_service_with_its_health(oracle_process, mesh_cfg):
    out = subprocess.run([sys.executable, "-m", "services.cli", "status", "--connect", ",".join(mesh_cfg.connect),
                          "--prefix", mesh_cfg.prefix], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert any(line.startswith("oracle ") for line in out.stdout.splitlines())


def test_up_starts_router_and_services_and_down_stops_exactly_them(tmp_path):
    port = free_port()
    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{port}"], prefix=f"up{port}")
    started = processes.up(cfg, [], timeout=60.0, run_dir=tmp_path, services=[("oracle", "oracle", ["serve", "oracle"])])
    try:
        assert started == ["router", "oracle"]
        pids = {p.stem: int(p.read_text()) for p in tmp_path.glob("*.pid")}
        assert set(pids) == {"router", "oracle"}
        session = open_session(cfg)
        try:
            assert {s for s, _ in alive(session, cfg.prefix)} >= {"router", "oracle"}
        finally:
            session.close()
    finally:
        stopped = processes.down(run_dir=tmp_path)
    assert sorted(stopped) == ["oracle", "router"]
    assert not list(tmp_path.glob("*.pid"))
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_up_names_the_service_that_fails_to_start(tmp_path):
    port = free_port()
    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{port}"], prefix=f"up{port}")
    try:
        with pytest.raises(NoReply, match=r"sim exited during start; see .*sim\.log"):
            processes.up(cfg, [], timeout=60.0, run_dir=tmp_path,
                         services=[("sim", "sim", ["serve", "sim", "--workspace", "no_such_workspace"])])
    finally:
        processes.down(run_dir=tmp_path)
