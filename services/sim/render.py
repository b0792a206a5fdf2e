"""First-person-view (FPV) images by ray casting the occupancy grid (docs/design.md §2).

Camera
------
- Pinhole camera at height h = ``CAMERA_HEIGHT_M`` = 0.9 m above the floor, looking along the
  robot's heading, horizontal and vertical field of view ``HFOV_DEG`` = 90 degrees (square images,
  square pixels), no roll or pitch. A robot's own camera (robot profiles, issue "step 12") passes
  ``camera_height_m`` (0 < h < WALL_HEIGHT_M: the camera is below the wall tops) and ``hfov_deg``
  (10..170) to ``render_fpv``; they replace h and 90 degrees everywhere below.
- Image of size S: row 0 is the top, column 0 the left; pixel (v, u) has its centre at
  (u + 0.5, v + 0.5); principal point (cx, cy) = (S/2, S/2); focal length f = (S/2) / tan(hfov / 2)
  (S/2 pixels at 90 degrees). The horizon is the row at cy whatever the height.
- Column u casts one ray at the pinhole angle atan((u + 0.5 - cx) / f) to the right of the
  heading (image right = robot's right). A wall at perpendicular depth D metres (distance along
  the heading, not along the ray: no fisheye) covers the rows whose centre lies in
  [cy - f (WALL_HEIGHT_M - h) / D, cy + f h / D).
- Rows below the wall see the floor: the floor point of row v is at perpendicular depth
  f h / (v + 0.5 - cy) along the column's ray; rows above see the ceiling at WALL_HEIGHT_M
  likewise. The horizon row of an odd size is always wall.

What is drawn
-------------
- Rays stop at the first OCCUPIED or UNKNOWN cell, or at the grid border (the grid is padded by
  one UNKNOWN cell). Occupied walls take ``ws.wall_rgb`` of the hit cell; unknown walls and the
  border are ``UNKNOWN_WALL_RGB`` (dark grey).
- Wall shading, per column: faces whose normal is along y are darker (``Y_FACE_SHADE``) than
  faces along x; a mild falloff 1 / (1 + ``FALLOFF_PER_M`` D); and a texture along the wall,
  1 + ``WALL_TEXTURE`` cos(2 pi s) with s the fractional position of the hit along the face,
  within the cell (seams every 0.1 m; colour variation between cells is the generator's
  ``wall_rgb``).
- Floor: ``ws.floor_rgb[ws.region]`` of the cell under the floor point, darkened by
  ``FLOOR_TILE_SHADE`` on alternate 0.5 m tiles (a world-aligned checkerboard, baked into a per-cell
  table); ceiling: ``ws.ceiling_rgb[ws.region]``, flat. Cells without a region use
  ``NO_REGION_RGB``.

Ray casting
-----------
Exact grid traversal (``cast_rays``), vectorised over every ray of every pose: each step leaves
the largest free square of cells centred on the current cell (its size from a chessboard
distance transform of the free space, computed once per workspace), so a step crosses open
space in one jump and degrades to an exact cell-by-cell DDA next to walls. No Python loop runs
per ray or per pixel; the loops are over traversal steps (about 25 on the built-in worlds) and
over chunks of ``CHUNK_PIXELS`` pixels. Measured (benchmarks/timings/bench_render.py, apartment, batch
64, one core of this machine): about 40 us per 64x64 image and 320-350 us per 224x224 image.

Per-workspace tables are cached by identity of the Workspace and of its arrays: treat the
arrays as read-only after the first render.
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass

import cv2
import numpy as np

from services.core.grid import FREE, OCCUPIED, Workspace
from services.sim.noise import FpvNoise, apply_fpv_noise, require_rng

CAMERA_HEIGHT_M = 0.9
"""Default height of the camera's optical centre above the floor, metres."""
WALL_HEIGHT_M = 2.5
"""Height of every wall, and of the ceiling, metres."""
HFOV_DEG = 90.0
"""Default horizontal (and, for square images, vertical) field of view, degrees."""
HFOV_RANGE_DEG = (10.0, 170.0)
"""Fields of view ``render_fpv`` accepts, degrees (a pinhole model stops making sense near 180)."""
UNKNOWN_WALL_RGB = (24, 24, 24)
"""Colour of UNKNOWN cells and of the grid border seen as walls."""
NO_REGION_RGB = (128, 128, 128)
"""Floor and ceiling colour of cells whose region is -1."""
Y_FACE_SHADE = 0.8
"""Brightness of wall faces whose normal is along y, relative to faces along x."""
FALLOFF_PER_M = 0.04
"""Wall brightness is divided by (1 + FALLOFF_PER_M * depth in metres)."""
WALL_TEXTURE = 0.06
"""Amplitude of the along-wall brightness texture (one period per cell)."""
FLOOR_TILE_CELLS = 5
"""Floor tile size, cells (0.5 m)."""
FLOOR_TILE_SHADE = 0.92
"""Brightness of alternate floor tiles."""
MIN_SIZE, MAX_SIZE = 16, 512
"""Image sizes the renderer accepts (the wire takes 16..224: docs/design.md §2)."""

