"""The robot's motion and its bumper (docs/design.md §1).

Robot
-----
A disk of radius ``ROBOT_RADIUS_M`` (0.18 m). Pose ``(x, y, psi)``: metres and degrees in the
world frame of ``services.core.grid`` (psi counter-clockwise from +x, normalised to [0, 360)).

Actions
-------
Index k = 1..12 turns by ``(k-1)*30`` degrees counter-clockwise, then moves ``STEP_M`` (0.5 m)
straight ahead. Index 0, theta_o, turns by a random heading drawn uniformly among the *safe*
fine headings ``psi + j*FINE_HEADING_DEG`` (j = 0..71, every 5 degrees, the 12 fixed headings
included), then moves 0.5 m.

Bumper
------
The disk "fits" at a point when it overlaps no non-free cell's square (occupied, unknown and
everything outside the grid count as obstacles; touching is allowed). An action is safe when the
disk fits at every sample ``i * SAMPLE_M`` (i = 0..20, every 0.025 m) of its straight move.
A move that would collide stops at contact, i.e. at the last sample before the first one that
does not fit, and reports ``collided=True``; the turn is still made. theta_o is safe when at
least one fine heading is safe; when none is, the robot turns to a random fine heading, stays
where it is, and reports ``collided=True``.

How "fits" is decided (exact, conservative)
-------------------------------------------
Per workspace a boolean raster at ``FINE_M`` = 0.025 m (the 0.1 m grid upsampled 4x) is built
once and cached on the workspace object: a fine pixel is marked "fits" only when *every* point
of the pixel lies at least ``ROBOT_RADIUS_M + SAMPLE_M/2`` from every non-free square (the
exact box-to-box distance, no distance-transform approximation). Consequences:

- every sampled point of a safe move, and every point between two samples (at most
  ``SAMPLE_M/2`` from one), keeps the disk out of every non-free square: the whole continuous
  move is collision-free, not only its samples;
- it is conservative: the robot may be refused positions whose true clearance is below about
  0.18 + 0.0125 + 0.035 = 0.23 m in the worst (diagonal) case, 0.18 + 0.0125 + 0.025 along an
  axis. A 0.5 m doorway (the narrowest the 0.1 m Dijkstra grid of ``geodesic`` can pass with a
  0.18 m inflation) leaves the robot a lateral tolerance of a few centimetres.

Cost: ``safe_mask`` is one gather per sample (12 headings x 21 samples), vectorised over poses;
the 72 fine headings are examined only for poses whose 12 fixed actions are all unsafe.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.actions import NUM_ACTIONS, STEP_M, TURN_STEP_DEG
from services.core.grid import FREE, ROBOT_RADIUS_M, Workspace

UPSAMPLE = 4
"""Fine raster cells per grid cell along each axis (0.1 m / 4 = 0.025 m)."""
SAMPLE_M = 0.025
"""Spacing of the collision samples along a move, metres (docs/design.md §1)."""
N_SAMPLES = int(round(STEP_M / SAMPLE_M)) + 1
"""Samples per move, the start (0 m) and the end (0.5 m) included: 21."""
FINE_HEADING_DEG = 5.0
"""Spacing of the fine headings examined by theta_o, degrees."""
N_FINE = int(round(360.0 / FINE_HEADING_DEG))
FIXED_TURNS_DEG = np.arange(12, dtype=np.float64) * TURN_STEP_DEG
"""Turn of actions 1..12, degrees counter-clockwise (index k-1)."""
FINE_TURNS_DEG = np.arange(N_FINE, dtype=np.float64) * FINE_HEADING_DEG
_OFFSETS_M = np.linspace(0.0, STEP_M, N_SAMPLES)


@dataclass(frozen=True)
class FitRaster:
    """Where the robot's disk fits, at ``fine_m`` per pixel (see the module docstring).

    ``fits`` is bool (H*UPSAMPLE + 2, W*UPSAMPLE + 2): one border pixel of False on every side,
    so that any point outside the grid, clipped onto the border, reads "does not fit".
    Pixel ``(i, j)`` (border included) covers x in ``[ox + (j-1)*fine_m, ox + j*fine_m)``.
    """

    fits: np.ndarray
    flat: np.ndarray
    origin: tuple[float, float]
    fine_m: float
    radius_m: float

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """bool, same shape as ``x``: the disk fits at these world points (metres)."""
        h, w = self.fits.shape
        ix = np.floor((x - self.origin[0]) * (1.0 / self.fine_m)).astype(np.intp) + 1
        iy = np.floor((y - self.origin[1]) * (1.0 / self.fine_m)).astype(np.intp) + 1
        np.clip(ix, 0, w - 1, out=ix)
        np.clip(iy, 0, h - 1, out=iy)
        return self.flat[iy * w + ix]


_RASTERS: dict[int, tuple[weakref.ref, np.ndarray, FitRaster]] = {}


def _box_gap(lo_a: float, hi_a: float, lo_b: float, hi_b: float) -> float:
    return max(0.0, lo_b - hi_a, lo_a - hi_b)


def build_fit_raster(ws: Workspace, radius_m: float = ROBOT_RADIUS_M + SAMPLE_M / 2) -> FitRaster:
    """Build the fine "disk fits" raster of ``ws`` (uncached; use ``fit_raster``).

    A fine pixel fits when its box is at least ``radius_m`` from every non-free grid square
    (exact axis-aligned box distance). Cells outside the grid count as non-free.
    """
    res = ws.resolution
    fine = res / UPSAMPLE
    reach = int(np.ceil(radius_m / res)) + 1
    nonfree = np.pad(ws.occupancy != FREE, reach, constant_values=True)
    h, w = ws.shape
    out = np.zeros((h * UPSAMPLE, w * UPSAMPLE), dtype=bool)
    for sy in range(UPSAMPLE):
        for sx in range(UPSAMPLE):
            ok = np.ones((h, w), dtype=bool)
            for dr in range(-reach, reach + 1):
                gy = _box_gap(sy * fine, (sy + 1) * fine, dr * res, (dr + 1) * res)
                for dc in range(-reach, reach + 1):
                    gx = _box_gap(sx * fine, (sx + 1) * fine, dc * res, (dc + 1) * res)
                    if gx * gx + gy * gy < radius_m * radius_m:
                        ok &= ~nonfree[reach + dr : reach + dr + h, reach + dc : reach + dc + w]
            out[sy::UPSAMPLE, sx::UPSAMPLE] = ok
    fits = np.pad(out, 1, constant_values=False)
    return FitRaster(fits=fits, flat=fits.ravel(), origin=tuple(ws.origin), fine_m=fine, radius_m=radius_m)


def fit_raster(ws: Workspace) -> FitRaster:
    """The cached "disk fits" raster of this workspace object.

    Cached by object identity (and the identity of its occupancy array); a workspace whose
    occupancy is edited in place must not be reused after its first motion query.
    """
    key = id(ws)
    hit = _RASTERS.get(key)
    if hit is not None and hit[0]() is ws and hit[1] is ws.occupancy:
        return hit[2]
    raster = build_fit_raster(ws)
    _RASTERS[key] = (weakref.ref(ws, lambda _r, k=key: _RASTERS.pop(k, None)), ws.occupancy, raster)
    return raster


def normalise_deg(psi):
    """Degrees into [0, 360) (``np.mod`` alone can return 360.0 for tiny negatives)."""
    out = np.mod(np.asarray(psi, dtype=np.float64), 360.0)
    return np.where(out >= 360.0, out - 360.0, out)


def disk_fits(ws: Workspace, x, y) -> np.ndarray:
    """bool: the robot's disk fits at world points (x, y) metres, by the bumper's raster."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return fit_raster(ws).lookup(x, y)


