"""Trajectory pictures in the style of the paper's Fig. 2: the workspace map, the start as a red
dot, the path in blue, the goal area as a green circle. Pure: arrays in, a PNG file out.

Frames: world metres, x right, y up (the grid's row 0 is the lowest y, so the map is drawn with
``origin="lower"`` and an extent in metres: the axes read world coordinates). Panels are laid out
in rows and columns, so that planners started at the same pose stand side by side.
matplotlib's object API (``Figure`` + the Agg canvas, no ``pyplot``) keeps this safe to call from
a service's worker thread.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.core.atomic import write_atomic

FREE_RGB = (1.0, 1.0, 1.0)
OCCUPIED_RGB = (0.25, 0.25, 0.25)
UNKNOWN_RGB = (0.78, 0.78, 0.78)
START_COLOUR = "red"
PATH_COLOUR = "blue"
GOAL_COLOUR = "green"


@dataclass(frozen=True)
class MapView:
    """What a picture needs of a workspace (the fields of ``sim/{ws}/info``)."""

    grid: np.ndarray
    """uint8 (H, W): 0 free, 1 occupied, 2 unknown; row 0 at the lowest y, 0.1 m cells"""
    origin: tuple[float, float]
    """world (x, y) metres of the outer corner of cell (0, 0)"""
    resolution_m: float
    """metres per cell"""
    goal: tuple[float, float]
    """goal point, world frame, metres"""
    goal_radius_m: float = 0.25
    """success radius around the goal, metres"""
    name: str = ""
    """the workspace's name, for titles"""

    @classmethod
    def from_info(cls, info) -> "MapView":
        """From an ``InfoReply`` that carries its grid."""
        if info.grid is None:
            raise ValueError("the InfoReply carries no grid: ask with include_grid=True")
        return cls(grid=np.array(info.grid.to_numpy()), origin=tuple(info.origin), resolution_m=float(info.resolution_m),
                   goal=tuple(info.goal), goal_radius_m=float(info.goal_radius_m), name=info.workspace)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map, metres"""
        h, w = self.grid.shape
        x0, y0 = self.origin
        return (x0, x0 + w * self.resolution_m, y0, y0 + h * self.resolution_m)

    def rgb(self) -> np.ndarray:
        """float (H, W, 3) in [0, 1]: free white, occupied dark grey, unknown light grey"""
        out = np.empty(self.grid.shape + (3,), dtype=np.float32)
        out[...] = UNKNOWN_RGB
        out[self.grid == 0] = FREE_RGB
        out[self.grid == 1] = OCCUPIED_RGB
        return out


@dataclass(frozen=True)
class Panel:
    """One episode drawn on the map."""

    trajectory: np.ndarray
    """float (T, 2) or (T, 3): x m, y m (, psi deg), world frame, from the start"""
    title: str = ""


def draw_panels(path: str | Path, view: MapView, rows: Sequence[Sequence[Panel | None]], title: str = "",
                panel_inches: float = 3.2, dpi: int = 100) -> Path:
    """Write a PNG of ``rows`` x ``columns`` panels (``None`` leaves a cell empty), atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    rows = [list(r) for r in rows] or [[None]]
    n_rows, n_cols = len(rows), max(1, max(len(r) for r in rows))
    x0, x1, y0, y1 = view.extent
    aspect = (y1 - y0) / max(1e-9, x1 - x0)
    fig = Figure(figsize=(panel_inches * n_cols, panel_inches * aspect * n_rows + 0.45 * n_rows + (0.4 if title else 0.0)),
                 dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    image = view.rgb()
    for r in range(n_rows):
        for c in range(n_cols):
            ax = axes[r][c]
            panel = rows[r][c] if c < len(rows[r]) else None
            if panel is None:
                ax.set_axis_off()
                continue
            ax.imshow(image, origin="lower", extent=view.extent, interpolation="nearest")
            ax.add_patch(Circle(view.goal, view.goal_radius_m, facecolor=GOAL_COLOUR, edgecolor=GOAL_COLOUR, alpha=0.6,
                                linewidth=1.5, zorder=3))
            xy = np.asarray(panel.trajectory, dtype=np.float64).reshape(-1, np.shape(panel.trajectory)[-1])[:, :2]
            if len(xy):
                ax.plot(xy[:, 0], xy[:, 1], color=PATH_COLOUR, linewidth=1.4, marker="o", markersize=1.8, zorder=4)
                ax.plot(xy[0, 0], xy[0, 1], "o", color=START_COLOUR, markersize=6, zorder=5)
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
            if panel.title:
                ax.set_title(panel.title, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return write_atomic(path, lambda f: fig.savefig(f, format="png"))


def episode_title(label: str, record_or_steps, success: bool | None = None) -> str:
    """'teacher: success in 12 steps' / 'random: failed (50 steps)'."""
    steps = record_or_steps
    if isinstance(record_or_steps, dict):
        steps, success = record_or_steps["steps"], record_or_steps["success"]
    return f"{label}: success in {steps} steps" if success else f"{label}: failed ({steps} steps)"
