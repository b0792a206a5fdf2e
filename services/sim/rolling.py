"""A robot's rolling local map: what its sensor saw during the episode, drawn around its pose
(docs/design.md §13).

A robot whose sensor sees only part of the circle around it (``lidar_270``) still knows what it
saw a step ago, as a ROS local costmap keeps its marks. Per episode a ``memory`` holds the grid
cells its sensor has shown: every pixel known in the sensor's own map (``render_local_map`` with
the robot's ``LocalMapSensor``) marks the cell under its centre. ``draw`` renders the local map of
a pose as a 360-degree sensor of the same range would show it, keeping only the pixels whose cell
is in the memory: the robot draws what it has seen where it has a line of sight to it (the walls
it mapped tell it), in the frame of ``services/sim/localmap.py``. Exact (no SLAM error); the memory lives
with its episode and goes with it. Memories are bool arrays over the padded grid of
``render.tables`` (``hp * wp`` cells, e.g. 32 KB for the house).
"""

from __future__ import annotations

import numpy as np

from services.core.grid import Workspace
from services.sim.localmap import pixel_to_robot
from services.sim.render import tables


def new_memory(ws: Workspace) -> np.ndarray:
    """An empty memory: bool (hp * wp,), nothing seen."""
    tab = tables(ws)
    return np.zeros(tab.hp * tab.wp, dtype=bool)


def _pixel_cells(ws: Workspace, poses: np.ndarray, side: int, pitch: float) -> np.ndarray:
    """int64 (N, side*side): the padded-grid cell under each pixel centre of the maps at ``poses``
    (clipped into the grid: a pixel outside it reads a border cell, never seen)."""
    tab = tables(ws)
    r, c = np.indices((side, side))
    fwd, left = pixel_to_robot(side, r.ravel(), c.ravel(), pitch)
    psi = np.deg2rad(poses[:, 2])[:, None]
    x = poses[:, 0, None] + fwd * np.cos(psi) - left * np.sin(psi)
    y = poses[:, 1, None] + fwd * np.sin(psi) + left * np.cos(psi)
    cx, cy = tab.to_cells(x, y)
    col = np.clip(np.floor(cx).astype(np.int64), 0, tab.wp - 1)
    row = np.clip(np.floor(cy).astype(np.int64), 0, tab.hp - 1)
    return row * tab.wp + col


def mark(ws: Workspace, memories: list[np.ndarray], poses: np.ndarray, maps: np.ndarray, pitch: float) -> None:
    """Add to each memory the cells that its pose's sensor map (uint8 (N, S, S, 3)) shows as known."""
    cells = _pixel_cells(ws, poses, maps.shape[1], pitch)
    known = maps.reshape(len(maps), -1, 3).any(axis=2)
    for memory, cell, k in zip(memories, cells, known):
        memory[cell[k]] = True


def draw(ws: Workspace, memories: list[np.ndarray], poses: np.ndarray, in_sight: np.ndarray, pitch: float) -> np.ndarray:
    """uint8 (N, S, S, 3): the local maps of ``poses`` drawn from their memories, where ``in_sight``
    (the maps a 360-degree sensor of the same range would show now, uint8 (N, S, S, 3)) is known: a
    remembered cell is drawn where the robot has a line of sight to it, as the walls it has mapped
    would tell it, so that a room seen earlier through a door does not show through the wall."""
    n, side = in_sight.shape[:2]
    cells = _pixel_cells(ws, poses, side, pitch)
    seen = np.stack([m[cell] for m, cell in zip(memories, cells)]).reshape(n, side, side)
    return np.where(seen[..., None], in_sight, 0).astype(np.uint8)
