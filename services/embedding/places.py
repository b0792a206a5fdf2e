"""Place classes (docs/design.md §3; paper, section "Embedding Model") and a pose sampler.

Layout
------
The bounding box of the workspace's free space, ``bbox = (x_min, y_min, x_max, y_max)`` in
world metres, is cut into a grid of ``n_cols x n_rows`` equal cells with 10 cells along the
longer side and 5 along the shorter (a box wider than tall has 10 columns along x and 5 rows
along y; a taller one has 5 columns and 10 rows).

Cell numbering: ``c = row * n_cols + col``, where ``col`` counts along +x from ``x_min`` and
``row`` along +y from ``y_min`` -- **x varies fastest**, cell 0 is the corner at
(x_min, y_min), cell 49 the corner at (x_max, y_max). Points outside the box are clipped to
the nearest border cell.

Heading bins: ``h = round(psi / 30) mod 12`` with psi in degrees counter-clockwise from +x
(world frame), rounding halves up (``floor(psi/30 + 0.5)``), so bin h covers
``[30h - 15, 30h + 15)`` degrees.

FPV place class ``i = c * 12 + h`` (600 classes); LMD class = cell ``c = i // 12`` (50).

The LMD classifier alone cuts these cells finer where they are large (``train_lmd.lmd_grid``:
up to 2 x 2, e.g. 20 x 10, recorded in its artefact's ``place_grid``); the FPV classes, and with
them the teacher's 600 -> 50 folding, always use the 10 x 5 layout. With an even refinement
(20 x 10 of 10 x 5) each coarse cell is exactly 2 x 2 fine cells (:meth:`PlaceGrid.coarse_cell`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

N_HEADINGS = 12
HEADING_STEP_DEG = 30.0
LONG_SIDE_CELLS = 10
SHORT_SIDE_CELLS = 5

FitsFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``fits(x, y) -> bool array``: True where the robot's disk, centred at world (x, y) metres,
lies entirely in free space."""


