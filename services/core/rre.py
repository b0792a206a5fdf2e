"""Reciprocal-rank embedding (RRE; docs/design.md §3, paper section "Embedding Model").

From class probabilities ``p`` (N, C): rank the classes, 1 = most probable, ties broken by
the lower class index first (a stable sort); ``v_i = 1 / rank_i`` for the top ``K`` classes
and 0 for the rest; L1-normalise (each row then sums to 1; its non-zero entries are
``1/r / H_K`` with ``H_K`` the K-th harmonic number).

The 600 FPV place classes ``i = cell * 12 + heading bin`` fold onto the 50 LMD cells by
``j = i // 12`` (docs/design.md §4): :func:`fold_to_cells`.
"""

from __future__ import annotations

import numpy as np


def ranks(probs) -> np.ndarray:
    """int64 (N, C): rank of every class, 1 = most probable; ties by lower index first."""
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"probs must be (N, C), got shape {p.shape}")
    order = np.argsort(-p, axis=1, kind="stable")
    r = np.empty_like(order)
    n, c = p.shape
    r[np.arange(n)[:, None], order] = np.arange(1, c + 1)[None, :]
    return r


def rre(probs, k: int) -> np.ndarray:
    """float32 (N, C): L1-normalised reciprocal ranks of the top ``k`` classes, 0 elsewhere.

    ``k`` is clipped to the number of classes; ``k < 1`` is an error.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"probs must be (N, C), got shape {p.shape}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    n, c = p.shape
    k = min(int(k), c)
    order = np.argsort(-p, axis=1, kind="stable")[:, :k]
    w = 1.0 / np.arange(1, k + 1)
    v = np.zeros((n, c), dtype=np.float64)
    v[np.arange(n)[:, None], order] = (w / w.sum())[None, :]
    return v.astype(np.float32)


HEADING_BINS = 12
"""heading bins of 30 degrees per place cell: FPV class i = cell * 12 + bin"""


def fold_to_cells(v600) -> np.ndarray:
    """(..., 600) -> (..., 50): sum the 12 headings of each cell, then L1-normalise.

    A row that sums to zero stays zero.
    """
    v = np.asarray(v600, dtype=np.float64)
    if v.shape[-1] % HEADING_BINS:
        raise ValueError(f"last axis must be a multiple of {HEADING_BINS}, got {v.shape}")
    s = v.reshape(*v.shape[:-1], v.shape[-1] // HEADING_BINS, HEADING_BINS).sum(-1)
    tot = np.abs(s).sum(-1, keepdims=True)
    return np.divide(s, tot, out=np.zeros_like(s), where=tot > 0)
