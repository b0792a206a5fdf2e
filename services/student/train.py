"""Train the student MLP on the distillation data set (docs/design.md §7), top to bottom.

Data: the transfer module's samples, local map descriptor (D: the LMD classifier's classes, 600-2,400 by
default) -> canonical target (13), merged
(sampling-efficient KD) or raw. Loss: KL(target || student). Adam, lr 0.001, batch 32 (the
paper's). A held-out tenth of the samples (drawn with the seed) reports the loss and how often
the student's best safe action is the teacher's; the epoch with the lowest held-out loss is kept.
The artefact, ``{data_dir}/models/{ws}/student-{name}.pt``, is written atomically with its
metadata; the student service reads it from there.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, NotRequired, TypedDict

import numpy as np
import torch

from protocol import keys
from protocol.limits import MAX_ARTEFACT_BYTES, MAX_STUDENT_INPUT
from services.core.atomic import write_atomic
from services.student.mlp import build_mlp, kl_loss

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

FORMAT = "lmd-pgn/student/1"


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace whose data set to learn"""
    name: str = "mlp"
    """the student's name on the mesh (student/{name}/{ws}/act) and in its file"""
    seed: int = 0
    """seed of the weights, the held-out split and the batch order"""
    epochs: int = 40
    """passes over the training samples, at most (see ``patience``)"""
    patience: int = 6
    """stop after this many epochs without a lower held-out KL (0: run every epoch); the best
    epoch is kept either way (docs/decisions.md)"""
    batch_size: int = 32
    """samples per Adam step (the paper's)"""
    lr: float = 1e-3
    """Adam learning rate (the paper's)"""
    val_fraction: float = 0.1
    """held-out share of the samples"""
    raw: bool = False
    """train on every raw sample instead of the merged set"""
    threads: int = 1
    """torch CPU threads (one: an MLP this small gains little from two, and loses much when the
    other core is busy serving the mesh)"""
    data_dir: str = "data"
    """models/{ws}/student-{name}.pt and runs/{run}/ go here"""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "seed": (0, 2**63 - 1), "epochs": (1, 10_000), "patience": (0, 10_000), "batch_size": (1, 4096),
        "lr": (1e-8, 1), "val_fraction": (0.01, 0.9), "threads": (1, 256)}
    """the range of each number on the command line (services/core/configs.py)"""

    @property
    def model_path(self) -> Path:
        return student_path(self.data_dir, self.workspace, self.name)


def student_path(data_dir: str | Path, workspace: str, name: str) -> Path:
    """``{data_dir}/models/{workspace}/student-{name}.pt``; a workspace or name that cannot go into a
    key raises ``KeyParamError`` (no path from an unchecked wire value)."""
    return Path(data_dir) / "models" / keys.check_param("workspace", workspace) / f"student-{keys.check_param('name', name)}.pt"


def run_name(config: Config) -> str:
    return f"{config.workspace}__student_{config.name}{'_raw' if config.raw else ''}__{config.seed}__{int(time.time())}"


def _agreement(logits: torch.Tensor, target: torch.Tensor, safe: torch.Tensor) -> float:
    """How often the student's best safe action is the teacher's best (highest target)."""
    neg = torch.finfo(logits.dtype).min
    s = torch.where(safe, logits, torch.full_like(logits, neg)).argmax(-1)
    t = torch.where(safe, target, torch.full_like(target, -1.0)).argmax(-1)
    return float((s == t).float().mean()) if len(s) else float("nan")


class StudentResult(TypedDict):
    """What a student training returns (``lmdpgn train student --json`` prints it)."""

    workspace: str
    name: str
    samples: int
    raw: bool
    val_kl: float
    """held-out KL of the kept epoch, nats"""
    val_agreement: float
    """held-out share where the student's best safe action is the teacher's"""
    best_epoch: int
    train_seconds: float
    model: str
    run_dir: str
    raw_samples: NotRequired[int]
    """set by the mesh job: the raw samples the (merged) set stands for"""


def train(config: Config, lmd: np.ndarray, target: np.ndarray, safe: np.ndarray, meta: dict | None = None) -> StudentResult:
    """Fit the MLP on (lmd (N, D), canonical target (N, 13), canonical safe (N, 13)); save it."""
    # Adam's squared-gradient averages drift into subnormal floats after a few epochs, and the CPU
    # takes them slowly: measured 1.1 -> 2.8 s an epoch from epoch 7 on (apartment, 3,406 samples,
    # 0.7M subnormal state values), flat at 1.05 s flushed (benchmarks/timings/bench_student.py). Process-wide, so
    # restored (to torch's default) for whatever the process runs next.
    torch.set_flush_denormal(True)
    try:
        return _train(config, lmd, target, safe, meta)
    finally:
        torch.set_flush_denormal(False)


