"""Sampling-efficient distillation: samples that are the same place in the invariant frame become
one, their targets averaged (docs/design.md §7, the paper's "sampling-efficient KD").

The test of "the same place": the cosine similarity of the two local map descriptors
(reciprocal-rank embeddings over the LMD classes, 600 to 2,400 with the defaults, all of one norm for a
given K) is at least
``threshold``. Samples are taken in the order they were made; each joins the most similar merged
sample if that one passes the test, else it starts a new one. A merged sample keeps the
descriptor of the first raw sample that made it (so it never drifts), averages the canonical
targets of all its members (weighted equally), and is safe where any member was safe; ``merged``
counts its members. Deterministic: the same raw samples in the same order give the same set.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

DEFAULT_THRESHOLD = 0.98
"""cosine similarity at or above which two descriptors are one place (docs/decisions.md)"""


class Merged(NamedTuple):
    lmd: np.ndarray
    """float32 (M, D) the first member's descriptor (D: the LMD classes, 600 to 2,400 with the defaults)"""
    target: np.ndarray
    """float32 (M, 13) mean canonical target of the members"""
    safe: np.ndarray
    """bool (M, 13) canonical safe mask: any member's"""
    merged: np.ndarray
    """int64 (M,) members"""
    members: np.ndarray
    """int64 (N,) the merged sample each raw sample went into"""


def merge(lmd, target, safe, threshold: float = DEFAULT_THRESHOLD) -> Merged:
    """Merge raw samples (lmd float (N, D), target (N, 13), safe bool (N, 13)) in order."""
    x = np.asarray(lmd, dtype=np.float32)
    t = np.asarray(target, dtype=np.float64)
    s = np.asarray(safe, dtype=bool)
    n = len(x)
    if not (t.shape == (n, 13) and s.shape == (n, 13) and x.ndim == 2):
        raise ValueError(f"want lmd (N, D), target and safe (N, 13); got {x.shape}, {t.shape}, {s.shape}")
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    u = np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)
    reps = np.zeros((max(n, 1), x.shape[1]), dtype=np.float32)  # unit descriptors of the merged samples
    m = 0
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        if m:
            # one row against the merged set: a matrix-vector product, fast at tens of thousands
            sim = reps[:m] @ u[i]
            j = int(np.argmax(sim))
            if sim[j] >= threshold:
                members[i] = j
                continue
        reps[m] = u[i]
        members[i] = m
        m += 1
    counts = np.bincount(members, minlength=m)
    tsum = np.zeros((m, 13))
    np.add.at(tsum, members, t)
    ssum = np.zeros((m, 13), dtype=bool)
    np.logical_or.at(ssum, members, s)
    first = np.full(m, -1, dtype=np.int64)
    order = np.arange(n)[::-1]
    first[members[order]] = order  # the last write per group is its lowest index
    return Merged(lmd=x[first], target=(tsum / counts[:, None]).astype(np.float32), safe=ssum,
                  merged=counts.astype(np.int64), members=members)
