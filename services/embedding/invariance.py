"""How invariant the LMD canonical frame is (docs/design.md §4, "Property to hold and test").

For every place (a position), the local map is rendered at the 12 headings ``30 k + u_k``
(``u_k`` uniform in +-15 degrees, a random sub-bin offset) and canonicalised. With the sign
convention of :mod:`lmd`, ``psi + phi`` is the world direction of the canonical axis, which
should be the same at every heading. A place *agrees* when all 12 values lie within
+-``tol_deg`` (15) of their circular median (the sample that minimises the summed circular
distance to the others). Reported: ``agree_rate`` (fraction of places that agree),
``mean_abs_phi_error_deg`` (mean circular distance of each value to its place's median) and
``within_tol_rate`` (fraction of single maps within tolerance of their median).

Spatial stability (:func:`measure_spatial_stability`): the canonical axis should also hold
still when the robot moves a little, or a place cell of 1-2 m mixes many canonical frames. At
random places where the robot fits, a random heading, then a move of ``d`` metres (0.25 and
0.5) in a random direction to a place where the robot also fits (and along whose straight
segment it fits, so that the move is one the robot can make), with a new random heading
(``same_heading=False``, the default: psi + phi must not depend on the heading) or the same
one. Reported per distance: the fraction of moves whose canonical axes (psi + phi, world
degrees) differ by at most ``tol_deg`` (15), the median absolute circular difference, and the
number of moves scored (places with no fitting move in ``tries`` random directions are
skipped).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from services.embedding.dataset import RenderFn, render_batched
from services.embedding.lmd import DEFAULT_REGION, ReferenceRegion, find_phi

N_HEADINGS = 12

PhiFn = Callable[[np.ndarray], np.ndarray]
"""``phi_of(maps uint8 (N, S, S, 3)) -> phi (N,)`` degrees, robot frame: any frame to measure
(the served LMD's through ``embed/{ws}/lmd``, say; :func:`measure_frames`)."""


def _phi(maps: np.ndarray, phi_of: PhiFn) -> np.ndarray:
    phi = np.asarray(phi_of(maps), dtype=np.float64)
    if phi.shape != (len(maps),):
        raise ValueError(f"phi of shape {phi.shape} for {len(maps)} maps")
    return phi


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


def invariance_poses(places: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The poses :func:`measure_invariance` renders: ``(psi (P, 12) degrees, poses (P * 12, 3))``,
    the 12 headings ``30 k + u_k`` at each of ``places`` ((P, 2) world x, y metres)."""
    places = np.asarray(places, dtype=np.float64).reshape(-1, 2)
    p = len(places)
    rng = np.random.default_rng(seed)
    psi = (np.arange(N_HEADINGS)[None, :] * 30.0 + rng.uniform(-15.0, 15.0, (p, N_HEADINGS))) % 360.0
    return psi, np.concatenate([np.repeat(places, N_HEADINGS, axis=0), psi.reshape(-1, 1)], axis=1)


def measure_invariance(render: RenderFn, places: np.ndarray, noise: bool, seed: int, *,
                       region: ReferenceRegion = DEFAULT_REGION, map_size: int = 51,
                       tol_deg: float = 15.0) -> dict:
    """Invariance of phi over the 12 headings at each of ``places`` ((P, 2) world x, y metres).

    ``render`` is the data-set render callable (kind "local_map"); ``noise`` asks it for SLAM
    noise; ``seed`` seeds the sub-bin offsets and the noise. Workspace-agnostic result:
    ``{places, noise, agree_rate, mean_abs_phi_error_deg, within_tol_rate}``.
    """
    psi, poses = invariance_poses(places, seed)
    maps = render_batched(render, poses, "local_map", map_size, noise, seed, desc="invariance")
    phi = find_phi(maps, region).reshape(psi.shape)
    return {"places": len(psi), "noise": bool(noise), **agreement(psi, phi, tol_deg)}


FitsFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``fits(x, y) -> bool array``: the robot's disk fits at world (x, y) metres."""

MOVES_M = (0.25, 0.5)


def move_key(d: float) -> str:
    """``0.25 -> "move_0_25"`` (the prefix of the result keys of one move distance)."""
    return "move_" + f"{d:g}".replace(".", "_")


def sample_moves(fits: FitsFn, places: np.ndarray, dist: float, rng: np.random.Generator, *,
                 tries: int = 16, checks: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """For each place, the first of ``tries`` random directions whose move of ``dist`` metres ends
    where the robot fits, and along which it fits at ``checks`` evenly spaced intermediate points.

    Returns ``(index (M,) into places, destinations (M, 2))`` for the places that have one.
    """
    places = np.asarray(places, dtype=np.float64).reshape(-1, 2)
    p = len(places)
    ang = rng.uniform(0.0, 2.0 * np.pi, (p, tries))
    ok = np.ones((p, tries), bool)
    for f in np.linspace(0.0, 1.0, checks + 2)[1:]:
        x = places[:, :1] + f * dist * np.cos(ang)
        y = places[:, 1:] + f * dist * np.sin(ang)
        ok &= np.asarray(fits(x.ravel(), y.ravel()), bool).reshape(p, tries)
    has = ok.any(axis=1)
    first = np.argmax(ok, axis=1)
    a = ang[np.arange(p), first][has]
    idx = np.nonzero(has)[0]
    dest = places[idx] + dist * np.column_stack([np.cos(a), np.sin(a)])
    return idx, dest


def axis_stability(axis_a: np.ndarray, axis_b: np.ndarray, tol_deg: float = 15.0) -> dict:
    """Score pairs of canonical axes (world degrees): ``within`` (fraction with circular
    difference <= tol_deg), ``median_deg`` (median absolute difference), ``pairs``."""
    err = np.abs(circular_diff(axis_a, axis_b))
    if len(err) == 0:
        return {"within": float("nan"), "median_deg": float("nan"), "pairs": 0}
    return {"within": float(np.mean(err <= tol_deg)), "median_deg": float(np.median(err)), "pairs": int(len(err))}


def stability_poses(fits: FitsFn, places: np.ndarray, seed: int, *, moves=MOVES_M,
                    same_heading: bool = False) -> tuple[np.ndarray, list[tuple[float, np.ndarray, np.ndarray]]]:
    """The poses :func:`measure_spatial_stability` renders: ``(poses (N, 3), [(dist, i0, i1)])``
    where ``poses[i0]`` and ``poses[i1]`` are the two ends of the moves of ``dist``."""
    places = np.asarray(places, dtype=np.float64).reshape(-1, 2)
    p = len(places)
    rng = np.random.default_rng(seed)
    psi0 = rng.uniform(0.0, 360.0, p)
    poses = [np.column_stack([places, psi0])]
    n = p
    pairs = []
    for d in moves:
        idx, dest = sample_moves(fits, places, float(d), rng)
        psi1 = psi0[idx] if same_heading else rng.uniform(0.0, 360.0, len(idx))
        poses.append(np.column_stack([dest, psi1]))
        pairs.append((float(d), idx, n + np.arange(len(idx))))
        n += len(idx)
    return np.concatenate(poses), pairs


def spatial_stability(poses: np.ndarray, pairs, phi: np.ndarray, tol_deg: float = 15.0) -> dict:
    """Result keys of :func:`measure_spatial_stability` from the phi of ``poses``."""
    axis = (poses[:, 2] + phi) % 360.0
    out: dict = {}
    for d, i0, i1 in pairs:
        r = axis_stability(axis[i0], axis[i1], tol_deg)
        k = move_key(d)
        out[f"{k}_within_{tol_deg:g}"] = r["within"]
        out[f"{k}_median_deg"] = r["median_deg"]
        out[f"{k}_pairs"] = r["pairs"]
    return out


def measure_spatial_stability(render: RenderFn, fits: FitsFn, places: np.ndarray, noise: bool, seed: int, *,
                              region: ReferenceRegion = DEFAULT_REGION, map_size: int = 51,
                              tol_deg: float = 15.0, moves=MOVES_M, same_heading: bool = False) -> dict:
    """Stability of the canonical axis under small moves (module docstring), at ``places``
    ((P, 2) world x, y metres, where the robot fits).

    ``render`` and ``noise`` as in :func:`measure_invariance`; ``fits`` says where the robot
    fits. Result: ``{move_0_25_within_15, move_0_25_median_deg, move_0_25_pairs, move_0_5_...}``.
    """
    poses, pairs = stability_poses(fits, places, seed, moves=moves, same_heading=same_heading)
    maps = render_batched(render, poses, "local_map", map_size, noise, seed + 1, desc="stability")
    return spatial_stability(poses, pairs, find_phi(maps, region), tol_deg)


def measure_frames(render: RenderFn, fits: FitsFn, places: np.ndarray, noise: bool, seed: int,
                   frames: dict[str, PhiFn], *, map_size: int = 51, tol_deg: float = 15.0) -> dict[str, dict]:
    """:func:`measure_invariance` and :func:`measure_spatial_stability` (same poses, same maps,
    same seeds) for each of ``frames`` (name -> ``phi_of``), rendering the maps once for all:
    ``{name: {places, noise, agree_rate, ..., move_0_25_within_15, ...}}``."""
    psi, rot_poses = invariance_poses(places, seed)
    rot_maps = render_batched(render, rot_poses, "local_map", map_size, noise, seed, desc="invariance")
    poses, pairs = stability_poses(fits, places, seed)
    maps = render_batched(render, poses, "local_map", map_size, noise, seed + 1, desc="stability")
    out = {}
    for name, phi_of in frames.items():
        phi = _phi(rot_maps, phi_of).reshape(psi.shape)
        out[name] = {"places": len(psi), "noise": bool(noise), **agreement(psi, phi, tol_deg),
                     **spatial_stability(poses, pairs, _phi(maps, phi_of), tol_deg)}
    return out