def _train(config: Config, lmd: np.ndarray, target: np.ndarray, safe: np.ndarray, meta: dict | None) -> StudentResult:
    t0 = time.monotonic()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng([config.seed, 3])
    x = torch.as_tensor(np.asarray(lmd, dtype=np.float32))
    y = torch.as_tensor(np.asarray(target, dtype=np.float32))
    m = torch.as_tensor(np.asarray(safe, dtype=bool))
    n = len(x)
    if n < 2:
        raise ValueError(f"need at least 2 samples to train a student, got {n}")
    order = rng.permutation(n)
    n_val = max(1, int(round(config.val_fraction * n)))
    val, tr = order[:n_val], order[n_val:]
    model = build_mlp(x.shape[1], n_out=y.shape[1])
    # fused: the same Adam in one kernel; measured 30 -> 10 ms a step for the 600-input MLP at
    # batch 32 on one thread (benchmarks/timings/bench_student.py, this 2-core CPU): the per-tensor loop dominated
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, fused=True)
    name = run_name(config)
    run_dir = Path(config.data_dir) / "runs" / name
    run_dir.mkdir(parents=True, exist_ok=True)
    history = []
    best_state, best_loss = None, float("inf")
    log.info("run %s: %d train, %d held-out samples", name, len(tr), len(val))
    log.info("config %s", dataclasses.asdict(config))
    for ep in range(config.epochs):
        model.train()
        perm = torch.as_tensor(rng.permutation(tr))
        total = 0.0
        for i in range(0, len(perm), config.batch_size):
            b = perm[i:i + config.batch_size]
            loss = kl_loss(model(x[b]), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
        model.eval()
        with torch.no_grad():
            vl = model(x[val])
            val_loss = float(kl_loss(vl, y[val]))
            agree = _agreement(vl, y[val], m[val])
        history.append({"epoch": ep + 1, "train_kl": total / max(1, len(tr)), "val_kl": val_loss, "val_agreement": agree})
        log.info("epoch %d/%d train_kl=%.4f val_kl=%.4f val_agreement=%.3f", ep + 1, config.epochs, history[-1]["train_kl"],
                 val_loss, agree)
        if val_loss < best_loss:
            best_loss = val_loss
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        elif config.patience and ep + 1 - min(history, key=lambda h: h["val_kl"])["epoch"] >= config.patience:
            log.info("held-out KL has not improved for %d epochs: stopping", config.patience)
            break
    model.load_state_dict(best_state)
    with open(run_dir / "curve.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(history[0]))
        w.writeheader()
        w.writerows(history)
    from services.core.plot import line_plot

    line_plot(run_dir / "curve.png", [h["epoch"] for h in history],
              {"train KL": [h["train_kl"] for h in history], "held-out KL": [h["val_kl"] for h in history]},
              xlabel="epoch", ylabel="KL (nats)", title=f"student {config.name}, {config.workspace}",
              right={"held-out agreement": [h["val_agreement"] for h in history]})
    best = min(history, key=lambda h: h["val_kl"])
    result = {"workspace": config.workspace, "name": config.name, "samples": n, "raw": config.raw,
              "val_kl": best["val_kl"], "val_agreement": best["val_agreement"], "best_epoch": best["epoch"],
              "train_seconds": time.monotonic() - t0, "model": str(config.model_path), "run_dir": str(run_dir)}
    save_student(config.model_path, model, {"format": FORMAT, "workspace": config.workspace, "name": config.name,
                                            "d_in": int(x.shape[1]), "run_name": name, "config": dataclasses.asdict(config),
                                            "metrics": result, **(meta or {})})
    return result


def save_student(path: str | Path, model: torch.nn.Module, meta: dict) -> Path:
    def write(f):
        buf = io.BytesIO()
        torch.save({"state_dict": model.state_dict(), "meta": meta}, buf)
        f.write(buf.getvalue())

    return write_atomic(path, write)


class StudentError(Exception):
    """A student file that cannot be used."""


def load_student(path: str | Path, workspace: str) -> tuple[torch.nn.Module, dict]:
    try:
        if Path(path).stat().st_size > MAX_ARTEFACT_BYTES:
            raise StudentError(f"{Path(path).name} is over the limit of {MAX_ARTEFACT_BYTES} bytes")
        blob = torch.load(path, map_location="cpu", weights_only=True)
        meta = blob["meta"]
        if meta.get("format") != FORMAT or meta.get("workspace") != workspace:
            raise StudentError(f"{Path(path).name} is {meta.get('format')!r} of {meta.get('workspace')!r}, not a student of {workspace!r}")
        if not isinstance(meta["d_in"], int) or not 1 <= meta["d_in"] <= MAX_STUDENT_INPUT:
            raise StudentError(f"{Path(path).name} claims an input of {meta['d_in']!r}, outside 1..{MAX_STUDENT_INPUT}")
        model = build_mlp(int(meta["d_in"]))
        model.load_state_dict(blob["state_dict"])
    except FileNotFoundError:
        raise
    except StudentError:
        raise
    except Exception as exc:
        raise StudentError(f"{Path(path).name} is not a readable student ({type(exc).__name__})") from None
    model.eval()
    return model, meta
