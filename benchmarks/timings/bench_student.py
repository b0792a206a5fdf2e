"""Milliseconds per Adam step of the student MLP (600 inputs, batch 32, the trainer's shape), with
the optimizer the trainer uses (fused) against the per-tensor one, measured in the same run.

    python -m benchmarks.timings.bench_student [--steps 200] [--threads 1] [--data-dir data --workspace apartment --epochs 12]

Baseline: ``torch.optim.Adam`` without ``fused``; the fused row prints its ratio to it. The two
are the same algorithm; on this 2-core CPU the loop over parameter tensors, not the matrix
products, set the step time of the unfused one.

Then, where the workspace's distillation data set exists (``lmdpgn distill`` first), seconds per
epoch on its merged set with subnormal floats kept (the baseline) and flushed to zero (the
trainer's): Adam's squared-gradient averages drift into subnormals after a few epochs.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from benchmarks import harness
from services.student.mlp import build_mlp, kl_loss


def ms_per_step(fused: bool, steps: int, d_in: int = 600, batch: int = 32) -> float:
    torch.manual_seed(0)
    model = build_mlp(d_in)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=fused)
    x = torch.rand(steps * batch, d_in)
    y = torch.softmax(torch.randn(steps * batch, 13), -1)
    for i in range(min(10, steps)):  # warm-up: allocations, kernel choice
        b = slice(i * batch, (i + 1) * batch)
        loss = kl_loss(model(x[b]), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    t0 = time.perf_counter()
    for i in range(steps):
        b = slice(i * batch, (i + 1) * batch)
        loss = kl_loss(model(x[b]), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return (time.perf_counter() - t0) / steps * harness.MS


def epoch_seconds(x: torch.Tensor, y: torch.Tensor, epochs: int, flush: bool) -> list[float]:
    torch.set_flush_denormal(flush)
    torch.manual_seed(0)
    model = build_mlp(x.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
    gen = torch.Generator().manual_seed(0)
    out = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), 32):
            b = perm[i:i + 32]
            loss = kl_loss(model(x[b]), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
        out.append(time.perf_counter() - t0)
    torch.set_flush_denormal(False)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--steps", type=int, default=200, help="timed steps per row (1..100000)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1..256; the trainer uses 1)")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--workspace", default="apartment")
    ap.add_argument("--epochs", type=int, default=12, help="epochs per row of the subnormal check (1..1000)")
    a = ap.parse_args()
    if not 1 <= a.steps <= 100_000 or not 1 <= a.threads <= 256 or not 1 <= a.epochs <= 1000:
        ap.error("--steps must be in 1..100000, --threads in 1..256 and --epochs in 1..1000")
    torch.set_num_threads(a.threads)
    base = ms_per_step(False, a.steps)
    fused = ms_per_step(True, a.steps)
    print(f"student MLP step, 600 -> 2048 -> 1024 -> 13, batch 32, {a.threads} thread(s), {a.steps} steps")
    harness.print_against([("Adam, per tensor", base), ("Adam fused (the trainer's)", fused)], "ms/step", lower_is_better=True)
    from services.distill.merge import merge
    from services.distill.store import KdStore, StoreError

    try:
        arr = KdStore.open(a.data_dir, a.workspace).arrays()
    except (FileNotFoundError, StoreError) as exc:
        print(f"subnormal check skipped: no data set of {a.workspace} in {a.data_dir} ({exc})")
        return 0
    if not len(arr["step"]):
        print(f"subnormal check skipped: the data set of {a.workspace} in {a.data_dir} is empty")
        return 0
    m = merge(arr["lmd"], arr["target"], arr["safe"])
    x, y = torch.as_tensor(np.asarray(m.lmd, np.float32)), torch.as_tensor(np.asarray(m.target, np.float32))
    kept, flushed = epoch_seconds(x, y, a.epochs, False), epoch_seconds(x, y, a.epochs, True)
    half = a.epochs // 2
    print(f"student epochs on {a.workspace}'s merged set ({len(x)} samples), fused Adam, seconds per epoch:")
    print(f"  subnormals kept (baseline)  {' '.join(f'{t:.2f}' for t in kept)}")
    print(f"  flushed (the trainer's)     {' '.join(f'{t:.2f}' for t in flushed)}")
    print(f"  last {a.epochs - half} epochs: x{harness.ratio(sum(kept[half:]), sum(flushed[half:])):.2f} faster flushed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
