"""A person's mistakes at the command line that need a mesh or a whole process: a real router and
simulator on a free loopback port, or ``lmdpgn`` as a subprocess (a router, a service's process
name). One sentence on stderr, exit code 2, never a traceback. The cases that need neither:
tests/unit/cli/test_cli_mistakes.py.
"""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services import cli
from services.mesh import processes
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace
from tests.cli_run import ROOT, lmdpgn, lmdpgn_env, mesh_args, run
from tests.conftest import free_port


@pytest.fixture
def apartment(router, mesh_cfg):
    """A simulator serving 'apartment' on the test's mesh, in this process."""
    with Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix) as svc:
        serve_simulator(svc, Simulator({"apartment": host(load_workspace("apartment"), cache_dir=None)}))
        yield


def test_eval_on_a_workspace_nobody_serves_names_the_served_ones_and_lmdpgn_up(apartment, mesh_cfg, capsys):
    code, line = run(["eval", "--planner", "random", "--workspace", "ofice", *mesh_args(mesh_cfg)], capsys)
    assert code == 2
    assert "no simulator serves workspace 'ofice' (served now: apartment)" in line
    assert "did you mean 'office'?" in line and "lmdpgn up --workspace" in line


def test_eval_on_a_known_workspace_nobody_serves_says_how_to_host_it(apartment, mesh_cfg, capsys):
    code, line = run(["eval", "--planner", "random", "--workspace", "intel_lab", *mesh_args(mesh_cfg)], capsys)
    assert code == 2 and "host it with `lmdpgn up --workspace intel_lab`" in line


def test_a_router_on_a_port_in_use_says_so_at_once():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = lmdpgn("router", "--listen", f"tcp/127.0.0.1:{port}", "--prefix", "busy")
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"tcp/127.0.0.1:{port}: another program listens there already" in lines[0]


def test_status_exits_1_naming_a_service_up_started_that_is_gone(router, mesh_cfg, tmp_path, capsys):
    gone = subprocess.Popen(["true"])
    gone.wait()
    frozen = subprocess.Popen(["sleep", "30"])
    try:
        (tmp_path / "oracle.pid").write_text(f"{gone.pid}\n")
        (tmp_path / "teacher.pid").write_text(f"{frozen.pid}\n")
        code = cli.main(["status", "--run-dir", str(tmp_path), *mesh_args(mesh_cfg)])
        out, err = capsys.readouterr()
    finally:
        frozen.kill()
        frozen.wait()
    assert code == 1 and "Traceback" not in err
    assert "oracle     -" in out and f"MISSING: pid {gone.pid} exited" in out
    assert f"MISSING: pid {frozen.pid} runs but is not on the mesh" in out
    assert "not every service is up: oracle, teacher" in err


def test_up_on_a_running_mesh_starts_a_simulator_for_a_workspace_it_does_not_host(tmp_path):
    port = free_port()
    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{port}"], prefix=f"up{port}")
    plan = [("sim", "sim", ["serve", "sim", "--workspace", "tb3_world"])]
    try:
        assert processes.up(cfg, ["tb3_world"], timeout=60.0, run_dir=tmp_path, services=plan) == ["router", "sim"]
        started = processes.up(cfg, ["tb3_world", "apartment"], timeout=60.0, run_dir=tmp_path, services=plan)
        assert started == ["sim-apartment"]
        assert processes.up(cfg, ["tb3_world", "apartment"], timeout=60.0, run_dir=tmp_path, services=plan) == []
    finally:
        processes.down(run_dir=tmp_path)


@pytest.mark.skipif(shutil.which("pgrep") is None, reason="no pgrep here")
def test_a_service_process_is_found_by_pgrep_under_its_name(router, mesh_cfg):
    env = lmdpgn_env()
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "oracle", *mesh_args(mesh_cfg)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30.0
        while True:
            found = subprocess.run(["pgrep", "-x", "lmdpgn-oracle"], capture_output=True, text=True, check=False).stdout.split()
            if str(proc.pid) in found:
                break
            assert proc.poll() is None and time.monotonic() < deadline, "pgrep -x lmdpgn-oracle never found the service"
            time.sleep(0.1)
        cmdline = Path(f"/proc/{proc.pid}/cmdline").read_text().replace("\0", " ")
        assert cmdline.startswith("lmdpgn-oracle serve oracle")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)


def test_distill_under_a_student_nobody_serves_says_how_to_start_it(apartment, mesh_cfg, tmp_path, capsys):
    code, line = run(["distill", "--workspace", "apartment", "--behaviour", "student:nobody", "--data-dir", str(tmp_path),
                      *mesh_args(mesh_cfg)], capsys)
    assert code == 2 and "lmdpgn serve student --name nobody" in line
