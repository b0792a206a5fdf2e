"""The student's trainer (services/student/train.py) on a small separable toy data set: the fit, its
artefact and its curve, saving and loading.

The toy data set: 10 places, each a reciprocal-rank descriptor over 5 of the 50 cells (as the LMD
is), seen with a little noise; each place has its best canonical action, the target a peaked
distribution on it over the place's safe actions. Training runs once per module (few epochs).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from services.student import train as student_train
from services.student.mlp import act, build_mlp, canonical_probs
from services.student.train import Config, StudentError, load_student, save_student, student_path

WS = "apartment"
PLACES = 10


def toy_places(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(descriptors (P, 50), best canonical action (P,), canonical safe mask (P, 13)) of the places."""
    rng = np.random.default_rng(seed)
    desc = np.zeros((PLACES, 50), np.float32)
    for p in range(PLACES):
        w = 1.0 / np.arange(1, 6)
        desc[p, rng.choice(50, 5, replace=False)] = w / w.sum()
    safe = rng.random((PLACES, 13)) < 0.6
    best = rng.integers(0, 13, PLACES)
    safe[np.arange(PLACES), best] = True
    return desc, best, safe


def toy_samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lmd (n, 50), target (n, 13), safe (n, 13), place (n,)), canonical frame."""
    desc, best, safe = toy_places()
    rng = np.random.default_rng(seed)
    place = rng.integers(0, PLACES, n)
    lmd = np.clip(desc[place] + rng.normal(0, 0.01, (n, 50)), 0, None).astype(np.float32)
    t = np.where(safe[place], 0.02, 0.0)
    t[np.arange(n), best[place]] = 1.0
    return lmd, (t / t.sum(axis=1, keepdims=True)).astype(np.float32), safe[place], place


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One small training run: 200 samples, 4 epochs."""
    data_dir = tmp_path_factory.mktemp("student")
    config = Config(workspace=WS, name="toy", epochs=4, threads=1, data_dir=str(data_dir))
    lmd, target, safe, _ = toy_samples(200, 1)
    result = student_train.train(config, lmd, target, safe, meta={"dataset": {"samples": 200}})
    return config, result


def test_train_fits_a_small_separable_data_set_in_a_few_epochs(trained):
    config, result = trained
    assert result["samples"] == 200 and result["val_agreement"] >= 0.9
    assert result["train_seconds"] < 30.0
    model, _ = load_student(config.model_path, WS)
    lmd, target, safe, place = toy_samples(100, 2)  # held out: another draw of the same places
    actions, _ = act(canonical_probs(model, lmd), safe)
    assert np.mean(actions == toy_places()[1][place]) >= 0.95


def test_train_writes_the_artefact_at_student_path_with_its_metadata(trained):
    config, result = trained
    path = student_path(config.data_dir, WS, "toy")
    assert result["model"] == str(path) == str(config.model_path)
    assert os.listdir(path.parent) == [path.name]  # no temp file left
    _, meta = load_student(path, WS)
    assert meta["workspace"] == WS and meta["name"] == "toy" and meta["d_in"] == 50
    assert meta["format"] == student_train.FORMAT and meta["dataset"] == {"samples": 200}
    assert meta["metrics"]["val_agreement"] == result["val_agreement"]


def test_train_writes_its_curve_as_csv_and_png(trained):
    config, result = trained
    run_dir = Path(result["run_dir"])
    assert run_dir.parent == Path(config.data_dir) / "runs"
    with open(run_dir / "curve.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == list(range(1, config.epochs + 1))
    assert set(rows[0]) == {"epoch", "train_kl", "val_kl", "val_agreement"}
    assert float(rows[-1]["train_kl"]) < float(rows[0]["train_kl"])
    assert (run_dir / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_train_keeps_the_epoch_with_the_lowest_held_out_loss(trained):
    config, result = trained
    with open(Path(result["run_dir"]) / "curve.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    best = min(rows, key=lambda r: float(r["val_kl"]))
    assert result["best_epoch"] == int(best["epoch"])
    assert result["val_kl"] == pytest.approx(float(best["val_kl"]), rel=1e-6)


def test_a_loaded_student_answers_as_the_saved_one(tmp_path):
    torch.manual_seed(0)
    model = build_mlp()
    path = student_path(tmp_path, WS, "rt")
    save_student(path, model, {"format": student_train.FORMAT, "workspace": WS, "name": "rt", "d_in": 50})
    back, meta = load_student(path, WS)
    x, _, _, _ = toy_samples(16, 3)
    np.testing.assert_array_equal(canonical_probs(back, x), canonical_probs(model, x))
    assert meta["name"] == "rt"


def test_a_save_that_fails_keeps_the_old_artefact_and_leaves_no_temp_file(tmp_path, monkeypatch):
    path = student_path(tmp_path, WS, "rt")
    save_student(path, build_mlp(), {"format": student_train.FORMAT, "workspace": WS, "name": "rt", "d_in": 50})
    before = path.read_bytes()

    def failing(obj, f, *a, **kw):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", failing)
    with pytest.raises(OSError):
        save_student(path, build_mlp(), {"format": student_train.FORMAT, "workspace": WS, "name": "rt", "d_in": 50})
    assert path.read_bytes() == before and os.listdir(path.parent) == [path.name]


def test_a_corrupt_student_file_raises_student_error(tmp_path):
    path = student_path(tmp_path, WS, "bad")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a torch file")
    with pytest.raises(StudentError):
        load_student(path, WS)


def test_a_student_of_another_workspace_raises_student_error(tmp_path):
    path = student_path(tmp_path, "office", "x")
    save_student(path, build_mlp(), {"format": student_train.FORMAT, "workspace": "office", "name": "x", "d_in": 50})
    with pytest.raises(StudentError):
        load_student(path, WS)


def test_a_file_of_another_format_raises_student_error(tmp_path):
    path = student_path(tmp_path, WS, "x")
    save_student(path, build_mlp(), {"format": "lmd-pgn/teacher/1", "workspace": WS, "name": "x", "d_in": 50})
    with pytest.raises(StudentError):
        load_student(path, WS)


def test_a_missing_student_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_student(student_path(tmp_path, WS, "none"), WS)


def test_train_refuses_fewer_than_two_samples(tmp_path):
    lmd, target, safe, _ = toy_samples(1, 4)
    with pytest.raises(ValueError):
        student_train.train(Config(workspace=WS, name="one", epochs=1, threads=1, data_dir=str(tmp_path)), lmd, target, safe)
