"""NNQL query time (services/teacher/nnql.py) at 1,000, 10,000 and 100,000 centres of dim 600,
beside two numpy baselines measured in the same run, all on one thread. Printed only (the
machine is shared and noisy).

- numpy brute: per state, the exhaustive sum of squared differences over all centres (8,192 at
  a time, so that the difference array stays in cache) and an argpartition for the k nearest.
  At batch 256 it is timed on its first 16 states and scaled by 256 / 16 (marked *).
- numpy matmul: the formula NNQL uses, |a|^2 + |b|^2 - 2ab, with numpy's BLAS, and argpartition.

NNQL's time is the whole ``query`` (ranking, exact re-measure of the k chosen, kernel weights).
``update`` at batch 256 (states near existing centres, so no insertion: a mature table) is
printed too, since it is the trainer's hot path (two queries).

    python -m benchmarks.timings.bench_nnql [--sizes 1000 10000 100000]
"""

from __future__ import annotations

from benchmarks import harness

# One BLAS thread for numpy too, so that the baselines and NNQL compare like for like; this has to
# happen before numpy is imported.
harness.one_thread()

import argparse  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.harness import best_of, ratio  # noqa: E402
from protocol.actions import NUM_ACTIONS  # noqa: E402
from services.teacher.nnql import NNQL, NNQLConfig  # noqa: E402

DIM = 600
SIZES = [1_000, 10_000, 100_000]
BATCHES = [1, 256]
BRUTE_ROWS = 16


def brute(centres: np.ndarray, states: np.ndarray, k: int) -> np.ndarray:
    out = np.empty((len(states), k), np.int64)
    for i, s in enumerate(states):
        d2 = np.concatenate([((centres[c0:c0 + 8192] - s) ** 2).sum(axis=1) for c0 in range(0, len(centres), 8192)])
        out[i] = np.argpartition(d2, k)[:k]
    return out


def matmul(centres: np.ndarray, c2: np.ndarray, states: np.ndarray, k: int) -> np.ndarray:
    d2 = np.maximum((states * states).sum(axis=1)[:, None] + c2[None, :] - 2 * states @ centres.T, 0)
    return np.argpartition(d2, k, axis=1)[:, :k]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--sizes", type=int, nargs="+", default=SIZES, help="table sizes, centres (default 1000 10000 100000)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    cfg = NNQLConfig()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, dim {DIM}, k {cfg.k}")
    print(f"{'centres':>8} {'batch':>5} {'nnql_ms':>9} {'brute_ms':>10} {'matmul_ms':>10} {'brute/nnql':>10} "
          f"{'matmul/nnql':>11}")
    for size in a.sizes:
        # uniform in [0, 0.02)^600: L2 norms ~0.28, near the embedding's ~0.35
        centres = rng.random((size, DIM), dtype=np.float32) * np.float32(0.02)
        table = NNQL.from_arrays(centres, np.zeros((size, NUM_ACTIONS), np.float32), config=cfg)
        c2 = (centres * centres).sum(axis=1)
        reps = 5 if size <= 10_000 else 3
        for batch in BATCHES:
            states = rng.random((batch, DIM), dtype=np.float32) * np.float32(0.02)
            table.query(states)  # warm-up: first touch of the pages and of torch's kernels
            nnql_s = best_of(lambda: table.query(states), reps)
            rows = states[:BRUTE_ROWS]
            brute_s = best_of(lambda: brute(centres, rows, cfg.k), 2 if batch > 1 else reps) * batch / len(rows)
            matmul_s = best_of(lambda: matmul(centres, c2, states, cfg.k), reps)
            star = "*" if batch > len(rows) else " "
            print(f"{size:>8} {batch:>5} {nnql_s * 1e3:>9.2f} {brute_s * 1e3:>9.1f}{star} {matmul_s * 1e3:>10.2f} "
                  f"{ratio(brute_s, nnql_s):>10.1f} {ratio(matmul_s, nnql_s):>11.2f}")
        near = centres[rng.integers(0, size, 256)] + np.float32(1e-4)
        safe = np.ones((256, NUM_ACTIONS), bool)
        args = (near, rng.integers(0, NUM_ACTIONS, 256), rng.standard_normal(256), near[::-1].copy(), safe,
                np.zeros(256, bool))
        update_s = best_of(lambda: table.update(*args), reps)
        assert table.n_centres == size  # no insertion: the timing is of a mature table
        print(f"{size:>8} update at batch 256: {update_s * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
