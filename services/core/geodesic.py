"""Geodesic distance to the goal (docs/design.md §6): Dijkstra on the inflated grid.

Graph
-----
Nodes are the grid cells (0.1 m) whose centre disk of radius ``ROBOT_RADIUS_M`` (0.18 m) lies in
free space (exact box distance to every non-free square >= 0.18 m; outside the grid is
non-free): the obstacles inflated by the robot's radius. 8-connected: 0.1 m to the four
sides, sqrt(2)*0.1 m diagonally. A diagonal step is allowed only when both cells it cuts
past are nodes too (no corner cutting through the inflated zone).

The goal's own cell is a node whenever it is free, even if it lies in the inflated zone; a goal
on a non-free cell is an error. The search starts from the goal's cell and from every node
within ``SEED_M`` (0.3 m) of the goal that sees it along a free straight line, each at its
Euclidean distance to the goal point, so a goal close to a wall stays reachable and
``field[c]`` is the length of a shortest path (graph steps, then one straight segment) from the
centre of cell c to the goal point. Cells that are not nodes, or that the goal cannot reach,
hold ``inf``.

Distances at continuous points
------------------------------
``geodesic_distance`` answers ``min_c field[c] + |p - centre(c)|`` over the cells whose
centres lie within ``NEAR_M`` (0.2 m) of p (the point's own cell always does; a point in the
inflated zone or between cells thus takes its best reachable neighbour), and the straight
line ``|p - goal|`` when that is at most ``SEED_M`` (0.3 m, as for the field's seeds) and
crosses free cells only (sampled every 1 cm), so the goal itself reads 0 and a point in sight
of the goal within the 0.25 m success radius reads at most 0.25 m. ``inf`` when no reachable
cell is that near. Within 0.2 m of a point whose disk fits there is no wall between it and
those centres, so the answer is the length of a real path: an upper bound on the continuous
geodesic, longer by the 8-connected metric's detours (at most 8% on open floor) plus < 0.1 m.

Start poses: ``StartSampler`` draws uniformly over the reachable area: a random candidate cell,
a uniform point in it, a uniform heading, kept when the disk fits (bumper raster), some action
(theta_o included) is safe, the geodesic distance lies in the range and the point is not
already within 0.25 m of the goal (vectorised rejection sampling, bounded rounds).

Speed: Python heapq over flat indices; an open 600 x 500 grid (293k nodes) takes 0.43 s, the
largest shipped workspace (nav2_warehouse, 240 x 240) 0.05 s, on this machine's CPU. Fields are
cached in memory per (workspace name, goal, occupancy digest, radius) and, when a cache
directory is given, in ``<dir>/geodesic-<name>-<key>.npz``.
"""

from __future__ import annotations

import hashlib
import heapq
import math
from pathlib import Path

import numpy as np

from services.core import motion
from services.core.grid import (
    FREE,
    ROBOT_RADIUS_M,
    Workspace,
    occupancy_at,
    world_to_cell,
)

NEAR_M = 0.2
"""Radius (metres) within which a continuous point may use a neighbouring cell's value."""
SEED_M = 0.3
"""Nodes this close to the goal (metres, free straight line) start at their Euclidean distance."""
STRAIGHT_M = 0.1
DIAGONAL_M = math.sqrt(2.0) * 0.1

_MEMO: dict[tuple, np.ndarray] = {}
_MEMO_MAX = 64


def traversable(ws: Workspace, radius_m: float = ROBOT_RADIUS_M) -> np.ndarray:
    """bool (H, W): cells whose centre disk of ``radius_m`` overlaps no non-free square."""
    res = ws.resolution
    reach = int(np.ceil(radius_m / res)) + 1
    nonfree = np.pad(ws.occupancy != FREE, reach, constant_values=True)
    h, w = ws.shape
    ok = ws.occupancy == FREE
    for dr in range(-reach, reach + 1):
        gy = max(0.0, abs(dr) * res - res / 2)
        for dc in range(-reach, reach + 1):
            gx = max(0.0, abs(dc) * res - res / 2)
            if gx * gx + gy * gy < radius_m * radius_m - 1e-12:
                ok &= ~nonfree[reach + dr : reach + dr + h, reach + dc : reach + dc + w]
    return ok


def _goal_cell(ws: Workspace, goal) -> tuple[int, int]:
    gx, gy = float(goal[0]), float(goal[1])
    row, col = world_to_cell(ws, gx, gy)
    row, col = int(row), int(col)
    h, w = ws.shape
    if not (0 <= row < h and 0 <= col < w):
        raise ValueError(f"goal ({gx:.3f}, {gy:.3f}) m is outside the grid of {ws.name!r}")
    if ws.occupancy[row, col] != FREE:
        raise ValueError(f"goal ({gx:.3f}, {gy:.3f}) m lies on a non-free cell ({row}, {col}) of {ws.name!r}")
    return row, col