CHUNK_PIXELS = 1 << 16
"""Pixels filled per chunk of poses (intermediates stay in cache; measured on this machine)."""

PAD = 1
"""Cells of UNKNOWN padding around the grid in the cached tables."""
_NUDGE = 1e-5
"""Ray parameter (cells) added after a box exit so that the new point lies inside the next cell."""
_MIN_D = 1e-6
"""Smallest magnitude of a ray direction component (keeps _NUDGE * d above rounding error)."""


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """uint8 (..., 3) RGB -> little-endian uint32 (...) with bytes (r, g, b, 0)."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    out = np.zeros(rgb.shape[:-1] + (4,), dtype=np.uint8)
    out[..., :3] = rgb
    return out.view("<u4")[..., 0]


@dataclass(frozen=True)
class Tables:
    """Per-workspace lookup tables for ray casting and colour, on the padded grid.

    Positions in the padded grid's cell units: X = (x - ox) / res + PAD, Y = (y - oy) / res + PAD;
    cell (row, col) = (floor(Y), floor(X)); flat index = row * wp + col.
    """

    hp: int
    wp: int
    origin: tuple[float, float]
    res: float
    clear: np.ndarray
    """float64 (hp*wp): half-size k of the largest free square of cells centred here; -1 if blocked."""
    blocked: np.ndarray
    """bool (hp*wp): OCCUPIED, UNKNOWN or border."""
    wall: np.ndarray
    """uint32 packed (hp*wp): FPV wall colour (wall_rgb, or UNKNOWN_WALL_RGB)."""
    floor_ceiling: np.ndarray
    """uint32 packed (2*hp*wp): FPV floor colour (tiled) then ceiling colour, per cell."""
    map_rgb: np.ndarray
    """uint32 packed (hp*wp): local-map colour: floor_rgb[region] on free cells, wall_rgb on
    occupied cells, black on unknown cells and the border."""

    def to_cells(self, x, y):
        """World metres -> padded-grid cell units (float64)."""
        return ((np.asarray(x, np.float64) - self.origin[0]) / self.res + PAD,
                (np.asarray(y, np.float64) - self.origin[1]) / self.res + PAD)


_CACHE: dict[int, tuple[weakref.ref, tuple[int, ...], Tables]] = {}


def _region_colours(rgb: np.ndarray, region: np.ndarray) -> np.ndarray:
    """uint8 (..., 3): colour ``rgb[region]`` per cell, NO_REGION_RGB where region is -1 or unknown."""
    table = np.concatenate([np.asarray(rgb, np.uint8).reshape(-1, 3), np.uint8([NO_REGION_RGB])])
    idx = np.where((region >= 0) & (region < len(table) - 1), region, len(table) - 1)
    return table[idx]


def _build_tables(ws: Workspace) -> Tables:
    occ = np.asarray(ws.occupancy)
    h, w = occ.shape
    hp, wp = h + 2 * PAD, w + 2 * PAD
    occ_p = np.full((hp, wp), 2, dtype=np.uint8)  # UNKNOWN border
    occ_p[PAD:PAD + h, PAD:PAD + w] = occ
    free = occ_p == FREE
    # Chessboard distance to the nearest blocked cell: D = 1 next to a wall, so the free square of
    # half-size D - 1 around the cell touches no blocked cell (exact for the 3x3 DIST_C mask).
    dist = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_C, 3)
    clear = (np.rint(dist) - 1.0).astype(np.float64).ravel()

    region_p = np.full((hp, wp), -1, dtype=np.int64)
    region_p[PAD:PAD + h, PAD:PAD + w] = ws.region
    floor = _region_colours(ws.floor_rgb, region_p)
    ceiling = _region_colours(ws.ceiling_rgb, region_p)
    rows, cols = np.indices((hp, wp))
    tile = (((rows - PAD) // FLOOR_TILE_CELLS + (cols - PAD) // FLOOR_TILE_CELLS) % 2) == 1
    floor = np.where(tile[..., None], np.rint(floor * FLOOR_TILE_SHADE), floor).astype(np.uint8)

    wall_rgb = np.zeros((hp, wp, 3), dtype=np.uint8)
    wall_rgb[:] = UNKNOWN_WALL_RGB
    occupied = occ_p == OCCUPIED
    wall_rgb[PAD:PAD + h, PAD:PAD + w][occ == OCCUPIED] = np.asarray(ws.wall_rgb, np.uint8)[occ == OCCUPIED]

    map_rgb = np.zeros((hp, wp, 3), dtype=np.uint8)
    map_rgb[free] = _region_colours(ws.floor_rgb, region_p)[free]
    map_rgb[occupied] = wall_rgb[occupied]

    return Tables(
        hp=hp, wp=wp, origin=(float(ws.origin[0]), float(ws.origin[1])), res=float(ws.resolution),
        clear=clear, blocked=~free.ravel(), wall=pack_rgb(wall_rgb).ravel(),
        floor_ceiling=np.concatenate([pack_rgb(floor).ravel(), pack_rgb(ceiling).ravel()]),
        map_rgb=pack_rgb(map_rgb).ravel(),
    )


def tables(ws: Workspace) -> Tables:
    """The cached lookup tables of ``ws`` (built on first use, a few milliseconds)."""
    key = id(ws)
    ids = (id(ws.occupancy), id(ws.region), id(ws.wall_rgb), id(ws.floor_rgb), id(ws.ceiling_rgb),
           hash(ws.origin), hash(ws.resolution))
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is ws and hit[1] == ids:
        return hit[2]
    tab = _build_tables(ws)
    _CACHE[key] = (weakref.ref(ws, lambda _r, k=key: _CACHE.pop(k, None)), ids, tab)
    return tab


def cast_rays(tab: Tables, x0: np.ndarray, y0: np.ndarray, dx: np.ndarray, dy: np.ndarray,
              max_t: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact grid traversal of many rays at once, in padded-grid cell units.

    A ray is the point (x0 + t dx, y0 + t dy), t >= 0; (dx, dy) need not be unit length, and t is
    in the units that make it so (cells of depth for FPV rays, whose forward component is 1).
    Returns (t, cell, y_face) per ray: t where the ray enters its first blocked cell (0 when it
    starts inside one), that cell's flat index, and whether it entered through a face of constant
    y (normal along y). A ray still free at t > max_t stops there instead: its cell is then the
    free cell it had reached (not blocked), and its t is >= max_t.

    Each step leaves the free square [i - k, i + k + 1)^2 around the current cell i through its
    far side: boundary = i + sgn(d) k + (d > 0), so t_x = (i + (d > 0) - x0) / dx + k / |dx|.
    The new cell is the floor of the point a hair (``_NUDGE``) past the exit; direction
    components are kept at least ``_MIN_D`` in magnitude so that the hair is always resolvable.
    Rays that stop are recorded and left to run on until half of the rays are done, then
    compacted away (compaction costs more than a few wasted steps).
    """
    x0 = np.asarray(x0, np.float64).ravel()
    y0 = np.asarray(y0, np.float64).ravel()
    dx = np.asarray(dx, np.float64).ravel()
    dy = np.asarray(dy, np.float64).ravel()
    m = x0.size
    # |d| >= _MIN_D keeps 1/d finite and _NUDGE * d resolvable; the sign of zero picks the side.
    dx = np.copysign(np.maximum(np.abs(dx), _MIN_D), dx)
    dy = np.copysign(np.maximum(np.abs(dy), _MIN_D), dy)
    inv_x, inv_y = 1.0 / dx, 1.0 / dy
    ainv_x, ainv_y = np.abs(inv_x), np.abs(inv_y)
    cx = (dx > 0) - x0
    cy = (dy > 0) - y0
    x0n = x0 + _NUDGE * dx
    y0n = y0 + _NUDGE * dy
    ix = np.clip(np.floor(x0), 0, tab.wp - 1)
    iy = np.clip(np.floor(y0), 0, tab.hp - 1)
    t = np.zeros(m)
    yface = np.zeros(m, dtype=bool)
    done = np.zeros(m, dtype=bool)
    n_done = 0

    out_t = np.empty(m)
    out_cell = np.empty(m, dtype=np.intp)
    out_face = np.zeros(m, dtype=bool)
    idx = np.arange(m)
    wp = float(tab.wp)
    clear = tab.clear
    limited = max_t < math.inf
    for _ in range(2 * (tab.hp + tab.wp) + 8):
        flat = (iy * wp + ix).astype(np.intp)
        k = np.take(clear, flat, mode="clip")
        stop = k < 0
        if limited:
            stop |= t > max_t
        new = stop > done
        if new.any():
            jj = np.flatnonzero(new)
            j = idx[jj]
            out_t[j] = t[jj]
            out_cell[j] = flat[jj]
            out_face[j] = yface[jj]
            done[jj] = True
            n_done += jj.size
            if n_done == idx.size:
                break
            if 2 * n_done >= idx.size:
                keep = np.flatnonzero(~done)
                idx, cx, cy, inv_x, inv_y, ainv_x, ainv_y = (
                    idx[keep], cx[keep], cy[keep], inv_x[keep], inv_y[keep], ainv_x[keep], ainv_y[keep])
                x0n, y0n, dx, dy, ix, iy, k = x0n[keep], y0n[keep], dx[keep], dy[keep], ix[keep], iy[keep], k[keep]
                done = np.zeros(idx.size, dtype=bool)
                n_done = 0
        tx = (ix + cx) * inv_x + k * ainv_x
        ty = (iy + cy) * inv_y + k * ainv_y
        yface = ty < tx
        t = np.minimum(tx, ty)
        ix = np.floor(x0n + t * dx)
        iy = np.floor(y0n + t * dy)
    else:  # pragma: no cover - every step advances a cell and the border stops every ray
        raise RuntimeError("ray traversal did not terminate")
    return out_t, out_cell, out_face


