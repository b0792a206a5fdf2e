"""Faults: the simulator, a real subprocess, killed with SIGKILL in the middle of a job.

The job waits for it with the bounded back-off, the test starts it again, the job re-creates its
episodes with the same seeds and actions and its result equals an undisturbed run with the same
seed. The kill comes from inside the oracle's handler at its n-th request, so that it lands in
the middle of the job on any machine, however fast. Oracle and embedding run in this process.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from services import cli
from services.embedding.artefacts import artefact_path
from services.embedding.service import Embedder, serve_embedder
from services.mesh import retry
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.teacher import jobs, train
from services.teacher.nnql import NNQL
from tests.mesh.conftest import TINY_FPV_SIZE

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def mesh_cfg(module_router):
    """One prefix for the module: the simulator subprocess lives through all its tests."""
    cfg, _ = module_router
    return MeshConfig(connect=cfg.connect, prefix=f"faults{os.getpid()}")


@pytest.fixture(autouse=True)
def default_back_off(monkeypatch):
    """Each test starts with the default back-off (``--give-up-after`` sets it for the process)."""
    monkeypatch.setattr(retry, "_default_backoff", retry.BACKOFF_S)


@pytest.fixture(scope="module")
def client(module_router, mesh_cfg):
    session = open_session(mesh_cfg)
    yield session
    session.close()


class SimProcess:
    """``lmdpgn serve sim --workspace apartment`` as a subprocess of the test (its geodesic cache in
    ``cwd``, not in the repository's data/)."""

    def __init__(self, cfg, client, cwd: Path):
        self.cfg, self.client, self.cwd = cfg, client, cwd
        self.proc: subprocess.Popen | None = None
        self.starts = 0
        self.logs = itertools.count()
        self.kills = 0

    def start(self) -> None:
        env = {**{k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}, "PYTHONPATH": str(ROOT)}
        argv = [sys.executable, "-m", "services.cli", "serve", "sim", "--workspace", WS, "--connect", self.cfg.connect[0],
                "--prefix", self.cfg.prefix]
        with open(self.cwd / f"sim{next(self.logs)}.log", "wb") as log:
            self.proc = subprocess.Popen(argv, cwd=self.cwd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        self.starts += 1

    def start_and_wait(self) -> None:
        self.start()
        wait_for(self.client, ["sim"], timeout=60.0, prefix=self.cfg.prefix)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self.kills += 1

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture(scope="module")
def sim_process_of_module(mesh_cfg, client, tmp_path_factory):
    sim = SimProcess(mesh_cfg, client, tmp_path_factory.mktemp("sim"))
    sim.start_and_wait()
    yield sim
    sim.stop()


@pytest.fixture
def sim_process(sim_process_of_module):
    """The module's simulator, live, its kill and start counts from zero."""
    sim = sim_process_of_module
    if sim.proc.poll() is not None:  # a test left it dead
        sim.start_and_wait()
    sim.starts = sim.kills = 0
    return sim


class KillSwitch:
    """A handler that, at its ``at``-th request (counted from the first), SIGKILLs the simulator and
    (``restart``) starts it again in the background, then answers as ``handler``."""

    def __init__(self, handler, sim: SimProcess):
        self.handler, self.sim = handler, sim
        self.calls = 0
        self.at: int | None = None
        self.restart = True

    def __call__(self, req, **params):
        self.calls += 1
        if self.calls == self.at:
            self.sim.kill()
            if self.restart:
                threading.Thread(target=self.sim.start, daemon=True).start()
        return self.handler(req, **params)


@pytest.fixture
def oracle(mesh_cfg, client, sim_process):
    """The oracle, in this process, its ``best_action`` and ``reward`` behind kill switches."""
    session = open_session(mesh_cfg)
    o = Oracle(session, mesh_cfg.prefix, cache_dir=None)
    o.best_action = KillSwitch(o.best_action, sim_process)
    o.reward = KillSwitch(o.reward, sim_process)
    with Service(session, "oracle", prefix=mesh_cfg.prefix) as svc:
        serve_oracle(svc, o)
        wait_for(client, ["oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield o


def eval_argv(mesh_cfg, *extra: str) -> list[str]:
    return ["eval", "--planner", "oracle", "--workspace", WS, "--episodes", "3", "--seed", "5", "--json", "--in-process",
            "--connect", mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix, *extra]


def run_cli(argv, capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_eval_waits_for_a_killed_simulator_and_scores_as_an_undisturbed_run(oracle, sim_process, mesh_cfg, capsys, caplog):
    code, undisturbed, err = run_cli(eval_argv(mesh_cfg), capsys)
    assert code == 0, err
    oracle.best_action.at = oracle.best_action.calls + 4  # the 4th step of the next run
    with caplog.at_level(logging.WARNING, logger="lmdpgn"):
        code, disturbed, err = run_cli(eval_argv(mesh_cfg), capsys)
    assert code == 0, err
    assert sim_process.kills == 1 and sim_process.starts == 1
    assert json.loads(disturbed) == json.loads(undisturbed)
    said = caplog.text
    assert "lost the sim service (apartment)" in said and "retrying the sim service (apartment) in 0.5 s" in said
    assert "re-created 3 episodes" in said


def test_eval_that_loses_the_simulator_for_good_ends_with_one_sentence_and_exit_code_1(oracle, sim_process, mesh_cfg,
                                                                                      capsys):
    oracle.best_action.at, oracle.best_action.restart = 3, False
    code, out, err = run_cli(eval_argv(mesh_cfg, "--give-up-after", "1.5"), capsys)
    assert code == 1
    assert "Traceback" not in err and out == ""
    (line,) = [ln for ln in err.splitlines() if ln.startswith("lmdpgn:")]
    assert "gave up on the sim service (apartment) after waiting" in line


@pytest.fixture
def embedding(mesh_cfg, client, fpv_model, tmp_path):
    data_dir = tmp_path / "emb"
    dst = artefact_path(data_dir / "models", WS, "fpv")
    dst.parent.mkdir(parents=True)
    shutil.copy(fpv_model, dst)
    svc = Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix)
    serve_embedder(svc, Embedder(data_dir))
    wait_for(client, ["embedding"], timeout=10.0, prefix=mesh_cfg.prefix)
    yield svc
    svc.close()


def teacher_config(data_dir: Path) -> train.Config:
    return train.Config(workspace=WS, data_dir=str(data_dir), episodes=64, parallel=32, fpv_size=TINY_FPV_SIZE, h=0.03,
                        seed=2, checkpoint_s=1e9)


def test_teacher_training_waits_for_a_killed_simulator_and_learns_as_an_undisturbed_run(oracle, sim_process, embedding,
                                                                                        client, mesh_cfg, tmp_path, caplog):
    first = jobs.train_teacher(client, teacher_config(tmp_path / "a"), mesh_cfg.prefix, show_progress=False)
    rewards = oracle.reward.calls  # reward calls of one run: one per step
    assert first["finished"] and rewards >= 4
    oracle.reward.at = rewards + 2  # after the 2nd of the 4 steps of the next run's first round: mid-episode
    with caplog.at_level(logging.WARNING, logger="lmdpgn"):
        second = jobs.train_teacher(client, teacher_config(tmp_path / "b"), mesh_cfg.prefix, show_progress=False)
    assert "lost the sim service (apartment)" in caplog.text and "re-created 32 episodes" in caplog.text
    assert sim_process.kills == 1 and sim_process.starts == 1
    assert second["finished"] and (second["episodes"], second["transitions"]) == (first["episodes"], first["transitions"])
    a, _ = NNQL.load(train.teacher_path(tmp_path / "a", WS))
    b, _ = NNQL.load(train.teacher_path(tmp_path / "b", WS))
    assert a.n_centres == b.n_centres > 1
    np.testing.assert_array_equal(a.centres, b.centres)
    np.testing.assert_array_equal(a.q, b.q)