def dijkstra(nodes: np.ndarray, seeds: dict[tuple[int, int], float],
             straight: float = STRAIGHT_M, diagonal: float = DIAGONAL_M) -> np.ndarray:
    """Shortest 8-connected path lengths from the seed cells over ``nodes`` (bool (H, W)).

    ``seeds`` maps (row, col) -> initial distance. No corner cutting: a diagonal step needs
    both side cells to be nodes. Returns float64 (H, W), inf where unreached.
    """
    h, w = nodes.shape
    wp = w + 2
    pad = np.zeros((h + 2, wp), dtype=bool)
    pad[1:-1, 1:-1] = nodes
    ok = pad.ravel().tolist()
    dist = [math.inf] * ((h + 2) * wp)
    heap: list[tuple[float, int]] = []
    for (r, c), d0 in seeds.items():
        i = (r + 1) * wp + (c + 1)
        if d0 < dist[i]:
            dist[i] = d0
            heap.append((d0, i))
    heapq.heapify(heap)
    # (offset, cost, side offset a, side offset b) -- sides only matter for diagonals
    n, s, e, west = wp, -wp, 1, -1
    steps = (
        (e, straight, 0, 0), (west, straight, 0, 0), (n, straight, 0, 0), (s, straight, 0, 0),
        (n + e, diagonal, n, e), (n + west, diagonal, n, west),
        (s + e, diagonal, s, e), (s + west, diagonal, s, west),
    )
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        d, i = pop(heap)
        if d > dist[i]:
            continue
        for off, cost, sa, sb in steps:
            j = i + off
            if not ok[j]:
                continue
            if sa and not (ok[i + sa] and ok[i + sb]):
                continue
            nd = d + cost
            if nd < dist[j]:
                dist[j] = nd
                push(heap, (nd, j))
    return np.asarray(dist, dtype=np.float64).reshape(h + 2, wp)[1:-1, 1:-1]


def _line_free(ws: Workspace, x0: float, y0: float, x1: float, y1: float, step_m: float = 0.01) -> bool:
    n = max(2, int(math.ceil(math.hypot(x1 - x0, y1 - y0) / step_m)) + 1)
    t = np.linspace(0.0, 1.0, n)
    row, col = world_to_cell(ws, x0 + t * (x1 - x0), y0 + t * (y1 - y0))
    h, w = ws.shape
    if row.min() < 0 or col.min() < 0 or row.max() >= h or col.max() >= w:
        return False
    return bool((ws.occupancy[row, col] == FREE).all())


def compute_field(ws: Workspace, goal=None, radius_m: float = ROBOT_RADIUS_M) -> np.ndarray:
    """The distance field (uncached): float32 (H, W) metres from each cell centre to the goal.

    Seeds: the goal's cell (a node whenever it is free) and every node whose centre lies within
    ``SEED_M`` of the goal with a free straight line to it, each at its Euclidean distance. So a
    goal close to a wall, whose own cell is inside the inflated zone, is still reached from the
    nodes just outside that zone.
    """
    goal = ws.goal if goal is None else goal
    gx, gy = float(goal[0]), float(goal[1])
    row, col = _goal_cell(ws, goal)
    nodes = traversable(ws, radius_m)
    nodes[row, col] = True
    ox, oy = ws.origin
    res = ws.resolution
    seeds: dict[tuple[int, int], float] = {}
    k = int(math.ceil(SEED_M / res)) + 1
    h, w = ws.shape
    for r in range(max(0, row - k), min(h, row + k + 1)):
        for c in range(max(0, col - k), min(w, col + k + 1)):
            if not nodes[r, c]:
                continue
            cx, cy = ox + (c + 0.5) * res, oy + (r + 0.5) * res
            d = math.hypot(gx - cx, gy - cy)
            if (r, c) == (row, col) or (d <= SEED_M and _line_free(ws, cx, cy, gx, gy)):
                seeds[(r, c)] = d
    return dijkstra(nodes, seeds).astype(np.float32)


def _key(ws: Workspace, goal, radius_m: float) -> tuple:
    digest = hashlib.blake2b(np.ascontiguousarray(ws.occupancy).tobytes(), digest_size=8)
    digest.update(repr(ws.shape).encode())
    digest.update(repr((tuple(ws.origin), ws.resolution)).encode())
    return (ws.name, round(float(goal[0]), 6), round(float(goal[1]), 6), round(radius_m, 6), digest.hexdigest())


def distance_field(ws: Workspace, goal=None, cache_dir: str | Path | None = None,
                   radius_m: float = ROBOT_RADIUS_M) -> np.ndarray:
    """Cached distance field to ``goal`` (default ``ws.goal``): float32 (H, W) metres, inf
    where unreachable. Treat the returned array as read-only (it is shared)."""
    goal = ws.goal if goal is None else goal
    key = _key(ws, goal, radius_m)
    hit = _MEMO.get(key)
    if hit is not None:
        return hit
    path = None
    if cache_dir is not None:
        tag = hashlib.blake2b(repr(key).encode(), digest_size=8).hexdigest()
        safe_name = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in ws.name)
        path = Path(cache_dir) / f"geodesic-{safe_name}-{tag}.npz"
        if path.exists():
            with np.load(path) as z:
                field = z["field"].astype(np.float32)
            if field.shape == ws.shape:
                return _remember(key, field)
    field = compute_field(ws, goal, radius_m)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, field=field)
        tmp.replace(path)
    return _remember(key, field)


