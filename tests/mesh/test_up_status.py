"""`lmdpgn up`, `status` and `down` in every state (issue 18): named and foreign students,
simulator replicas, a killed service, two meshes from one checkout.

One mesh of real processes (router, two simulators of the apartment, a student named ``fast``)
serves the whole module: starting it takes seconds, reading it a fraction of one. A test that
changes it puts it back.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import pytest

from protocol import keys
from protocol.codec import encode
from protocol.mesh import HealthReply
from services.cli import main
from services.mesh import processes
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import alive
from tests.conftest import free_port

SIM = ["serve", "sim", "--workspace", "apartment"]
PLAN = [("sim", "sim", SIM), ("sim-2", "sim", SIM), ("student", "student", ["serve", "student", "--name", "fast"])]
"""the cheapest mesh with every case of naming: a replica beside its simulator, a student named other than mlp"""


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    """(config, run folder) of the module's mesh, started by ``processes.up`` as `lmdpgn up` starts one."""
    run_dir = tmp_path_factory.mktemp("run")
    port = free_port()
    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{port}"], prefix=f"up{port}")
    try:
        processes.up(cfg, ["apartment"], timeout=120.0, run_dir=run_dir, services=PLAN)
        yield cfg, run_dir
    finally:
        processes.down(run_dir)


def _mesh_flags(cfg: MeshConfig) -> list[str]:
    return ["--connect", ",".join(cfg.connect), "--prefix", cfg.prefix]


def _status(capsys, cfg: MeshConfig, run_dir: Path) -> tuple[int, list[str], str]:
    """(exit code, table lines, stderr) of `lmdpgn status` on the mesh."""
    capsys.readouterr()
    code = main(["status", "--run-dir", str(run_dir), *_mesh_flags(cfg)])
    out = capsys.readouterr()
    return code, out.out.splitlines(), out.err


def _cheap_plan(monkeypatch, plan: list[tuple[str, str, list[str]]]) -> None:
    # `lmdpgn up` starts all seven services (15 s here); the flags under test do not depend on which
    monkeypatch.setattr(processes, "default_services", lambda *args, **kwargs: plan)


@contextlib.contextmanager
def foreign_student(cfg: MeshConfig, name: str):
    """A student `up` did not start, as another language writes one: its token and a health
    reply that, like examples/foreign_student, says no pid."""
    session = open_session(cfg)
    reply = encode(HealthReply(service="student", instance=name, version="0.0.1", uptime_s=0.0))

    def answer(query):
        query.reply(query.key_expr, reply)
        query.drop()  # a query kept alive delays the final reply (services/mesh/runtime.py)

    queryable = session.declare_queryable(keys.HEALTH.key(cfg.prefix, service="student", instance=name), answer)
    token = session.liveliness().declare_token(keys.ALIVE.key(cfg.prefix, service="student", instance=name))
    try:
        deadline = time.monotonic() + 10.0
        while ("student", name) not in alive(session, cfg.prefix, service="student", timeout=1.0):
            assert time.monotonic() < deadline, "the foreign student's token is not seen after 10 s"
            time.sleep(0.02)
        yield
    finally:
        token.undeclare()
        queryable.undeclare()
        session.close()


def test_status_exits_0_after_up(mesh, capsys):
    code, lines, err = _status(capsys, *mesh)
    assert code == 0, err
    assert not [line for line in lines if "MISSING" in line or "NOT ANSWERING" in line]


def test_status_lists_a_student_by_its_name_and_not_as_missing(mesh, capsys):
    # a student's instance is its name, not {host}-{pid}: its health reply's pid is what matches it
    _, lines, _ = _status(capsys, *mesh)
    assert [line.split()[:2] for line in lines if line.startswith("student ")] == [["student", "fast"]]


def test_status_lists_both_simulator_replicas(mesh, capsys):
    _, lines, _ = _status(capsys, *mesh)
    assert len([line for line in lines if line.startswith("sim ") and "apartment" in line]) == 2


def test_a_foreign_student_is_listed_and_not_missing(mesh, capsys):
    cfg, run_dir = mesh
    with foreign_student(cfg, "ext"):
        code, lines, err = _status(capsys, cfg, run_dir)
    assert code == 0, err
    assert sorted(line.split()[1] for line in lines if line.startswith("student ")) == ["ext", "fast"]


