"""A robot's body: its radius and how it executes a subgoal (docs/design.md §13).

Every planner answers one of the 13 actions of ``protocol.actions``, read as a *subgoal* in the
robot's frame: action k = 1..12 is the point 0.5 m away at bearing ``(k-1)*30`` degrees
(counter-clockwise from the heading), theta_o (0) the same at a random safe fine bearing
(every 5 degrees). A body decides how it gets there:

``turn_then_move`` (the paper's robot, ``PAPER``)
    turn on the spot to the bearing, then 0.5 m straight; ``services.core.motion`` exactly.
``holonomic``
    move straight to the subgoal without turning, ``tick_m`` per control tick (0.25 m: a
    subgoal is two ticks); the heading never changes.
``diff_drive``
    a differential-drive base at ``rate_hz`` with ``|v| <= max_v_mps`` and
    ``|omega| <= max_omega_radps``: while the subgoal's bearing is more than
    ``ALIGN_DEG`` off the heading it turns on the spot (as fast as allowed, never past the
    bearing); then it follows pure pursuit, the arc through the subgoal tangent to the heading,
    until it is within ``REACHED_M`` of the subgoal or ``MAX_TICKS`` ticks have passed. So a
    subgoal takes several ticks, the path bends and the final heading is the arc's, not the
    bearing.

Bumper: the body is a disk of ``radius_m``; it fits where ``motion.build_fit_raster`` with that
radius says so. Every executed path is sampled at most ``motion.SAMPLE_M`` (0.025 m) apart (a
diff-drive tick is integrated in sub-steps); a subgoal is safe when the disk fits at every
sample, and a move that would collide stops at the last sample that fits (``collided``).
Poses are ``(x m, y m, psi deg)`` in the world frame of ``services.core.grid``.
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.actions import NUM_ACTIONS, STEP_M
from services.core import motion
from services.core.grid import ROBOT_RADIUS_M, Workspace

MOTIONS = ("turn_then_move", "holonomic", "diff_drive")
ALIGN_DEG = 20.0
"""diff_drive: turn on the spot while the subgoal is more than this off the heading, degrees"""
REACHED_M = 0.02
"""diff_drive: the subgoal is reached within this distance, metres"""
MAX_TICKS = 80
"""diff_drive: control ticks per subgoal at most (8 s at 10 Hz; a 180-degree turn and the 0.5 m
take 3.1 s at the limits)"""


@dataclass(frozen=True)
class Body:
    """A robot's disk and motion (module docstring). ``Body()`` is the paper's robot."""

    radius_m: float = ROBOT_RADIUS_M
    """the bumper's disk, metres"""
    motion: str = "turn_then_move"
    """one of ``MOTIONS``"""
    tick_m: float = 0.25
    """holonomic: metres per control tick"""
    rate_hz: float = 10.0
    """diff_drive: control ticks per second"""
    max_v_mps: float = 0.5
    """diff_drive: forward speed limit, metres per second"""
    max_omega_radps: float = 1.5
    """diff_drive: turn rate limit, radians per second"""

    def __post_init__(self):
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")
        for name in ("radius_m", "tick_m", "rate_hz", "max_v_mps", "max_omega_radps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0, got {v!r}")
        if self.motion == "diff_drive" and self.max_v_mps / self.rate_hz / _SUBSTEPS > motion.SAMPLE_M + 1e-12:
            raise ValueError(f"diff_drive moves {self.max_v_mps / self.rate_hz:g} m per tick: at most "
                             f"{motion.SAMPLE_M * _SUBSTEPS:g} m keeps the bumper's samples {motion.SAMPLE_M} m apart")

    @property
    def is_paper(self) -> bool:
        """the paper's robot, whose motion is ``services.core.motion`` bit for bit"""
        return self == PAPER

    def ticks(self, bearing_deg: float) -> int:
        """Control ticks an unobstructed subgoal at this bearing (robot frame, degrees) takes."""
        if self.motion == "turn_then_move":
            return 1
        if self.motion == "holonomic":
            return int(math.ceil(STEP_M / self.tick_m - 1e-9))
        p = np.zeros((1, 3))
        return int(_diff_drive_paths(self, p, np.array([[bearing_deg]]))[1][0, 0])


