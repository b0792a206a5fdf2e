"""Occupancy grids and workspaces: the conventions every service shares.

Frames and axes
---------------
- World frame: metres, x to the right, y up; headings ``psi`` in degrees, counter-clockwise
  from +x (0 = facing +x, 90 = facing +y).
- Grid: a numpy array indexed ``[row, col]`` with ``row = iy`` (y index, row 0 is the lowest y)
  and ``col = ix``. Cell ``(iy, ix)`` covers x in ``[ox + ix*res, ox + (ix+1)*res)`` and y in
  ``[oy + iy*res, oy + (iy+1)*res)``; its centre is at ``+0.5*res``. ``res`` is 0.1 m for
  every workspace (maps are resampled on load).
- Pictures of a grid are drawn with row 0 at the bottom (``np.flipud`` before writing a PNG),
  so that north is up.
- Colours are RGB ``uint8`` everywhere (OpenCV wants BGR: convert only when writing files).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the wire type, for annotations only: core does not depend on the protocol
    from protocol.sim import InfoReply

FREE = 0
OCCUPIED = 1
UNKNOWN = 2

RESOLUTION_M = 0.1
"""Cell size of every workspace grid, metres."""

ROBOT_RADIUS_M = 0.18
"""Radius of the robot's disk, metres (docs/design.md §1)."""


@dataclass
class Workspace:
    """A navigation workspace: the grid, its colours, and its fixed goal.

    ``occupancy`` is uint8 (H, W) with FREE / OCCUPIED / UNKNOWN. Unknown counts as an
    obstacle for motion and is drawn black. ``region`` gives each cell a room id (int16,
    -1 where none): free cells take their room, wall cells the room they were painted from.
    ``floor_rgb[r]`` and ``ceiling_rgb[r]`` are the colours of room r; ``wall_rgb`` gives
    every occupied cell its own colour (uint8 (H, W, 3)), which is how paint, panels,
    doors and posters vary along a wall. Neither colour nor texture encodes the place-class
    grid or the goal.
    """

    name: str
    occupancy: np.ndarray
    region: np.ndarray
    floor_rgb: np.ndarray
    ceiling_rgb: np.ndarray
    wall_rgb: np.ndarray
    goal: tuple[float, float]
    """Goal point, world frame, metres."""
    start_distance: tuple[float, float] = (1.0, 8.0)
    """Range of geodesic distances (metres) from which episode starts are drawn."""
    origin: tuple[float, float] = (0.0, 0.0)
    """World coordinates (metres) of the outer corner of cell (0, 0)."""
    resolution: float = RESOLUTION_M
    kind: str = "builtin"
    """``builtin`` (procedural) or ``map`` (loaded from a ROS map)."""
    source: str = ""
    """Where it came from: generator name and seed, or the map file and crop."""
    meta: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupancy.shape  # type: ignore[return-value]

    @property
    def free(self) -> np.ndarray:
        """bool (H, W): True where the cell is free floor."""
        return self.occupancy == FREE

    def free_area_m2(self) -> float:
        """Free floor, m^2: the free cells times the cell area (what the teacher's budget scales with)."""
        return float(self.free.sum()) * self.resolution ** 2

    def free_bbox(self) -> tuple[float, float, float, float]:
        """Bounding box of free space, world frame: (x_min, y_min, x_max, y_max) in metres."""
        iy, ix = np.nonzero(self.free)
        ox, oy = self.origin
        r = self.resolution
        return (ox + ix.min() * r, oy + iy.min() * r, ox + (ix.max() + 1) * r, oy + (iy.max() + 1) * r)


def world_to_cell(ws: Workspace, x, y):
    """World metres -> integer (row, col) arrays (may fall outside the grid)."""
    ox, oy = ws.origin
    col = np.floor((np.asarray(x, dtype=np.float64) - ox) / ws.resolution).astype(np.int64)
    row = np.floor((np.asarray(y, dtype=np.float64) - oy) / ws.resolution).astype(np.int64)
    return row, col


def cell_to_world(ws: Workspace, row, col):
    """Integer (row, col) -> world metres (x, y) of the cell centres."""
    ox, oy = ws.origin
    x = ox + (np.asarray(col, dtype=np.float64) + 0.5) * ws.resolution
    y = oy + (np.asarray(row, dtype=np.float64) + 0.5) * ws.resolution
    return x, y


def occupancy_at(ws: Workspace, x, y) -> np.ndarray:
    """Occupancy value at world points; outside the grid reads UNKNOWN."""
    row, col = world_to_cell(ws, x, y)
    h, w = ws.shape
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    out = np.full(np.shape(row), UNKNOWN, dtype=np.uint8)
    out[inside] = ws.occupancy[row[inside], col[inside]]
    return out


def first_outside(ws: Workspace, poses, margin_m: float) -> tuple[int, str, str] | None:
    """The first of ``poses`` (N, 2 or 3: x m, y m[, psi deg], world frame) that lies more than
    ``margin_m`` outside the grid's extent (origin to origin + shape x resolution), as ``(index,
    "x" | "y", a sentence)``; None when every pose lies within. NaN counts as outside."""
    p = np.asarray(poses, dtype=np.float64).reshape(len(poses), -1)[:, :2]
    ox, oy = ws.origin
    h, w = ws.shape
    lo = np.array([ox - margin_m, oy - margin_m])
    hi = np.array([ox + w * ws.resolution + margin_m, oy + h * ws.resolution + margin_m])
    bad = ~((p >= lo) & (p <= hi))
    if not bad.any():
        return None
    i, j = (int(v) for v in np.argwhere(bad)[0])
    axis = "xy"[j]
    return i, axis, (f"pose {i} has {axis} = {p[i, j]:g} m, outside {ws.name!r} ({axis} from {lo[j]:g} to {hi[j]:g} m: "
                     f"its grid and a margin of {margin_m:g} m)")


def geometry_only(name: str, occupancy: np.ndarray, goal: tuple[float, float], origin: tuple[float, float],
                  resolution: float = RESOLUTION_M, start_distance: tuple[float, float] = (1.0, 8.0),
                  kind: str = "builtin", source: str = "") -> Workspace:
    """A Workspace without colours, for clients that learn a grid over the mesh (oracle, trainers):
    enough for motion, geodesics and place classes, not for rendering."""
    occ = np.asarray(occupancy, dtype=np.uint8)
    blank = np.zeros((1, 3), dtype=np.uint8)
    return Workspace(name=name, occupancy=occ, region=np.zeros(occ.shape, dtype=np.int16), floor_rgb=blank,
                     ceiling_rgb=blank, wall_rgb=np.zeros(occ.shape + (3,), dtype=np.uint8), goal=tuple(goal),
                     start_distance=tuple(start_distance), origin=tuple(origin), resolution=resolution, kind=kind,
                     source=source)


def from_info(info: "InfoReply") -> Workspace:
    """The geometry-only Workspace of a simulator's ``sim/{ws}/info`` reply (grid included):
    what a client of the mesh (oracle, trainers, transfer module) needs for motion, geodesics
    and place classes, without the colours."""
    if info.grid is None:
        raise ValueError(f"the info of {info.workspace!r} carries no grid: ask with include_grid=True")
    return geometry_only(info.workspace, np.array(info.grid.to_numpy()), info.goal, info.origin, info.resolution_m,
                         info.start_distance_m, info.kind, info.source)