def _remember(key: tuple, field: np.ndarray) -> np.ndarray:
    field.setflags(write=False)
    if len(_MEMO) >= _MEMO_MAX:
        _MEMO.pop(next(iter(_MEMO)))
    _MEMO[key] = field
    return field


_NEAR_OFFSETS = np.array([(dr, dc) for dr in range(-2, 3) for dc in range(-2, 3)], dtype=np.intp)


def geodesic_distance(ws: Workspace, field: np.ndarray, points, goal=None) -> np.ndarray:
    """(N,) metres from continuous points to the goal (see the module docstring).

    ``points`` is (N, 2) or (N, 3) (x m, y m[, psi deg]; the heading is ignored) or one point.
    ``goal`` defaults to ``ws.goal`` and must be the field's goal.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    x, y = p[:, 0], p[:, 1]
    goal = ws.goal if goal is None else goal
    res = ws.resolution
    ox, oy = ws.origin
    h, w = field.shape
    row, col = world_to_cell(ws, x, y)
    rr = row[:, None] + _NEAR_OFFSETS[:, 0]
    cc = col[:, None] + _NEAR_OFFSETS[:, 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    val = field[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)].astype(np.float64)
    off = np.hypot(ox + (cc + 0.5) * res - x[:, None], oy + (rr + 0.5) * res - y[:, None])
    val = np.where(inside & (off <= NEAR_M + 1e-9), val + off, np.inf)
    best = val.min(axis=1)
    gx, gy = float(goal[0]), float(goal[1])
    straight = np.hypot(x - gx, y - gy)
    near = np.flatnonzero(straight <= SEED_M)
    if near.size:
        t = np.linspace(0.0, 1.0, 32)
        sx = x[near, None] + (gx - x[near, None]) * t
        sy = y[near, None] + (gy - y[near, None]) * t
        sees = (occupancy_at(ws, sx, sy) == FREE).all(axis=1)
        best[near] = np.where(sees, np.minimum(best[near], straight[near]), best[near])
    return best


class StartSampler:
    """Random start poses with a geodesic distance to the goal in ``dist_range`` metres.

    Built once per (workspace, field, range): it holds the candidate cells.
    """

    def __init__(self, ws: Workspace, field: np.ndarray, dist_range: tuple[float, float] | None = None,
                 max_rounds: int = 100):
        lo, hi = (ws.start_distance if dist_range is None else dist_range)
        lo, hi = float(lo), float(hi)
        if not lo <= hi:
            raise ValueError(f"dist_range must be (low, high) with low <= high, got ({lo}, {hi})")
        self.ws, self.field, self.range, self.max_rounds = ws, field, (lo, hi), max_rounds
        reach = NEAR_M + 0.1
        finite = np.isfinite(field)
        cand = finite & (field >= lo - reach) & (field <= hi + reach)
        self.cells = np.flatnonzero(cand)
        if self.cells.size == 0:
            if finite.any():
                span = f"reachable cells lie {float(field[finite].min()):.2f}-{float(field[finite].max()):.2f} m away"
            else:
                span = "no cell is reachable"
            raise ValueError(f"no start in {ws.name!r} with geodesic distance in [{lo}, {hi}] m: {span}")

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 3) poses (x m, y m, psi deg in [0, 360))."""
        ws, lo, hi = self.ws, *self.range
        w = ws.shape[1]
        res = ws.resolution
        ox, oy = ws.origin
        got: list[np.ndarray] = []
        have = 0
        for _ in range(self.max_rounds):
            if have >= n:
                break
            m = max(4 * (n - have), 16)
            idx = self.cells[rng.integers(self.cells.size, size=m)]
            row, col = np.divmod(idx, w)
            x = ox + (col + rng.random(m)) * res
            y = oy + (row + rng.random(m)) * res
            psi = rng.random(m) * 360.0
            cand = np.column_stack([x, y, psi])
            keep = motion.disk_fits(ws, x, y)
            d = geodesic_distance(ws, self.field, cand)
            keep &= (d >= lo) & (d <= hi)
            keep &= np.hypot(x - ws.goal[0], y - ws.goal[1]) > motion.SUCCESS_RADIUS_M
            if keep.any():
                keep[keep] = motion.safe_mask(ws, cand[keep])[:, 0]
            got.append(cand[keep])
            have += int(keep.sum())
        if have < n:
            raise RuntimeError(
                f"found only {have} of {n} start poses in {ws.name!r} with geodesic distance in "
                f"[{lo}, {hi}] m after {self.max_rounds} rounds"
            )
        return np.concatenate(got)[:n]