def clearance_m(ws: Workspace, x, y, reach_m: float = 0.5) -> np.ndarray:
    """Exact distance (metres) from world points to the nearest non-free cell's square.

    Squares are searched within ``reach_m``; the answer is capped at ``reach_m``. Outside the
    grid counts as non-free (a point outside the grid has clearance 0). For tests and tools;
    the bumper uses the raster.
    """
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    res = ws.resolution
    k = int(np.ceil(reach_m / res)) + 1
    nonfree = np.pad(ws.occupancy != FREE, k, constant_values=True)
    ox, oy = ws.origin
    col = np.floor((x - ox) / res).astype(np.intp)
    row = np.floor((y - oy) / res).astype(np.intp)
    h, w = ws.shape
    best = np.full(x.shape, reach_m)
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            r = row + dr
            c = col + dc
            rr = np.clip(r + k, 0, h + 2 * k - 1)
            cc = np.clip(c + k, 0, w + 2 * k - 1)
            blocked = nonfree[rr, cc]
            x0 = ox + c * res
            y0 = oy + r * res
            gx = np.maximum(0.0, np.maximum(x0 - x, x - (x0 + res)))
            gy = np.maximum(0.0, np.maximum(y0 - y, y - (y0 + res)))
            d = np.hypot(gx, gy)
            best = np.where(blocked & (d < best), d, best)
    inside = (x >= ox) & (y >= oy) & (x <= ox + w * res) & (y <= oy + h * res)
    return np.where(inside, best, 0.0).reshape(np.shape(x))