PAPER = Body()


def of_info(info) -> Body:
    """The body of a wire ``protocol.sim.RobotInfo`` (the simulator's ``InfoReply.robots``)."""
    return Body(radius_m=info.radius_m, motion=info.motion, tick_m=info.tick_m, rate_hz=info.rate_hz,
                max_v_mps=info.max_v_mps, max_omega_radps=info.max_omega_radps)
_SUBSTEPS = 2
"""diff_drive: integration sub-steps per control tick (the bumper's samples)"""


# ---- rasters of other radii ----

_RASTERS: dict[tuple[int, float], tuple[weakref.ref, np.ndarray, motion.FitRaster]] = {}


def fit_raster(ws: Workspace, radius_m: float) -> motion.FitRaster:
    """The cached "disk fits" raster of ``ws`` for a disk of ``radius_m`` (motion.fit_raster for the paper's)."""
    if radius_m == ROBOT_RADIUS_M:
        return motion.fit_raster(ws)
    key = (id(ws), float(radius_m))
    hit = _RASTERS.get(key)
    if hit is not None and hit[0]() is ws and hit[1] is ws.occupancy:
        return hit[2]
    raster = motion.build_fit_raster(ws, radius_m + motion.SAMPLE_M / 2)
    _RASTERS[key] = (weakref.ref(ws, lambda _r, k=key: _RASTERS.pop(k, None)), ws.occupancy, raster)
    return raster


def disk_fits(ws: Workspace, body: Body, x, y) -> np.ndarray:
    """bool: the body's disk fits at world points (x, y) metres."""
    return fit_raster(ws, body.radius_m).lookup(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))


# ---- executed paths ----

def paths(body: Body, poses: np.ndarray, bearings_deg: np.ndarray) -> np.ndarray:
    """Samples (N, K, T, 3) of the paths from poses (N, 3) to the subgoals 0.5 m away at
    ``bearings_deg`` (N, K) degrees robot frame, unobstructed; sample 0 is where the body is
    once a turn on the spot is made, the last is the end pose."""
    if body.motion == "diff_drive":
        return _moved(poses, _relative_paths(body, bearings_deg))
    head = poses[:, 2, None] + bearings_deg
    rad = np.deg2rad(head)
    off = np.linspace(0.0, STEP_M, motion.N_SAMPLES)
    out = np.empty(head.shape + (motion.N_SAMPLES, 3))
    out[..., 0] = poses[:, 0, None, None] + np.cos(rad)[..., None] * off
    out[..., 1] = poses[:, 1, None, None] + np.sin(rad)[..., None] * off
    out[..., 2] = (head if body.motion == "turn_then_move" else np.broadcast_to(poses[:, 2, None], head.shape))[..., None]
    return out


@functools.lru_cache(maxsize=256)
def _relative_path(body: Body, bearing_deg: float) -> np.ndarray:
    """The diff-drive path (T, 3) from the pose (0, 0, 0) to the subgoal at this bearing. The
    controller sees only the subgoal relative to the robot, so every other pose's path is this one
    moved there (``_moved``): computed once per bearing, not once per pose."""
    out = _diff_drive_paths(body, np.zeros((1, 3)), np.array([[bearing_deg]]))[0][0, 0]
    out.setflags(write=False)
    return out


def _relative_paths(body: Body, bearings_deg: np.ndarray) -> np.ndarray:
    """(N, K, T, 3) relative paths, each padded with its end pose to the longest."""
    b = np.asarray(bearings_deg, dtype=np.float64)
    keys = np.round(b, 9)
    uniq, inv = np.unique(keys, return_inverse=True)
    rel = [_relative_path(body, float(u)) for u in uniq]
    t = max(len(r) for r in rel)
    table = np.stack([np.concatenate([r, np.repeat(r[-1:], t - len(r), axis=0)]) for r in rel])
    return table[inv.reshape(b.shape)]


