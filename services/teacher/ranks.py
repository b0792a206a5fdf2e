"""From Q values to what a student learns from (docs/design.md §5, "Ranks").

All arrays are in the robot frame of ``protocol.actions``: column a is action a. A row's safe
mask says which actions the bumper allows; unsafe actions never win, never rank, never weigh.
"""

from __future__ import annotations

import numpy as np

from protocol.actions import NUM_ACTIONS


def _check(q: np.ndarray, safe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.asarray(q, dtype=np.float32)
    safe = np.asarray(safe, dtype=bool)
    if q.ndim != 2 or q.shape[1] != NUM_ACTIONS or safe.shape != q.shape:
        raise ValueError(f"want q and safe of shape (N, {NUM_ACTIONS}), got {q.shape} and {safe.shape}")
    return q, safe


def best_safe_action(q: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """int64 (N,): the safe action of highest Q per row, the lowest index on ties; 0 if none is safe.

    Action 0 (theta_o) for a row with no safe action: the simulator then draws among the
    collision-free headings itself, which is the least harmful answer to give.
    """
    q, safe = _check(q, safe)
    masked = np.where(safe, q, -np.inf)
    best = np.argmax(masked, axis=1)  # argmax returns the first maximum: ties go to the lower index
    best[~safe.any(axis=1)] = 0
    return best.astype(np.int64)


def safe_ranks(q: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """int16 (N, 13): rank 1 = the best safe action by Q, ties by lower index; 0 for unsafe actions."""
    q, safe = _check(q, safe)
    # A stable sort of -Q keeps equal Q in index order; unsafe actions sort last (+inf).
    order = np.argsort(np.where(safe, -q, np.inf), axis=1, kind="stable")
    ranks = np.empty(q.shape, dtype=np.int16)
    np.put_along_axis(ranks, order, np.arange(1, NUM_ACTIONS + 1, dtype=np.int16)[None, :], axis=1)
    ranks[~safe] = 0
    return ranks


def rank_targets(ranks: np.ndarray) -> np.ndarray:
    """float32 (N, 13): t_a = 1/rank_a over safe actions (rank > 0), L1-normalised per row.

    A row with no safe action is all zeros (there is nothing to imitate).
    """
    ranks = np.asarray(ranks)
    if ranks.ndim != 2 or ranks.shape[1] != NUM_ACTIONS:
        raise ValueError(f"want ranks of shape (N, {NUM_ACTIONS}), got {ranks.shape}")
    inv = np.where(ranks > 0, 1.0 / np.maximum(ranks, 1), 0.0)
    total = inv.sum(axis=1, keepdims=True)
    return np.divide(inv, total, out=np.zeros_like(inv), where=total > 0).astype(np.float32)