@dataclass(frozen=True)
class _Camera:
    size: int
    f: float
    """Focal length, pixels."""
    col_tan: np.ndarray
    """float64 (S,): rightward offset of column u's ray per unit of depth, (u + 0.5 - cx) / f."""
    n_top: int
    """Rows whose centre is above the horizon (ceiling side): rows 0 .. n_top - 1."""
    n_bottom: int
    """Rows whose centre is below the horizon (floor side): the last n_bottom rows."""
    row_top: np.ndarray
    """float32 (n_top, 1): centres v + 0.5 of the ceiling-side rows."""
    row_bottom: np.ndarray
    """float32 (n_bottom, 1): centres of the floor-side rows."""
    fwd: np.ndarray
    """float32 (S, S): forward distance (cells) of the floor / ceiling point each pixel sees
    (0 on the horizon row of an odd size, which is always wall)."""
    right: np.ndarray
    """float32 (S, S): rightward distance (cells) of that point."""
    table_offset: np.ndarray
    """int32 (S, S): hp*wp on ceiling-side rows (the ceiling half of the table), 0 elsewhere."""


_CAMERAS: dict[tuple[int, float, int, float, float], _Camera] = {}


def _camera(size: int, res: float, n_cells: int, height: float = CAMERA_HEIGHT_M, hfov_deg: float = HFOV_DEG) -> _Camera:
    key = (size, res, n_cells, height, hfov_deg)
    cam = _CAMERAS.get(key)
    if cam is None:
        f = (size / 2.0) / math.tan(math.radians(hfov_deg / 2.0))
        c = size / 2.0
        vc = np.arange(size) + 0.5
        above, below = vc < c, vc > c
        with np.errstate(divide="ignore"):
            floor_d = f * height / (vc - c)
            ceil_d = f * (WALL_HEIGHT_M - height) / (c - vc)
        depth = np.where(below, floor_d, np.where(above, ceil_d, 0.0)) / res
        n_top, n_bottom = int(above.sum()), int(below.sum())
        col_tan = (vc - c) / f
        cam = _Camera(size=size, f=f, col_tan=col_tan, n_top=n_top, n_bottom=n_bottom,
                      row_top=vc[:n_top].astype(np.float32)[:, None],
                      row_bottom=vc[size - n_bottom:].astype(np.float32)[:, None],
                      fwd=np.repeat(depth[:, None], size, axis=1).astype(np.float32),
                      right=(depth[:, None] * col_tan[None, :]).astype(np.float32),
                      table_offset=np.repeat((above * n_cells)[:, None], size, axis=1).astype(np.int32))
        _CAMERAS[key] = cam
    return cam


