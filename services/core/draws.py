"""Reproducible uniform draws for a stochastic planner: one number per (episode, step).

A student that draws its action (services/student/mlp.py ``act``) takes the uniform numbers from
its caller, so that the same test episodes give the same actions on every run, in any batch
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
