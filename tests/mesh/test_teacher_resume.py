"""`lmdpgn train teacher` as a real process against a real mesh: killed with SIGKILL and restarted
with --resume it keeps every centre of its last checkpoint and goes on from its episode count;
SIGTERM ends it with a checkpoint, exit code 3 and one sentence naming --resume.

The simulator, oracle and embedding service (a tiny FPV classifier, trained once per module) run
in this process on the test's router; the trainer is a subprocess connected to it.
"""

from __future__ import annotations

import csv
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from services.embedding.artefacts import artefact_path
from services.embedding.service import Embedder, serve_embedder
from services.mesh.config import open_session
from services.mesh.runtime import Service, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.teacher.nnql import NNQL
from services.teacher.train import teacher_path

WS = "apartment"
FPV_SIZE = 32
EPISODES = 3840
PARALLEL = 128
"""train.Config's default: 30 rounds of 128 episodes"""
H = 0.03
"""NNQL bandwidth: the tiny classifier's states are ~0.05 apart (median of pairs), so the default 0.2
would make 3 centres and 'keeps every centre' would check little; 0.03 makes hundreds"""


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path, fpv_model):
    """sim (conftest), oracle and embedding on the test's mesh; the trainer's data folder is tmp_path/data."""
    data_dir = tmp_path / "data"
    dst = artefact_path(data_dir / "models", WS, "fpv")
    dst.parent.mkdir(parents=True)
    shutil.copy(fpv_model, dst)
    oracle_session = open_session(mesh_cfg)
    oracle = Service(oracle_session, "oracle", prefix=mesh_cfg.prefix)
    serve_oracle(oracle, Oracle(oracle_session, mesh_cfg.prefix, cache_dir=None))
    emb = Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix)
    serve_embedder(emb, Embedder(data_dir))
    wait_for(client, ["sim", "oracle", "embedding"], timeout=30.0, prefix=mesh_cfg.prefix)
    yield SimpleNamespace(cfg=mesh_cfg, data_dir=data_dir, logs=tmp_path)
    emb.close()
    oracle.close()


class Trainer:
    """One `lmdpgn train teacher --json` process; stdout and stderr go to files in ``logs``."""

    def __init__(self, mesh, name: str, *extra: str):
        self.out, self.err = mesh.logs / f"{name}.out", mesh.logs / f"{name}.err"
        argv = [sys.executable, "-m", "services.cli", "train", "teacher", "--workspace", WS,
                "--data-dir", str(mesh.data_dir), "--episodes", str(EPISODES), "--checkpoint-s", "0.5",
                "--fpv-size", str(FPV_SIZE), "--h", str(H), "--connect", ",".join(mesh.cfg.connect), "--prefix", mesh.cfg.prefix,
                "--json", *extra]
        with open(self.out, "wb") as out, open(self.err, "wb") as err:
            self.proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL)

    def stderr(self) -> str:
        return self.err.read_text()

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
            pytest.fail(f"the trainer did not end within {timeout:g} s; stderr:\n{self.stderr()[-3000:]}")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


@pytest.fixture
def trainers():
    """Every Trainer a test starts, killed at teardown if still running."""
    started: list[Trainer] = []
    yield started
    for t in started:
        t.kill()


def file_id(path: Path) -> tuple[int, int] | None:
    """(inode, mtime ns) of a file, None if absent: changes on every atomic replace."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns


def wait_for_checkpoint(trainer: Trainer, path: Path, other_than: tuple[int, int] | None, timeout: float = 90.0):
    """Poll (bounded) until ``path`` exists and is not the file ``other_than``; return its id."""
    deadline = time.monotonic() + timeout
    while (now := file_id(path)) is None or now == other_than:
        assert trainer.proc.poll() is None, f"the trainer exited ({trainer.proc.returncode}) before a " \
                                            f"checkpoint:\n{trainer.stderr()[-3000:]}"
        assert time.monotonic() < deadline, f"no new checkpoint at {path} within {timeout:g} s"
        time.sleep(0.02)
    return now


def curve(data_dir: Path) -> list[int]:
    """The episodes column of the run's curve.csv."""
    (path,) = (data_dir / "runs").glob("*/curve.csv")
    with open(path, newline="") as fh:
        return [int(r["episodes"]) for r in csv.DictReader(fh)]


def test_a_trainer_killed_and_resumed_keeps_every_centre_of_its_last_checkpoint_and_goes_on(mesh, trainers):
    checkpoint = mesh.data_dir / "checkpoints" / WS / "teacher.npz"
    first = Trainer(mesh, "first")
    trainers.append(first)
    seen = wait_for_checkpoint(first, checkpoint, None)
    wait_for_checkpoint(first, checkpoint, seen)
    NNQL.load(checkpoint)  # readable while the trainer replaces it
    first.proc.send_signal(signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL

    saved, meta = NNQL.load(checkpoint)
    done = meta["episodes"]
    assert 0 < done < EPISODES and done % PARALLEL == 0 and not meta["finished"]
    rows_at_kill = len(curve(mesh.data_dir))

    second = Trainer(mesh, "second", "--resume")
    trainers.append(second)
    assert second.wait(180) == 0, second.stderr()[-3000:]
    summary = json.loads(second.out.read_text())
    assert summary["finished"] and summary["episodes"] == EPISODES

    final, final_meta = NNQL.load(teacher_path(mesh.data_dir, WS))
    n = saved.n_centres
    assert final.n_centres >= n > 10
    np.testing.assert_array_equal(final.centres[:n], saved.centres)
    assert final_meta["episodes"] == final_meta["planned_episodes"] == EPISODES
    assert final_meta["transitions"] > meta["transitions"]
    assert final_meta["run_name"] == meta["run_name"]
    assert not checkpoint.exists()
    # The resumed process's rows (those after the rows the killed one left) go on from the
    # checkpoint's count, one round at a time, to the end.
    assert curve(mesh.data_dir)[rows_at_kill:] == list(range(done + PARALLEL, EPISODES + 1, PARALLEL))


def test_sigterm_ends_the_trainer_with_a_checkpoint_exit_code_3_and_one_sentence_naming_resume(mesh, trainers):
    checkpoint = mesh.data_dir / "checkpoints" / WS / "teacher.npz"
    trainer = Trainer(mesh, "term")
    trainers.append(trainer)
    wait_for_checkpoint(trainer, checkpoint, None)
    trainer.proc.send_signal(signal.SIGTERM)
    assert trainer.wait(60) == 3, trainer.stderr()[-3000:]

    stderr = trainer.stderr()
    assert "Traceback" not in stderr
    (message,) = [line for line in stderr.splitlines() if line.startswith("lmdpgn:")]
    assert f"lmdpgn train teacher --workspace {WS} --resume" in message
    summary = json.loads(trainer.out.read_text())
    assert not summary["finished"] and summary["interrupted"]
    _, meta = NNQL.load(checkpoint)
    assert meta["episodes"] == summary["episodes"] < EPISODES and f"episode {meta['episodes']};" in message
    assert not teacher_path(mesh.data_dir, WS).exists()
