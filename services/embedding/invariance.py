"""How invariant the LMD canonical frame is (DESIGN section 4, "Property to hold and test").

For every place (a position), the local map is rendered at the 12 headings ``30 k + u_k``
(``u_k`` uniform in +-15 degrees, a random sub-bin offset) and canonicalised. With the sign
convention of :mod:`lmd`, ``psi + phi`` is the world direction of the canonical axis, which
should be the same at every heading. A place *agrees* when all 12 values lie within
+-``tol_deg`` (15) of their circular median (the sample that minimises the summed circular
distance to the others). Reported: ``agree_rate`` (fraction of places that agree),
``mean_abs_phi_error_deg`` (mean circular distance of each value to its place's median) and
``within_tol_rate`` (fraction of single maps within tolerance of their median).
"""

from __future__ import annotations

import numpy as np

from services.embedding.dataset import RenderFn, render_batched
from services.embedding.lmd import DEFAULT_REGION, ReferenceRegion, find_phi

N_HEADINGS = 12


def circular_diff(a, b) -> np.ndarray:
    """Signed smallest difference a - b, degrees in [-180, 180)."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def circular_median(a: np.ndarray) -> np.ndarray:
    """(P, K) angles, degrees -> (P,) the sample of each row with least summed circular distance."""
    d = np.abs(circular_diff(a[:, :, None], a[:, None, :])).sum(axis=2)
    return np.take_along_axis(a, np.argmin(d, axis=1)[:, None], axis=1)[:, 0]


def agreement(psi: np.ndarray, phi: np.ndarray, tol_deg: float = 15.0) -> dict:
    """Score (P, K) headings and their phi (degrees) as in the module docstring."""
    absang = (psi + phi) % 360.0
    med = circular_median(absang)
    err = np.abs(circular_diff(absang, med[:, None]))
    return {"agree_rate": float(np.mean(np.all(err <= tol_deg, axis=1))),
            "mean_abs_phi_error_deg": float(err.mean()),
            "within_tol_rate": float(np.mean(err <= tol_deg))}


def measure_invariance(render: RenderFn, places: np.ndarray, noise: bool, seed: int, *,
                       region: ReferenceRegion = DEFAULT_REGION, map_size: int = 51,
                       tol_deg: float = 15.0) -> dict:
    """Invariance of phi over the 12 headings at each of ``places`` ((P, 2) world x, y metres).

    ``render`` is the data-set render callable (kind "local_map"); ``noise`` asks it for SLAM
    noise; ``seed`` seeds the sub-bin offsets and the noise. Workspace-agnostic result:
    ``{places, noise, agree_rate, mean_abs_phi_error_deg, within_tol_rate}``.
    """
    places = np.asarray(places, dtype=np.float64).reshape(-1, 2)
    p = len(places)
    rng = np.random.default_rng(seed)
    psi = (np.arange(N_HEADINGS)[None, :] * 30.0 + rng.uniform(-15.0, 15.0, (p, N_HEADINGS))) % 360.0
    poses = np.concatenate([np.repeat(places, N_HEADINGS, axis=0), psi.reshape(-1, 1)], axis=1)
    maps = render_batched(render, poses, "local_map", map_size, noise, seed, desc="invariance")
    phi = find_phi(maps, region).reshape(p, N_HEADINGS)
    return {"places": p, "noise": bool(noise), **agreement(psi, phi, tol_deg)}