def _path_fits(raster: FitRaster, poses: np.ndarray, headings_deg: np.ndarray) -> np.ndarray:
    """bool (N, K, N_SAMPLES): the disk fits at each sample of the moves along headings (N, K)."""
    rad = np.deg2rad(headings_deg)
    xs = poses[:, 0, None, None] + np.cos(rad)[:, :, None] * _OFFSETS_M
    ys = poses[:, 1, None, None] + np.sin(rad)[:, :, None] * _OFFSETS_M
    return raster.lookup(xs, ys)


def _as_poses(poses) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must be (N, 3) (x m, y m, psi deg), got shape {p.shape}")
    return p


def safe_mask(ws: Workspace, poses) -> np.ndarray:
    """bool (N, 13): which actions are safe at each pose (x m, y m, psi deg).

    Action k >= 1 is safe when the disk fits at every sample of its 0.5 m move after the turn;
    theta_o (0) is safe when any of the 72 fine headings (every 5 degrees) is safe.
    """
    p = _as_poses(poses)
    raster = fit_raster(ws)
    n = p.shape[0]
    mask = np.zeros((n, NUM_ACTIONS), dtype=bool)
    if n == 0:
        return mask
    fixed = _path_fits(raster, p, p[:, 2, None] + FIXED_TURNS_DEG).all(axis=2)
    mask[:, 1:] = fixed
    any_fixed = fixed.any(axis=1)
    mask[:, 0] = any_fixed
    rest = np.flatnonzero(~any_fixed)
    if rest.size:
        fine = _path_fits(raster, p[rest], p[rest, 2, None] + FINE_TURNS_DEG).all(axis=2)
        mask[rest, 0] = fine.any(axis=1)
    return mask


def fine_safe(ws: Workspace, poses) -> np.ndarray:
    """bool (N, 72): which fine headings ``psi + j*5`` degrees theta_o may draw at each pose."""
    p = _as_poses(poses)
    return _path_fits(fit_raster(ws), p, p[:, 2, None] + FINE_TURNS_DEG).all(axis=2)


def _rng_for(rng, i: int) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return rng[i]


def apply_actions(
    ws: Workspace,
    poses,
    actions,
    rng: np.random.Generator | Sequence[np.random.Generator],
) -> tuple[np.ndarray, np.ndarray]:
    """Apply one action to each pose: turn, then the 0.5 m move with the bumper.

    ``poses`` (N, 3) (x m, y m, psi deg), ``actions`` (N,) ints in 0..12. ``rng`` is one
    Generator (used in pose order, only for theta_o) or one Generator per pose (so that each
    episode's draws depend only on its own generator). Returns ``(new_poses (N, 3),
    collided (N,) bool)``; new headings are in [0, 360). Each theta_o draws exactly one
    integer from its generator.
    """
    p = _as_poses(poses)
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    if a.shape[0] != p.shape[0]:
        raise ValueError(f"{p.shape[0]} poses but {a.shape[0]} actions")
    if a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS):
        raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}, got {a.tolist()}")
    raster = fit_raster(ws)
    n = p.shape[0]
    heading = np.empty(n)
    n_ok = np.zeros(n, dtype=np.intp)  # samples that fit before the first that does not
    fixed = np.flatnonzero(a > 0)
    if fixed.size:
        heading[fixed] = p[fixed, 2] + FIXED_TURNS_DEG[a[fixed] - 1]
        fits = _path_fits(raster, p[fixed], heading[fixed, None])[:, 0, :]
        n_ok[fixed] = np.where(fits.all(axis=1), N_SAMPLES, np.argmin(fits, axis=1))
    rand = np.flatnonzero(a == 0)
    if rand.size:
        safe = _path_fits(raster, p[rand], p[rand, 2, None] + FINE_TURNS_DEG).all(axis=2)
        for row, i in enumerate(rand):
            choices = np.flatnonzero(safe[row])
            g = _rng_for(rng, int(i))
            if choices.size:
                j = choices[int(g.integers(choices.size))]
                n_ok[i] = N_SAMPLES
            else:
                j = int(g.integers(N_FINE))
                n_ok[i] = 0
            heading[i] = p[i, 2] + FINE_TURNS_DEG[j]
    collided = n_ok < N_SAMPLES
    travel = _OFFSETS_M[np.maximum(n_ok - 1, 0)]
    rad = np.deg2rad(heading)
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + np.cos(rad) * travel
    out[:, 1] = p[:, 1] + np.sin(rad) * travel
    out[:, 2] = normalise_deg(heading)
    return out, collided


def apply_action(ws: Workspace, pose, action: int, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """One pose, one action: ``(new_pose (3,), collided)``. See ``apply_actions``."""
    out, collided = apply_actions(ws, np.asarray(pose, dtype=np.float64)[None, :], [int(action)], rng)
    return out[0], bool(collided[0])


SUCCESS_RADIUS_M = 0.25
"""An episode succeeds when the robot's centre is within this distance of the goal (docs/design.md §1)."""