def test_a_killed_replica_makes_status_exit_1_naming_exactly_it(mesh, capsys):
    # the other simulator stays live: only the pid ties the missing process to the missing instance
    cfg, run_dir = mesh
    os.kill(processes.pid_of(run_dir, "sim-2"), signal.SIGKILL)
    try:
        with contextlib.closing(open_session(cfg)) as session:
            deadline = time.monotonic() + 10.0
            while len(alive(session, cfg.prefix, service="sim", timeout=1.0)) > 1:
                assert time.monotonic() < deadline, "a killed simulator's token still listed after 10 s"
                time.sleep(0.02)
        code, lines, err = _status(capsys, cfg, run_dir)
        assert code == 1
        assert [line.split()[0] for line in lines if "MISSING" in line] == ["sim-2"]
        assert "not every service is up: sim-2;" in err
    finally:
        processes.up(cfg, ["apartment"], timeout=120.0, run_dir=run_dir, services=PLAN)


def test_two_meshes_run_from_one_checkout_and_down_stops_only_its_own(mesh, capsys, monkeypatch, tmp_path):
    cfg, run_dir = mesh
    _cheap_plan(monkeypatch, [("oracle", "oracle", ["serve", "oracle"])])
    other = MeshConfig(connect=[f"tcp/127.0.0.1:{free_port()}"], prefix=cfg.prefix)
    other_run = tmp_path / "run"
    try:
        up = main(["up", "--run-dir", str(other_run), "--data-dir", str(tmp_path / "data"), "--workspace", "apartment",
                   *_mesh_flags(other)])
        assert up == 0, capsys.readouterr().err
        assert _status(capsys, other, other_run)[0] == 0
        ours = {p.stem: int(p.read_text()) for p in run_dir.glob("*.pid")}
        assert main(["down", "--run-dir", str(other_run)]) == 0
        assert not list(other_run.glob("*.pid"))
        assert processes.running(run_dir, list(ours)) == list(ours)
        assert _status(capsys, cfg, run_dir)[0] == 0
    finally:
        processes.down(other_run)


def test_up_on_the_port_of_another_run_dirs_mesh_is_refused_in_one_sentence(mesh, capsys, monkeypatch, tmp_path):
    # joining would start a second copy of every service on the other mesh
    cfg, _ = mesh
    _cheap_plan(monkeypatch, [("sim", "sim", SIM)])
    capsys.readouterr()
    assert main(["up", "--run-dir", str(tmp_path), "--workspace", "apartment", *_mesh_flags(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert "another mesh" in err and "--connect" in err and len(err.splitlines()) == 1
    assert not list(tmp_path.glob("*.pid"))


def test_up_with_the_run_dir_of_another_running_mesh_is_refused_in_one_sentence(mesh, capsys, monkeypatch):
    # its pid files would pass for the new mesh's processes, which would then never start
    cfg, run_dir = mesh
    _cheap_plan(monkeypatch, PLAN)
    before = sorted(p.read_text() for p in run_dir.glob("*.pid"))
    capsys.readouterr()
    other = MeshConfig(connect=[f"tcp/127.0.0.1:{free_port()}"], prefix=cfg.prefix)
    assert main(["up", "--run-dir", str(run_dir), "--workspace", "apartment", *_mesh_flags(other)]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds another mesh" in err and "--run-dir" in err and len(err.splitlines()) == 1
    assert sorted(p.read_text() for p in run_dir.glob("*.pid")) == before


def test_up_hands_its_data_dir_to_every_service_and_its_run_dir_to_up(monkeypatch, tmp_path):
    from services.cli import mesh as cli_mesh

    seen = {}
    monkeypatch.setattr(processes, "up", lambda cfg, workspaces, **kwargs: seen.update(kwargs) or [])
    monkeypatch.setattr(cli_mesh, "run_status", lambda a: 0)
    assert main(["up", "--data-dir", str(tmp_path / "data"), "--run-dir", str(tmp_path / "run"), "--sim-replicas", "2"]) == 0
    assert seen["run_dir"] == tmp_path / "run"
    assert [name for name, _, _ in seen["services"]][:2] == ["sim", "sim-2"]
    assert all(args[-2:] == ["--data-dir", str(tmp_path / "data")] for _, _, args in seen["services"])