def _check_poses(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 1:
        poses = poses[None]
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must be (N, 3) of (x m, y m, psi deg), got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses must be finite")
    return poses


def rgba_to_rgb(packed: np.ndarray) -> np.ndarray:
    """Packed uint32 (N, H, W) -> uint8 (N, H, W, 3) (cv2: ~40x faster than a numpy slice copy)."""
    n, h, w = packed.shape
    if n == 0:
        return np.zeros((0, h, w, 3), np.uint8)
    rgb = cv2.cvtColor(packed.view(np.uint8).reshape(n * h, w, 4), cv2.COLOR_RGBA2RGB)
    return rgb.reshape(n, h, w, 3)


def render_fpv(ws: Workspace, poses, size: int = 64, noise: FpvNoise | None = None,
               rng: np.random.Generator | None = None, camera_height_m: float = CAMERA_HEIGHT_M,
               hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """First-person-view RGB images, uint8 (N, size, size, 3), row 0 at the top.

    ``poses``: float (N, 3) of (x metres, y metres, psi degrees), world frame (grid.py).
    ``noise``: an ``FpvNoise`` (lighting gain and pixel noise drawn from ``rng``) or None (exact).
    ``camera_height_m``: optical centre above the floor, metres, in (0, WALL_HEIGHT_M).
    ``hfov_deg``: horizontal (= vertical) field of view, degrees, in ``HFOV_RANGE_DEG``.
    Camera model and shading: module docstring.
    """
    poses = _check_poses(poses)
    size = int(size)
    if not MIN_SIZE <= size <= MAX_SIZE:
        raise ValueError(f"size must be in {MIN_SIZE}..{MAX_SIZE}, got {size}")
    height, hfov_deg = float(camera_height_m), float(hfov_deg)
    if not 0.0 < height < WALL_HEIGHT_M:
        raise ValueError(f"camera_height_m must be above the floor and below the {WALL_HEIGHT_M} m wall tops, got {camera_height_m}")
    if not HFOV_RANGE_DEG[0] <= hfov_deg <= HFOV_RANGE_DEG[1]:
        raise ValueError(f"hfov_deg must be in {HFOV_RANGE_DEG[0]:g}..{HFOV_RANGE_DEG[1]:g} degrees, got {hfov_deg}")
    if noise is not None:
        rng = require_rng(noise, rng)
    tab = tables(ws)
    n = poses.shape[0]
    cam = _camera(size, tab.res, tab.hp * tab.wp, height, hfov_deg)
    if n == 0:
        return np.zeros((0, size, size, 3), np.uint8)

    x0, y0 = tab.to_cells(poses[:, 0], poses[:, 1])
    psi = np.radians(poses[:, 2])
    c, s = np.cos(psi), np.sin(psi)
    # Ray of column u per unit of depth: forward (c, s) + col_tan[u] * right, right = (s, -c).
    dxr = c[:, None] + s[:, None] * cam.col_tan[None, :]
    dyr = s[:, None] - c[:, None] * cam.col_tan[None, :]
    xr, yr = np.repeat(x0, size), np.repeat(y0, size)
    t, cell, yface = cast_rays(tab, xr, yr, dxr, dyr)

    # Wall colour per column, shaded by face, depth and the hit's position along the face.
    depth_m = t * tab.res
    along = np.where(yface, xr + t * dxr.ravel(), yr + t * dyr.ravel())
    shade = np.where(yface, Y_FACE_SHADE, 1.0) / (1.0 + FALLOFF_PER_M * depth_m)
    shade *= 1.0 + WALL_TEXTURE * np.cos(2.0 * math.pi * (along - np.floor(along)))
    base = tab.wall[cell][:, None].view(np.uint8)[:, :3].astype(np.float32)
    wall_rgb = np.minimum(base * shade.astype(np.float32)[:, None] + 0.5, 255.0).astype(np.uint8)
    wall_col = pack_rgb(wall_rgb).reshape(n, 1, size)

    # Wall rows of each column: [cy - f (H - h) / D, cy + f h / D), always spanning the horizon.
    with np.errstate(divide="ignore"):
        inv_d = np.where(depth_m > 0, 1.0 / depth_m, np.inf)
    half = size / 2.0
    top = (half - cam.f * (WALL_HEIGHT_M - height) * inv_d).astype(np.float32).reshape(n, 1, size)
    bottom = (half + cam.f * height * inv_d).astype(np.float32).reshape(n, 1, size)

    img = np.empty((n, size, size), dtype="<u4")
    col = lambda a: a.astype(np.float32).reshape(n, 1, 1)  # noqa: E731 - per-pose scalars
    x32, y32, c32, s32 = col(x0), col(y0), col(c), col(s)
    step = max(1, CHUNK_PIXELS // (size * size))
    for a in range(0, n, step):
        b = min(n, a + step)
        _fill_chunk(tab, cam, x32[a:b], y32[a:b], c32[a:b], s32[a:b], top[a:b], bottom[a:b],
                    wall_col[a:b], img[a:b])
    out = rgba_to_rgb(img)
    if noise is not None:
        out = apply_fpv_noise(out, noise, rng)
    return out


_SCRATCH = threading.local()


def scratch(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A per-thread reusable buffer (contents undefined) of at least ``shape``, viewed to it.

    Rendering reuses its intermediates: fresh megabyte arrays cost page faults that, measured
    here, took half of the FPV render time.
    """
    size = int(np.prod(shape))
    key = (name, np.dtype(dtype).str)
    buf = getattr(_SCRATCH, "bufs", None)
    if buf is None:
        buf = _SCRATCH.bufs = {}
    arr = buf.get(key)
    if arr is None or arr.size < size:
        arr = buf[key] = np.empty(size, dtype=dtype)
    return arr[:size].reshape(shape)


def _fill_chunk(tab: Tables, cam: _Camera, x0, y0, cos, sin, top, bottom, wall_col, img) -> None:
    """Fill packed images ``img`` (k, S, S) of k poses: floor / ceiling lookup, then walls.

    The floor (ceiling) point of pixel (v, u) is (x0, y0) + fwd (cos, sin) + right (sin, -cos),
    in cells; every operand is a contiguous (S, S) plane times a per-pose scalar, which numpy
    runs several times faster than the equivalent outer-product broadcast.
    """
    k, size = img.shape[0], cam.size
    shape = (k, size, size)
    px = scratch("px", shape, np.float32)
    py = scratch("py", shape, np.float32)
    tmp = scratch("tmp", shape, np.float32)
    flat = scratch("flat", shape, np.int32)
    ix = scratch("ix", shape, np.int32)
    np.multiply(cam.fwd, cos, out=px)
    np.multiply(cam.right, sin, out=tmp)
    px += tmp
    px += x0
    np.multiply(cam.fwd, sin, out=py)
    np.multiply(cam.right, cos, out=tmp)
    py -= tmp
    py += y0
    np.copyto(flat, py, casting="unsafe")  # truncation = floor inside the grid; hidden pixels
    np.copyto(ix, px, casting="unsafe")    # may point anywhere and are clipped
    flat *= tab.wp
    flat += ix
    flat += cam.table_offset
    np.take(tab.floor_ceiling, flat, out=img, mode="clip")

    is_wall = scratch("is_wall", shape, np.uint8)
    is_wall[:, cam.n_top:size - cam.n_bottom] = 1
    np.greater_equal(cam.row_top[None], top, out=is_wall[:, :cam.n_top].view(bool))
    np.less(cam.row_bottom[None], bottom, out=is_wall[:, size - cam.n_bottom:].view(bool))
    walls = scratch("walls", shape, "<u4")
    np.copyto(walls, wall_col)
    cv2.copyTo(walls.view(np.uint8).reshape(k * size, size, 4), is_wall.reshape(k * size, size),
               img.view(np.uint8).reshape(k * size, size, 4))
