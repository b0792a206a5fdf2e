"""Milliseconds per Adam step of the student MLP (600 inputs, batch 32, the trainer's shape), with
the optimizer the trainer uses (fused) against the per-tensor one, measured in the same run.

    python benchmarks/bench_student.py [--steps 200] [--threads 1]

Baseline: ``torch.optim.Adam`` without ``fused``; the fused row prints its ratio to it. The two
are the same algorithm; on this 2-core CPU the loop over parameter tensors, not the matrix
products, set the step time of the unfused one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.student.mlp import build_mlp, kl_loss  # noqa: E402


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
    return (time.perf_counter() - t0) / steps * 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--steps", type=int, default=200, help="timed steps per row (1..100000)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1..256; the trainer uses 1)")
    a = ap.parse_args()
    if not 1 <= a.steps <= 100_000 or not 1 <= a.threads <= 256:
        ap.error("--steps must be in 1..100000 and --threads in 1..256")
    torch.set_num_threads(a.threads)
    base = ms_per_step(False, a.steps)
    fused = ms_per_step(True, a.steps)
    print(f"student MLP step, 600 -> 2048 -> 1024 -> 13, batch 32, {a.threads} thread(s), {a.steps} steps")
    print(f"  Adam (per tensor, baseline) {base:7.1f} ms/step")
    print(f"  Adam fused (the trainer's)  {fused:7.1f} ms/step   x{base / fused:.2f} faster")
    return 0


if __name__ == "__main__":
    sys.exit(main())