def _moved(poses: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Relative paths (N, K, T, 3) carried to the world frame of poses (N, 3)."""
    psi = np.deg2rad(poses[:, 2])[:, None, None]
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(rel)
    out[..., 0] = poses[:, 0, None, None] + c * rel[..., 0] - s * rel[..., 1]
    out[..., 1] = poses[:, 1, None, None] + s * rel[..., 0] + c * rel[..., 1]
    out[..., 2] = poses[:, 2, None, None] + rel[..., 2]
    return out


def _diff_drive_paths(body: Body, poses: np.ndarray, bearings_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(samples (N, K, T, 3), ticks taken (N, K)) of the diff-drive controller (module docstring)."""
    n, k = bearings_deg.shape
    x = np.repeat(poses[:, 0], k).astype(np.float64)
    y = np.repeat(poses[:, 1], k).astype(np.float64)
    th = np.deg2rad(np.repeat(poses[:, 2], k))
    b = th + np.deg2rad(bearings_deg.reshape(-1))
    gx, gy = x + STEP_M * np.cos(b), y + STEP_M * np.sin(b)
    dt = 1.0 / body.rate_hz
    h = dt / _SUBSTEPS
    align = math.radians(ALIGN_DEG)
    samples = [np.stack([x, y, th], axis=1)]
    ticks = np.zeros(x.shape, dtype=np.int64)
    done = np.zeros(x.shape, dtype=bool)
    for _ in range(MAX_TICKS):
        dx, dy = gx - x, gy - y
        dist = np.hypot(dx, dy)
        done |= dist <= REACHED_M
        if done.all():
            break
        alpha = np.arctan2(dy, dx) - th
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        turning = np.abs(alpha) > align
        v = np.where(turning, 0.0, np.minimum(body.max_v_mps, dist / dt))
        # pure pursuit: the arc through the subgoal tangent to the heading has curvature 2 sin(alpha) / dist
        with np.errstate(divide="ignore", invalid="ignore"):
            w_arc = np.where(dist > 0, 2.0 * v * np.sin(alpha) / dist, 0.0)
        w_turn = np.sign(alpha) * np.minimum(body.max_omega_radps, np.abs(alpha) / dt)
        w = np.clip(np.where(turning, w_turn, w_arc), -body.max_omega_radps, body.max_omega_radps)
        v = np.where(done, 0.0, v)
        w = np.where(done, 0.0, w)
        ticks += ~done
        for _s in range(_SUBSTEPS):
            # exact unicycle integration over the sub-step (an arc, or a straight line when w = 0)
            wh = w * h
            small = np.abs(wh) < 1e-9
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.where(small, 0.0, v / np.where(small, 1.0, w))
            x = np.where(small, x + v * h * np.cos(th), x + r * (np.sin(th + wh) - np.sin(th)))
            y = np.where(small, y + v * h * np.sin(th), y - r * (np.cos(th + wh) - np.cos(th)))
            th = th + wh
            samples.append(np.stack([x, y, th], axis=1))
    out = np.stack(samples, axis=1).reshape(n, k, len(samples), 3)
    out[..., 2] = np.rad2deg(out[..., 2])
    return out, ticks.reshape(n, k)


def _fits_along(ws: Workspace, body: Body, pts: np.ndarray) -> np.ndarray:
    """bool (..., T): the disk fits at every sample of paths (..., T, 3)."""
    return fit_raster(ws, body.radius_m).lookup(pts[..., 0], pts[..., 1])


def safe_mask(ws: Workspace, body: Body, poses) -> np.ndarray:
    """bool (N, 13): which subgoals this body reaches without touching anything (see motion.safe_mask)."""
    if body.is_paper:
        return motion.safe_mask(ws, poses)
    p = motion._as_poses(poses)
    n = p.shape[0]
    mask = np.zeros((n, NUM_ACTIONS), dtype=bool)
    if n == 0:
        return mask
    fixed = _fits_along(ws, body, paths(body, p, np.broadcast_to(motion.FIXED_TURNS_DEG, (n, 12)))).all(axis=2)
    mask[:, 1:] = fixed
    mask[:, 0] = fixed.any(axis=1)
    rest = np.flatnonzero(~mask[:, 0])
    if rest.size:
        mask[rest, 0] = fine_safe(ws, body, p[rest]).any(axis=1)
    return mask


def fine_safe(ws: Workspace, body: Body, poses) -> np.ndarray:
    """bool (N, 72): which fine bearings ``j*5`` degrees theta_o may draw at each pose."""
    if body.is_paper:
        return motion.fine_safe(ws, poses)
    p = motion._as_poses(poses)
    return _fits_along(ws, body, paths(body, p, np.broadcast_to(motion.FINE_TURNS_DEG, (p.shape[0], motion.N_FINE)))).all(axis=2)


def ends(body: Body, poses: np.ndarray, bearings_deg: np.ndarray) -> np.ndarray:
    """End poses (N, K, 3) of unobstructed subgoals at ``bearings_deg`` (K,) from poses (N, 3),
    headings in [0, 360)."""
    p = motion._as_poses(poses)
    b = np.broadcast_to(np.asarray(bearings_deg, dtype=np.float64), (p.shape[0], len(bearings_deg)))
    out = paths(body, p, b)[:, :, -1, :].copy()
    out[..., 2] = motion.normalise_deg(out[..., 2])
    return out


def apply_actions(ws: Workspace, body: Body, poses, actions,
                  rng: np.random.Generator | Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
    """Execute one subgoal per pose with this body: ``(new_poses (N, 3), collided (N,))``, as
    ``motion.apply_actions`` (the same draws for theta_o: one integer each)."""
    if body.is_paper:
        return motion.apply_actions(ws, poses, actions, rng)
    p = motion._as_poses(poses)
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    if a.shape[0] != p.shape[0]:
        raise ValueError(f"{p.shape[0]} poses but {a.shape[0]} actions")
    if a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS):
        raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}, got {a.tolist()}")
    n = p.shape[0]
    bearing = np.zeros(n)
    fixed = a > 0
    bearing[fixed] = motion.FIXED_TURNS_DEG[a[fixed] - 1]
    blocked_turn = np.zeros(n, dtype=bool)
    rand = np.flatnonzero(~fixed)
    if rand.size:
        safe = fine_safe(ws, body, p[rand])
        for row, i in enumerate(rand):
            choices = np.flatnonzero(safe[row])
            g = motion._rng_for(rng, int(i))
            if choices.size:
                bearing[i] = motion.FINE_TURNS_DEG[choices[int(g.integers(choices.size))]]
            else:
                bearing[i] = motion.FINE_TURNS_DEG[int(g.integers(motion.N_FINE))]
                blocked_turn[i] = True
    out = np.empty_like(p)
    collided = np.zeros(n, dtype=bool)
    if n == 0:
        return out, collided
    pts = paths(body, p, bearing[:, None])[:, 0]  # (N, T, 3)
    fits = _fits_along(ws, body, pts)
    all_fit = fits.all(axis=1) & ~blocked_turn
    n_ok = np.where(all_fit, fits.shape[1], np.argmin(fits, axis=1))
    n_ok = np.where(blocked_turn, 0, n_ok)
    last = np.maximum(n_ok - 1, 0)
    end = pts[np.arange(n), last]
    out[:, 0:2] = np.where((n_ok == 0)[:, None], p[:, 0:2], end[:, 0:2])
    # a turn on the spot is made even when the move is blocked (as the paper's bumper does)
    out[:, 2] = np.where(n_ok == 0, pts[:, 0, 2], end[:, 2])
    collided = ~all_fit
    out[:, 2] = motion.normalise_deg(out[:, 2])
    return out, collided