@dataclass(frozen=True)
class PlaceGrid:
    """The 10 x 5 place-cell layout (or a finer one) over a free-space bounding box (module docstring)."""

    bbox: tuple[float, float, float, float]
    """(x_min, y_min, x_max, y_max), world frame, metres."""
    n_cols: int
    """cells along x."""
    n_rows: int
    """cells along y."""

    @classmethod
    def from_bbox(cls, bbox: tuple[float, float, float, float], long_side: int = LONG_SIDE_CELLS,
                  short_side: int = SHORT_SIDE_CELLS) -> "PlaceGrid":
        """``long_side`` (10) cells along the longer side of ``bbox``, ``short_side`` (5) along the
        shorter (ties: the long count along x)."""
        x0, y0, x1, y1 = (float(v) for v in bbox)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"bbox must have x_max > x_min and y_max > y_min, got {bbox}")
        long_side, short_side = int(long_side), int(short_side)
        if not 1 <= short_side <= long_side:
            raise ValueError(f"need 1 <= short_side <= long_side, got {long_side} x {short_side}")
        if (x1 - x0) >= (y1 - y0):
            return cls((x0, y0, x1, y1), long_side, short_side)
        return cls((x0, y0, x1, y1), short_side, long_side)

    @classmethod
    def from_workspace(cls, ws) -> "PlaceGrid":
        """Layout over ``ws.free_bbox()`` (a :class:`services.core.grid.Workspace`)."""
        return cls.from_bbox(ws.free_bbox())

    @classmethod
    def from_dict(cls, d: dict) -> "PlaceGrid":
        return cls(tuple(float(v) for v in d["bbox"]), int(d["n_cols"]), int(d["n_rows"]))  # type: ignore[arg-type]

    def to_dict(self) -> dict:
        return {"bbox": list(self.bbox), "n_cols": self.n_cols, "n_rows": self.n_rows,
                "numbering": "c = row*n_cols + col (x fastest); i = c*12 + round(psi/30) mod 12"}

    @property
    def n_cells(self) -> int:
        return self.n_cols * self.n_rows

    @property
    def n_fpv_classes(self) -> int:
        return self.n_cells * N_HEADINGS

    @property
    def cell_size(self) -> tuple[float, float]:
        """(width along x, height along y) of one cell, metres."""
        x0, y0, x1, y1 = self.bbox
        return ((x1 - x0) / self.n_cols, (y1 - y0) / self.n_rows)

    def col_row(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """World metres -> (col, row) int64 arrays, clipped into the grid."""
        x0, y0, _, _ = self.bbox
        w, h = self.cell_size
        col = np.floor((np.asarray(x, dtype=np.float64) - x0) / w).astype(np.int64)
        row = np.floor((np.asarray(y, dtype=np.float64) - y0) / h).astype(np.int64)
        return np.clip(col, 0, self.n_cols - 1), np.clip(row, 0, self.n_rows - 1)

    def cell_of(self, x, y) -> np.ndarray:
        """Cell index ``row * n_cols + col`` of world points (metres), int64, vectorised."""
        col, row = self.col_row(x, y)
        return row * self.n_cols + col

    def cell_bounds(self, c: int) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of cell ``c``, metres."""
        x0, y0, _, _ = self.bbox
        w, h = self.cell_size
        row, col = divmod(int(c), self.n_cols)
        return (x0 + col * w, y0 + row * h, x0 + (col + 1) * w, y0 + (row + 1) * h)

    def cell_centres(self) -> np.ndarray:
        """float64 (n_cells, 2): (x, y) centre of every cell, metres, in cell order."""
        x0, y0, _, _ = self.bbox
        w, h = self.cell_size
        c = np.arange(self.n_cells)
        row, col = np.divmod(c, self.n_cols)
        return np.stack([x0 + (col + 0.5) * w, y0 + (row + 0.5) * h], axis=1)

    @staticmethod
    def heading_bin(psi_deg) -> np.ndarray:
        """``round(psi/30) mod 12`` with halves rounded up; psi in degrees, any range."""
        return np.mod(np.floor(np.asarray(psi_deg, dtype=np.float64) / HEADING_STEP_DEG + 0.5), N_HEADINGS).astype(np.int64)

    def fpv_class(self, poses) -> np.ndarray:
        """FPV class ``cell * 12 + heading bin`` of poses (N, 3) = (x m, y m, psi deg)."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        return self.cell_of(p[:, 0], p[:, 1]) * N_HEADINGS + self.heading_bin(p[:, 2])

    def lmd_class(self, poses) -> np.ndarray:
        """LMD class (the cell) of poses (N, 3); heading is ignored."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        return self.cell_of(p[:, 0], p[:, 1])

    def coarse_cell(self, c, coarse: "PlaceGrid") -> np.ndarray:
        """The cell of ``coarse`` (a layout over the same bbox) that holds the centre of each of
        this grid's cells ``c`` (an exact containment when this grid refines ``coarse``)."""
        if tuple(coarse.bbox) != tuple(self.bbox):
            raise ValueError("the two grids must cover the same bbox")
        ctr = self.cell_centres()[np.asarray(c, dtype=np.int64)]
        return coarse.cell_of(ctr[..., 0], ctr[..., 1])

    @staticmethod
    def fpv_to_cell(i) -> np.ndarray:
        """FPV class -> cell, ``i // 12`` (the paper's j = i / 12)."""
        return np.asarray(i, dtype=np.int64) // N_HEADINGS


class PoseSample(NamedTuple):
    poses: np.ndarray
    """float64 (N, 3): x m, y m, psi deg (world frame), grouped by class."""
    labels: np.ndarray
    """int64 (N,): the class of each pose (FPV class or cell, per ``classes``)."""
    empty: list[int]
    """Classes with no position where the robot disk fits (left without poses)."""


def sample_poses_per_class(
    fits: FitsFn,
    grid: PlaceGrid,
    per_class: int,
    rng: np.random.Generator,
    *,
    classes: str = "fpv",
    probe_step_m: float = 0.05,
    max_rounds: int = 50,
) -> PoseSample:
    """Draw ``per_class`` poses for every class that has room for the robot.

    Positions are uniform over the part of the cell where ``fits(x, y)`` holds (rejection
    sampling of uniform points in the cell rectangle). ``classes="fpv"``: one class per
    (cell, heading bin), the heading uniform within the bin's +-15 degrees, 600 classes;
    ``classes="lmd"``: one class per cell, the heading uniform over [0, 360). A cell is empty
    when no point of a ``probe_step_m`` lattice over it fits; its classes are reported in
    ``empty`` and get no poses. All draws come from ``rng`` (same seed, same poses).
    """
    if classes not in ("fpv", "lmd"):
        raise ValueError(f"classes must be 'fpv' or 'lmd', got {classes!r}")
    if per_class < 1:
        raise ValueError(f"per_class must be >= 1, got {per_class}")
    heads = N_HEADINGS if classes == "fpv" else 1
    need = per_class * heads  # positions per cell
    x_all, y_all, cells_all = [], [], []
    empty_cells = []
    for c in range(grid.n_cells):
        bx0, by0, bx1, by1 = grid.cell_bounds(c)
        # probe lattice: is there any room, and how much (to size the rejection batches)?
        gx = np.arange(bx0 + probe_step_m / 2, bx1, probe_step_m)
        gy = np.arange(by0 + probe_step_m / 2, by1, probe_step_m)
        px, py = np.meshgrid(gx, gy)
        frac = float(np.mean(fits(px.ravel(), py.ravel()))) if px.size else 0.0
        if frac == 0.0:
            empty_cells.append(c)
            continue
        got_x, got_y, have = [], [], 0
        for _ in range(max_rounds):
            m = int(np.ceil((need - have) / frac * 1.3)) + 16
            cx = rng.uniform(bx0, bx1, m)
            cy = rng.uniform(by0, by1, m)
            ok = np.asarray(fits(cx, cy), dtype=bool)
            got_x.append(cx[ok])
            got_y.append(cy[ok])
            have += int(ok.sum())
            if have >= need:
                break
        if have < need:
            # The lattice saw room that uniform draws keep missing: a sliver. Treat as empty.
            log.warning("cell %d: only %d of %d fitting positions found; left empty", c, have, need)
            empty_cells.append(c)
            continue
        x_all.append(np.concatenate(got_x)[:need])
        y_all.append(np.concatenate(got_y)[:need])
        cells_all.append(np.full(need, c, dtype=np.int64))
    if not x_all:
        raise ValueError("no cell of the place grid has room for the robot")
    x = np.concatenate(x_all)
    y = np.concatenate(y_all)
    cell = np.concatenate(cells_all)
    if classes == "fpv":
        # positions of a cell are already uniform and i.i.d.: deal them out to the 12 bins
        h = np.tile(np.repeat(np.arange(N_HEADINGS), per_class), len(x_all))
        psi = np.mod(h * HEADING_STEP_DEG + rng.uniform(-15.0, 15.0, len(x)), 360.0)
        labels = cell * N_HEADINGS + h
        empty = [c * N_HEADINGS + k for c in empty_cells for k in range(N_HEADINGS)]
    else:
        psi = rng.uniform(0.0, 360.0, len(x))
        labels = cell
        empty = list(empty_cells)
    poses = np.stack([x, y, psi], axis=1)
    if empty:
        log.info("%d of %d %s classes have no room for the robot", len(empty),
                 grid.n_fpv_classes if classes == "fpv" else grid.n_cells, classes)
    return PoseSample(poses, labels.astype(np.int64), empty)


def fits_from_occupancy(free: np.ndarray, origin: tuple[float, float], resolution: float, radius: float) -> FitsFn:
    """A ``fits(x, y)`` test from a free-cell raster (bool (H, W), row = y index).

    The disk of ``radius`` metres at (x, y) fits when every grid cell it overlaps is free:
    the distance from the point to the nearest non-free cell *square* exceeds ``radius``.
    Exact for points; used when ``services.core.motion`` is not at hand (tests).
    """
    free = np.asarray(free, dtype=bool)
    h, w = free.shape
    ox, oy = origin
    r_cells = int(np.ceil(radius / resolution)) + 1
    # offsets of the cells a disk centred inside cell (0, 0) may touch
    dy, dx = np.mgrid[-r_cells:r_cells + 1, -r_cells:r_cells + 1]
    dy, dx = dy.ravel(), dx.ravel()
    pad = np.zeros((h + 2 * r_cells, w + 2 * r_cells), dtype=bool)
    pad[r_cells:r_cells + h, r_cells:r_cells + w] = free

    def fits(x, y) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        fx = (x - ox) / resolution
        fy = (y - oy) / resolution
        col = np.floor(fx).astype(np.int64)
        row = np.floor(fy).astype(np.int64)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        out = np.zeros(x.shape, dtype=bool)
        if not inside.any():
            return out.reshape(shape)
        fx, fy, col, row = fx[inside], fy[inside], col[inside], row[inside]
        cc = col[:, None] + dx[None, :]
        rr = row[:, None] + dy[None, :]
        # distance from the point to each neighbouring cell square, in cells
        ddx = np.maximum(np.maximum(cc - fx[:, None], fx[:, None] - (cc + 1)), 0.0)
        ddy = np.maximum(np.maximum(rr - fy[:, None], fy[:, None] - (rr + 1)), 0.0)
        touches = ddx * ddx + ddy * ddy < (radius / resolution) ** 2
        blocked = touches & ~pad[rr + r_cells, cc + r_cells]
        out[inside] = ~blocked.any(axis=1)
        return out.reshape(shape)

    return fits
