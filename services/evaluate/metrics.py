"""Evaluation metrics (docs/design.md §1 and §8).

A record is one finished episode, a mapping or an object with the fields
``success`` (bool), ``shortest_path_m`` (l: geodesic distance from the start to the goal),
``path_length_m`` (p: the distance the robot's centre travelled), ``final_distance_m``
(geodesic distance from the last pose to the goal) and ``collisions`` (bumper hits).
``services.sim.episodes.Episode.record`` writes exactly these.

- Success rate with the Wilson score interval (Wilson 1927; 95%, z = 1.959964), which stays
  inside [0, 1] and behaves at 0 and n successes, unlike the normal approximation.
- SPL, Success weighted by (normalised inverse) Path Length, Anderson et al. 2018, "On
  Evaluation of Embodied Navigation Agents", arXiv:1807.06757:
  ``SPL = (1/N) sum_i S_i * l_i / max(p_i, l_i)``.
  An episode with l_i = 0 (a start at the goal) scores S_i.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

Z95 = 1.959963984540054
FIELDS = ("success", "shortest_path_m", "path_length_m", "final_distance_m", "collisions")


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when n == 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return (low, high)


def _get(record: Any, key: str):
    if isinstance(record, Mapping):
        return record[key]
    return getattr(record, key)


def spl_term(success: bool, shortest_m: float, path_m: float) -> float:
    """One episode's S * l / max(p, l)."""
    if not success:
        return 0.0
    if shortest_m <= 0.0:
        return 1.0
    return float(shortest_m) / max(float(path_m), float(shortest_m))


def spl(records: Iterable[Any]) -> float:
    """Mean SPL over records (nan when there are none)."""
    terms = [spl_term(bool(_get(r, "success")), float(_get(r, "shortest_path_m")), float(_get(r, "path_length_m")))
             for r in records]
    return sum(terms) / len(terms) if terms else math.nan


def summarise(records: Iterable[Any]) -> dict:
    """Keys: episodes, success_rate, success_ci95 [low, high], spl, mean_final_distance_m,
    collisions_per_episode. With no records: 0 episodes, nan values, interval [0, 1].
    ``mean_final_distance_m`` averages the finite distances only (an unreachable end is
    impossible for a start drawn from reachable space)."""
    recs = list(records)
    n = len(recs)
    if n == 0:
        return {"episodes": 0, "success_rate": math.nan, "success_ci95": [0.0, 1.0], "spl": math.nan,
                "mean_final_distance_m": math.nan, "collisions_per_episode": math.nan}
    k = sum(bool(_get(r, "success")) for r in recs)
    finals = [float(_get(r, "final_distance_m")) for r in recs]
    finals = [d for d in finals if math.isfinite(d)]
    low, high = wilson_interval(k, n)
    return {
        "episodes": n,
        "success_rate": k / n,
        "success_ci95": [low, high],
        "spl": spl(recs),
        "mean_final_distance_m": sum(finals) / len(finals) if finals else math.nan,
        "collisions_per_episode": sum(float(_get(r, "collisions")) for r in recs) / n,
    }
