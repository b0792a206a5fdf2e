"""Reproducible uniform draws for a stochastic planner, one number per (episode, step), and the
rule that turns probabilities and a draw into an action.

A planner that draws its action (a student, services/student/mlp.py ``act``; the teacher) takes
the uniform numbers from its caller, so that the same test episodes give the same actions on every run, in any batch
order, after any retry or replay. The number of a state depends only on its episode's seed and
number (the last two fields of a simulator episode id, ``...-{seed}-{k}``) and its step: not on
the tag, which carries a process id to keep concurrent evaluations apart.
"""

from __future__ import annotations

import zlib

import numpy as np


def episode_draws(episodes: list[str], steps: list[int], salt: int = 0) -> np.ndarray:
    """float64 (N,) uniform in [0, 1): the draw of episode ``episodes[i]`` at step ``steps[i]``.

    An id that does not end in ``-{seed}-{k}`` (integers) is keyed by its CRC-32 instead.
    """
    out = np.empty(len(episodes), dtype=np.float64)
    for i, (episode, step) in enumerate(zip(episodes, steps)):
        parts = episode.rsplit("-", 2)
        try:
            key = [int(parts[-2]), int(parts[-1])] if len(parts) == 3 else None
        except ValueError:
            key = None
        if key is None or min(key) < 0:
            key = [zlib.crc32(episode.encode()), 2**32]
        out[i] = np.random.default_rng([salt, *key, int(step)]).random()
    return out


def choose(probs_robot: np.ndarray, safe: np.ndarray, temperature: float = 0.0,
        draws: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(actions int64 (N,), probabilities renormalised over the safe actions), robot frame.

    ``temperature`` 0: the most probable safe action, ties to the lowest index. Above 0: the action
    drawn with probability proportional to p^(1/temperature) over the safe actions, by inverse CDF
    of ``draws`` (N,) uniform in [0, 1) (the first action, in index order, whose cumulative weight
    exceeds draw x total), so that equal draws give equal actions. A row with no safe action answers
    0 and all-zero probabilities. The students' rule (protocol/student.py ``StudentActRequest``) and
    the teacher's, on its rank targets (protocol/teacher.py ``ActRequest``).
    """
    p = np.where(safe, probs_robot, 0.0).astype(np.float64)
    tot = p.sum(axis=1, keepdims=True)
    p = np.divide(p, tot, out=np.zeros_like(p), where=tot > 0)
    masked = np.where(safe, p, -1.0)
    greedy = np.argmax(masked, axis=1)
    if temperature > 0:
        if draws is None or np.shape(draws) != (len(p),):
            raise ValueError(f"draws: want ({len(p)},) uniform numbers for temperature {temperature}, got {np.shape(draws)}")
        with np.errstate(divide="ignore"):
            logw = np.log(p) / temperature  # in logs: p^(1/T) of a small p underflows at small T
        top = np.max(logw, axis=1, keepdims=True)
        w = np.where(p > 0, np.exp(logw - np.where(np.isfinite(top), top, 0.0)), 0.0)
        cum = np.cumsum(w, axis=1)
        u = np.asarray(draws, dtype=np.float64)[:, None] * cum[:, -1:]
        pick = (cum <= u).sum(axis=1)
        # a draw rounded up to the total would pick past the last weighted action: take that one
        last = w.shape[1] - 1 - np.argmax((w > 0)[:, ::-1], axis=1)
        pick = np.minimum(pick, last)
        greedy = np.where(cum[:, -1] > 0, pick, greedy)
    return np.where(safe.any(axis=1), greedy, 0).astype(np.int64), p.astype(np.float32)
