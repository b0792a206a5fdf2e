"""ROS ``map_server`` maps -> :class:`~services.core.grid.Workspace` (pure: numpy, cv2, yaml).

Reading a map (``map.yaml`` + PGM/PNG image), spec sheet
---------------------------------------------------------
- Fields: ``image`` (path relative to the yaml), ``resolution`` (metres per pixel), ``origin``
  ``[x, y, yaw]`` (metres, radians), ``negate`` (0/1), ``occupied_thresh``, ``free_thresh``,
  ``mode`` (``trinary`` by default, ``scale``; ``raw`` is rejected with :class:`MapError`).
- Grey value: multi-channel images are averaged over their colour channels (alpha excluded),
  16-bit images are scaled to 0..255, as ROS ``map_server`` does.
- Trinary rule (ROS 1 ``map_server`` and Nav2 ``map_io``): ``p = (255 - v) / 255`` if
  ``negate == 0`` else ``p = v / 255``; OCCUPIED if ``p > occupied_thresh``, FREE if
  ``p < free_thresh``, else UNKNOWN. Strict comparisons, as both ROS implementations use; for the
  four shipped images (0 / 205 / 254 / 255 and willow's greys) ``>=``/``<=`` give the same cells
  (each ``SOURCE.md`` records that check).
- ``scale`` mode uses the same two thresholds; our grid is trinary, so the in-between
  probabilities that ROS would keep become UNKNOWN (an obstacle either way), and a pixel with
  alpha < 255 is UNKNOWN, as in ROS.
- Image row 0 is the TOP of the map (highest y) in ROS images; the grid is flipped so that row 0
  is the lowest y (see ``services.core.grid``). ``origin[:2]`` is the world position of the outer
  (lower-left) corner of the lower-left pixel, which becomes the grid origin.
- ``origin`` yaw is IGNORED (recorded in ``Workspace.meta['origin_yaw_rad']`` and logged when
  non-zero): the grid is axis-aligned in its own map frame, which we take as the world frame.
  None of the shipped maps has a yaw.

Resampling to 0.1 m
-------------------
Each 0.1 m cell takes the pixels whose CENTRES lie inside it (so non-integer factors such as
0.03 -> 0.1 are well defined) and keeps the worst of them: OCCUPIED wins over UNKNOWN wins over
FREE. Why: thin walls (one 0.05 m pixel) must survive as walls, and dashed walls (willow) close
up rather than open. Maps coarser than 0.1 m take the pixel that holds each cell's centre.

Cleaning and rooms
------------------
Unknown counts as an obstacle. After the optional crop (a box in world metres; cells whose
centres lie inside it are kept) the border ring of the grid is made non-free so that nothing
walks or looks off the grid. Only the free space that a robot disk of radius 0.18 m can reach
from the largest disk-connected region is kept (:func:`keep_reachable`); the rest becomes
UNKNOWN (laser streaks, specks, sealed rooms); unknown cells touching the kept free space
become OCCUPIED (:func:`seal_boundary`: the surface a robot would see as a wall). Free space is
then cut into rooms (:func:`segment_rooms`) and painted by :mod:`services.sim.paint`.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import cv2
import numpy as np
import yaml

from services.core.grid import (
    FREE,
    OCCUPIED,
    RESOLUTION_M,
    ROBOT_RADIUS_M,
    UNKNOWN,
    Workspace,
)
from services.sim import paint

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


class MapError(ValueError):
    """A map yaml or image that cannot be read as specified (one sentence, naming the file)."""


MAX_IMAGE_PIXELS = 64_000_000
"""pixels of a map image at most (8000 x 8000; the shipped maps have at most 1.7 million), read
from the image's header before it is decoded: a 764 KiB PNG may claim 16384 x 16384"""
MAX_GRID_CELLS = 4_000_000
"""0.1 m cells of a map's grid at most (200 m x 200 m of floor), checked before resampling"""
MAX_RESOLUTION_M = 0.25
"""metres per pixel at most: coarser, a 0.9 m doorway is under four pixels, too few to tell a
door from a wall for the 0.36 m robot"""
MIN_RESOLUTION_M = 0.001
"""metres per pixel at least (a millimetre; SLAM maps are 0.01-0.1)"""


def shown(path: str | os.PathLike) -> str:
    """A path as messages print it: relative to the working folder when inside it (never the
    absolute path of a server's files in a message that may travel), else as given."""
    path = os.fspath(path)
    try:
        rel = os.path.relpath(os.path.abspath(path))
    except ValueError:
        return path
    return rel if not rel.startswith(os.pardir) else path


def _yaml_file(path: str | os.PathLike, what: str):
    """The parsed YAML of ``path``, or MapError naming the file and the problem."""
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.safe_load(f)
    except FileNotFoundError:
        raise MapError(f"{what} {shown(path)} does not exist") from None
    except IsADirectoryError:
        raise MapError(f"{what} {shown(path)} is a folder, not a file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{what} {shown(path)} cannot be read ({exc.__class__.__name__}: {exc})") from None
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise MapError(f"{what} {shown(path)} is not valid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None


def _number(doc: dict, key: str, path, default=None, lo: float | None = None, hi: float | None = None) -> float:
    """``doc[key]`` as a finite float within [lo, hi], else MapError naming the field."""
    value = doc.get(key, default)
    if isinstance(value, str):  # PyYAML reads 1e6 (no dot) as a string; yaml-cpp, as ROS, as a number
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f"{shown(path)}: {key} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise MapError(f"{shown(path)}: {key} must be finite, got {value}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise MapError(f"{shown(path)}: {key} {value:g} is outside {lo:g}..{hi:g}")
    return value


@dataclass(frozen=True)
class MapSpec:
    """The fields of a ROS ``map.yaml`` (units as in ROS: metres, radians)."""

    image: str
    """Absolute path of the image file."""
    resolution: float
    """Metres per pixel."""
    origin: tuple[float, float, float]
    """World (x, y) metres of the lower-left pixel's outer corner, and yaw (radians, ignored)."""
    negate: int = 0
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


def read_map_yaml(path: str | os.PathLike) -> MapSpec:
    """Parse a ROS ``map.yaml``; the image path is resolved relative to the yaml's folder."""
    path = os.fspath(path)
    doc = _yaml_file(path, "map file")
    if not isinstance(doc, dict):
        raise MapError(f"map file {shown(path)} is not a YAML mapping of image, resolution, origin, ...")
    missing = [k for k in ("image", "resolution", "origin") if k not in doc]
    if missing:
        raise MapError(f"map file {shown(path)} lacks {', '.join(missing)}")
    raw = doc["origin"]
    if not isinstance(raw, list) or len(raw) not in (2, 3):
        raise MapError(f"{shown(path)}: origin must be [x, y, yaw] (metres, metres, radians), got {raw!r}")
    origin = [_number({"origin": v}, "origin", path) for v in raw] + [0.0] * (3 - len(raw))
    mode = str(doc.get("mode", "trinary")).lower()
    if mode == "raw":
        raise MapError(f"{shown(path)}: mode 'raw' is not supported (grid values are not occupancy classes); use trinary or scale")
    if mode not in ("trinary", "scale"):
        raise MapError(f"{shown(path)}: unknown mode {mode!r} (trinary, scale)")
    if not isinstance(doc["image"], str) or not doc["image"]:
        raise MapError(f"{shown(path)}: image must be the image file's name, got {doc['image']!r}")
    negate = doc.get("negate", 0)
    if isinstance(negate, (bool, float)) or negate not in (0, 1):  # as ROS reads it: an int, not true/false
        raise MapError(f"{shown(path)}: negate must be 0 or 1, got {negate!r}")
    spec = MapSpec(
        image=os.path.join(os.path.dirname(os.path.abspath(path)), doc["image"]),
        resolution=_number(doc, "resolution", path, lo=MIN_RESOLUTION_M, hi=MAX_RESOLUTION_M),
        origin=(origin[0], origin[1], origin[2]),
        negate=int(negate),
        occupied_thresh=_number(doc, "occupied_thresh", path, 0.65, 0.0, 1.0),
        free_thresh=_number(doc, "free_thresh", path, 0.196, 0.0, 1.0),
        mode=mode,
    )
    if not spec.free_thresh < spec.occupied_thresh:
        raise MapError(f"{shown(path)}: free_thresh {spec.free_thresh:g} must be below occupied_thresh {spec.occupied_thresh:g}")
    return spec


def image_size(path: str) -> tuple[int, int]:
    """(width, height) pixels of an image, from its header alone (nothing is decoded)."""
    from PIL import Image, UnidentifiedImageError

    if not os.path.isfile(path):
        raise MapError(f"map image {shown(path)} does not exist")
    try:
        with Image.open(path) as im:  # lazy: reads the header only
            return im.size
    except Image.DecompressionBombError:
        pass  # Pillow's own limit: read the size without it, to say it in our words
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise MapError(f"map image {shown(path)} is not an image file that can be read ({exc.__class__.__name__})") from None
    limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
    try:
        with Image.open(path) as im:
            return im.size
    finally:
        Image.MAX_IMAGE_PIXELS = limit


def check_map_size(spec: MapSpec, width: int, height: int) -> None:
    """Refuse, before any decoding, an image over ``MAX_IMAGE_PIXELS`` or one whose grid at 0.1 m
    would be over ``MAX_GRID_CELLS`` cells."""
    name = shown(spec.image)
    if width * height > MAX_IMAGE_PIXELS:
        raise MapError(f"map image {name} claims {width} x {height} pixels, more than the {MAX_IMAGE_PIXELS:,} a map may have")
    rows, cols = height * spec.resolution / RESOLUTION_M, width * spec.resolution / RESOLUTION_M
    if rows * cols > MAX_GRID_CELLS:
        raise MapError(f"map image {name} at {spec.resolution:g} m per pixel covers {width * spec.resolution:g} m x "
                       f"{height * spec.resolution:g} m, more than the {MAX_GRID_CELLS:,} cells of 0.1 m a grid may have")


def read_image(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Grey values (float64, 0..255, image row 0 = top) and alpha (0..255) or None. Check the size
    first (``image_size``, ``check_map_size``): this decodes whatever the header claims."""
    from cv2.utils import logging as cv_log

    level = cv_log.getLogLevel()
    cv_log.setLogLevel(cv_log.LOG_LEVEL_SILENT)  # a corrupt file is said in one sentence below, not in OpenCV's log too
    try:
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    finally:
        cv_log.setLogLevel(level)
    if img is None or img.size == 0:
        raise MapError(f"map image {shown(path)} is corrupt or truncated: it does not decode")
    img = img.astype(np.float64)
    if img.max(initial=0) > 255:  # 16-bit image: scale to 8-bit as map_server (SDL) does
        img = img / 257.0
    alpha = None
    if img.ndim == 3:
        if img.shape[2] in (2, 4):
            alpha = img[..., -1]
            img = img[..., :-1]
        img = img.mean(axis=2)
    return img, alpha


def classify(grey: np.ndarray, spec: MapSpec, alpha: np.ndarray | None = None) -> np.ndarray:
    """Trinary occupancy (uint8, same orientation as ``grey``) by the map_server rule above."""
    p = grey / 255.0 if spec.negate else (255.0 - grey) / 255.0
    occ = np.full(grey.shape, UNKNOWN, dtype=np.uint8)
    occ[p < spec.free_thresh] = FREE
    occ[p > spec.occupied_thresh] = OCCUPIED
    if spec.mode == "scale" and alpha is not None:
        occ[alpha < 255] = UNKNOWN
    return occ


# Priority for resampling: the worst class inside a new cell wins.
_PRIORITY = np.array([0, 2, 1], dtype=np.uint8)  # FREE->0, OCCUPIED->2, UNKNOWN->1
_FROM_PRIORITY = np.array([FREE, UNKNOWN, OCCUPIED], dtype=np.uint8)


def _cell_index(n_px: int, res_in: float, res_out: float) -> np.ndarray:
    """New-cell index of each pixel, by pixel centre (robust to float error at exact edges)."""
    centres = (np.arange(n_px) + 0.5) * res_in
    return np.floor(centres / res_out + 1e-9).astype(np.int64)


def resample(occ: np.ndarray, res_in: float, res_out: float = RESOLUTION_M) -> np.ndarray:
    """Resample a grid (row 0 = lowest y) from ``res_in`` to ``res_out`` metres per cell.

    Finer input: OCCUPIED > UNKNOWN > FREE over the pixels whose centres fall in each new cell.
    Coarser input: each new cell takes the pixel containing its centre. The new grid shares the
    input's outer corner (origin).
    """
    if math.isclose(res_in, res_out, rel_tol=1e-9):
        return occ.copy()
    h, w = occ.shape
    if res_in < res_out:
        pri = _PRIORITY[occ]
        for axis, n in ((0, h), (1, w)):
            idx = _cell_index(n, res_in, res_out)
            starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
            pri = np.maximum.reduceat(pri, starts, axis=axis)
        return _FROM_PRIORITY[pri]
    nh = int(math.floor(h * res_in / res_out + 1e-9))
    nw = int(math.floor(w * res_in / res_out + 1e-9))
    rows = np.minimum(((np.arange(nh) + 0.5) * res_out / res_in).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(nw) + 0.5) * res_out / res_in).astype(np.int64), w - 1)
    return occ[np.ix_(rows, cols)]


def crop(occ: np.ndarray, origin: tuple[float, float], box, res: float = RESOLUTION_M):
    """Keep the cells whose centres lie in ``box`` = (x_min, y_min, x_max, y_max), metres.

    Edges are inclusive (a centre exactly on the box's edge is kept).

    Returns ``(occupancy, origin)`` with the new grid's origin (outer corner of its cell (0, 0)).
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        raise MapError(f"crop {[x0, y0, x1, y1]} must be [x_min, y_min, x_max, y_max] with x_max > x_min and y_max > y_min")
    ox, oy = origin
    h, w = occ.shape
    eps = 1e-6  # a centre on the box's edge is inside, whatever the float rounding
    c0 = max(0, int(math.ceil((x0 - ox) / res - 0.5 - eps)))
    c1 = min(w, int(math.floor((x1 - ox) / res - 0.5 + eps)) + 1)
    r0 = max(0, int(math.ceil((y0 - oy) / res - 0.5 - eps)))
    r1 = min(h, int(math.floor((y1 - oy) / res - 0.5 + eps)) + 1)
    if c1 <= c0 or r1 <= r0:
        raise MapError(f"crop {[x0, y0, x1, y1]} does not overlap the map, which spans x {ox:.2f}..{ox + w * res:.2f} m "
                       f"and y {oy:.2f}..{oy + h * res:.2f} m")
    return occ[r0:r1, c0:c1].copy(), (ox + c0 * res, oy + r0 * res)


# ---------------------------------------------------------------------------------------------
# Geometry shared with the generator and the tests
# ---------------------------------------------------------------------------------------------


def clearance_m(occupancy: np.ndarray, res: float = RESOLUTION_M) -> np.ndarray:
    """Per cell, metres from the cell centre to the nearest non-free cell's edge (0 if not free).

    Computed as (centre-to-centre Euclidean distance - half a cell); outside the grid counts as
    obstacle. Exact when the nearest obstacle lies along an axis, up to 0.02 m optimistic on
    diagonals; for the 0.18 m robot this gives exactly the cells where the disk fits (checked
    by hand for the offsets (2,1), (2,2), (3,0)).
    """
    free = np.pad((occupancy == FREE).astype(np.uint8), 1)
    d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return np.where(d > 0, (d - 0.5) * res, 0.0).astype(np.float32)


def point_clearance_m(ws: Workspace, x: float, y: float, reach_m: float = 2.0) -> float:
    """Exact distance (metres) from world point (x, y) to the nearest non-free cell or the grid edge.

    Returns 0 when the point itself is in a non-free cell; at most ``reach_m``.
    """
    res = ws.resolution
    ox, oy = ws.origin
    h, w = ws.shape
    col = int(math.floor((x - ox) / res))
    row = int(math.floor((y - oy) / res))
    if not (0 <= row < h and 0 <= col < w) or ws.occupancy[row, col] != FREE:
        return 0.0
    k = int(math.ceil(reach_m / res)) + 1
    rr, cc = np.mgrid[row - k : row + k + 1, col - k : col + k + 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    blocked = ~inside
    blocked[inside] = ws.occupancy[rr[inside], cc[inside]] != FREE
    # distance from the point to each blocked square [c*res, (c+1)*res) x [r*res, (r+1)*res)
    px, py = (x - ox) / res, (y - oy) / res
    dx = np.maximum(np.maximum(cc - px, px - (cc + 1)), 0.0)
    dy = np.maximum(np.maximum(rr - py, py - (rr + 1)), 0.0)
    d = np.hypot(dx, dy)[blocked]
    return float(min(d.min(initial=np.inf) * res, reach_m))


def disk_fit(occupancy: np.ndarray, radius_m: float = ROBOT_RADIUS_M, res: float = RESOLUTION_M) -> np.ndarray:
    """bool (H, W): cells whose centre can hold the robot's disk (clearance >= radius)."""
    return clearance_m(occupancy, res) >= radius_m - 1e-6


def disk_components(occupancy: np.ndarray, radius_m: float = ROBOT_RADIUS_M, res: float = RESOLUTION_M):
    """Connected components (4-connected) of the disk-fit cells: ``(count, labels int32)``.

    Labels are 1..count, 0 where the disk does not fit.
    """
    fit = disk_fit(occupancy, radius_m, res).astype(np.uint8)
    n, labels = cv2.connectedComponents(fit, connectivity=4)
    return n - 1, labels


def keep_reachable(
    occupancy: np.ndarray, radius_m: float = ROBOT_RADIUS_M, res: float = RESOLUTION_M, margin_m: float = 0.45
) -> np.ndarray:
    """Free space reachable by the robot disk; every other free cell becomes UNKNOWN.

    Kept: free cells within ``margin_m`` of a disk centre in the largest disk-connected
    component and 4-connected to it through such cells. ``margin_m`` (0.45 m) exceeds the disk
    radius so that room corners, which the disk's body never touches, stay floor, while laser
    streaks and sealed rooms across a wall are dropped. A kept pocket where the disk fits but
    which it cannot reach (behind a gap narrower than the disk, within the margin) is dropped
    too, repeatedly, until the disk-fit cells form one component: the result is a workspace
    whose free space is one connected component for the robot disk.
    """
    occ = occupancy.copy()
    k = int(math.ceil(margin_m / res))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    for _ in range(20):
        before = occ.copy()
        n, labels = disk_components(occ, radius_m, res)
        if n == 0:
            raise MapError("no free space where the robot disk fits")
        sizes = np.bincount(labels.ravel())[1:]
        main = labels == 1 + int(np.argmax(sizes))
        # unreachable pockets first, then everything too far from the reachable disk centres
        occ[(labels > 0) & ~main] = UNKNOWN
        near = (cv2.dilate(main.astype(np.uint8), disk) > 0) & (occ == FREE)
        _, comp = cv2.connectedComponents(near.astype(np.uint8), connectivity=4)
        keep_ids = np.unique(comp[main])
        keep = np.isin(comp, keep_ids[keep_ids > 0])
        occ[(occ == FREE) & ~keep] = UNKNOWN
        if np.array_equal(occ, before):  # a fixed point: one component, nothing stranded
            return occ
    raise MapError("free space did not settle into one component for the robot disk")


def seal_boundary(occupancy: np.ndarray) -> tuple[np.ndarray, int]:
    """Make UNKNOWN cells that touch free space (8-neighbours) OCCUPIED; returns (grid, count).

    Why: what bounds the free space of a SLAM map is an obstacle surface the robot would see
    (willow's grey wall pixels read unknown; laser streaks cut off by :func:`keep_reachable`
    leave unknown mouths), so it is drawn as a wall, with the wall colours, in views and local
    maps. Motion does not change: both classes are obstacles. Deeper unknown stays unknown.
    """
    occ = occupancy.copy()
    near_free = cv2.dilate((occ == FREE).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    seal = near_free & (occ == UNKNOWN)
    occ[seal] = OCCUPIED
    return occ, int(seal.sum())


# ---------------------------------------------------------------------------------------------
# Rooms
# ---------------------------------------------------------------------------------------------


def grow_labels(labels: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Grow non-negative labels into ``allowed`` cells, one 4-neighbour ring per pass.

    A watershed-like BFS on the grid: each unlabelled allowed cell takes the label of the first
    front to reach it (the larger label on exact ties, deterministic). Cells never reached stay -1.
    """
    lab = labels.astype(np.float32).copy()  # float32: cv2.dilate has no int32; exact below 2**24
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    while True:
        grown = cv2.dilate(lab, cross, borderType=cv2.BORDER_CONSTANT, borderValue=-1.0)
        new = allowed & (lab < 0) & (grown >= 0)
        if not new.any():
            break
        lab[new] = grown[new]
    return lab.astype(np.int32)


def _relabel(region: np.ndarray) -> np.ndarray:
    """Renumber labels 0..R-1 by first appearance in raster order (deterministic)."""
    flat = region.ravel()
    ids, first = np.unique(flat[flat >= 0], return_index=True)
    order = ids[np.argsort(np.flatnonzero(flat >= 0)[first])]
    lut = np.full(int(flat.max(initial=-1)) + 2, -1, dtype=np.int32)
    lut[order] = np.arange(len(order), dtype=np.int32)
    out = np.where(region >= 0, lut[np.maximum(region, 0)], -1)
    return out.astype(np.int16)


def _merge_small(region: np.ndarray, min_cells: int) -> np.ndarray:
    """Merge regions smaller than ``min_cells`` into the neighbour they share most border with."""
    region = region.astype(np.int32).copy()
    while True:
        ids, counts = np.unique(region[region >= 0], return_counts=True)
        small = ids[counts < min_cells]
        if len(small) == 0 or len(ids) <= 1:
            return region
        r = int(small[np.argmin(counts[counts < min_cells])])
        mask = (region == r).astype(np.uint8)
        ring = cv2.dilate(mask, np.ones((3, 3), np.uint8)).astype(bool) & (region >= 0) & (region != r)
        if not ring.any():  # isolated (cannot happen on one component); keep it
            region[region == r] = -2 - r  # park it out of the way
            continue
        nb, nc = np.unique(region[ring], return_counts=True)
        region[region == r] = int(nb[np.argmax(nc)])


def _split_large(region: np.ndarray, max_cells: int, max_len_cells: float, res: float) -> np.ndarray:
    """Cut regions larger than ``max_cells`` or longer than ``max_len_cells`` into pieces.

    Pieces: k seeds by farthest-point sampling then a few k-means steps on the cell centres,
    grown back over the region geodesically (so every piece is connected). Why: a long corridor
    or an open hall would otherwise be one region and give the local-map descriptor nothing to
    tell its ends apart.
    """
    out = region.astype(np.int32).copy()
    next_id = int(out.max(initial=-1)) + 1
    for r in np.unique(region[region >= 0]):
        cells = np.argwhere(region == r).astype(np.float64)
        (y0, x0), (y1, x1) = cells.min(axis=0), cells.max(axis=0)
        length = max(y1 - y0, x1 - x0) + 1
        k = max(math.ceil(len(cells) / max_cells), math.ceil(length / max_len_cells))
        if k <= 1:
            continue
        # farthest-point seeds, starting from the cell with the smallest raster index
        seeds = [cells[0]]
        d = np.linalg.norm(cells - seeds[0], axis=1)
        for _ in range(k - 1):
            seeds.append(cells[int(np.argmax(d))])
            d = np.minimum(d, np.linalg.norm(cells - seeds[-1], axis=1))
        centres = np.array(seeds)
        for _ in range(8):
            assign = np.argmin(((cells[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
            centres = np.array([cells[assign == j].mean(0) if (assign == j).any() else centres[j] for j in range(k)])
        # seed each piece with its cells nearest its centre, then grow inside the region
        mask = region == r
        lab = np.full(region.shape, -1, dtype=np.int32)
        for j in range(k):
            i = int(np.argmin(((cells - centres[j]) ** 2).sum(-1)))
            lab[int(cells[i, 0]), int(cells[i, 1])] = j
        lab = grow_labels(lab, mask)
        for j in range(k):
            out[mask & (lab == j)] = r if j == 0 else next_id + j - 1
        next_id += k - 1
    return out


def segment_rooms(
    occupancy: np.ndarray,
    res: float = RESOLUTION_M,
    core_clearance_m: float = 0.5,
    min_core_m2: float = 0.3,
    min_region_m2: float = 2.0,
    max_region_m2: float = 30.0,
    max_region_len_m: float = 7.0,
) -> np.ndarray:
    """Cut free space into rooms: int16 (H, W), room id per free cell, -1 elsewhere.

    1. Cores: free cells with clearance > ``core_clearance_m`` (0.5 m: more than half a 0.9 m
       door, less than half a corridor; 0.6 m merged cluttered offices of willow and intel into
       their corridors), 4-connected components of at least ``min_core_m2``. Doors and narrow
       passages are not cores, so they separate rooms.
    2. Grow the cores over the free space (:func:`grow_labels`); the fronts meet in doorways.
    3. Merge regions under ``min_region_m2`` into their neighbour; split regions over
       ``max_region_m2`` or longer than ``max_region_len_m`` (corridors, halls) into pieces.
    Ids are numbered in raster order from row 0 (lowest y).
    """
    free = occupancy == FREE
    clear = clearance_m(occupancy, res)
    cores = (clear > core_clearance_m).astype(np.uint8)
    n, lab = cv2.connectedComponents(cores, connectivity=4)
    lab = lab.astype(np.int32) - 1  # -1 = no core
    if n > 1:
        sizes = np.bincount(lab[lab >= 0], minlength=n - 1)
        small = sizes < min_core_m2 / res**2
        lab[(lab >= 0) & small[np.maximum(lab, 0)]] = -1
    lab = grow_labels(lab, free)
    # free pieces that no core reached (e.g. a map of narrow corridors only): their own rooms
    rest = free & (lab < 0)
    if rest.any():
        m, extra = cv2.connectedComponents(rest.astype(np.uint8), connectivity=4)
        base = int(lab.max(initial=-1)) + 1
        lab[rest] = base + extra[rest] - 1
    lab[~free] = -1
    lab = _merge_small(lab, int(round(min_region_m2 / res**2)))
    lab = _split_large(lab, int(round(max_region_m2 / res**2)), max_region_len_m / res, res)
    lab[lab < -1] = -1
    return _relabel(lab)


# ---------------------------------------------------------------------------------------------
# Loading a workspace from a map
# ---------------------------------------------------------------------------------------------


def load_occupancy(yaml_path: str | os.PathLike, crop_box=None) -> tuple[np.ndarray, tuple[float, float], MapSpec]:
    """Read, classify, flip, resample to 0.1 m and crop a ROS map.

    Returns ``(occupancy uint8 (H, W) with row 0 = lowest y, origin (x, y) metres, spec)``.
    No cleaning: see :func:`load_map` for the workspace.
    """
    spec = read_map_yaml(yaml_path)
    check_map_size(spec, *image_size(spec.image))
    grey, alpha = read_image(spec.image)
    occ = classify(grey, spec, alpha)
    occ = np.flipud(occ)  # ROS image row 0 is the top (highest y); ours is the lowest y
    occ = resample(occ, spec.resolution, RESOLUTION_M)
    origin = (spec.origin[0], spec.origin[1])
    if crop_box is not None:
        occ, origin = crop(occ, origin, crop_box)
    return np.ascontiguousarray(occ), origin, spec


def _display_path(path) -> str:
    """A shipped map's path from the repository root (the same on every machine), else its folder
    and file name only: ``source`` travels to remote clients (``sim/{ws}/info``), which have no
    business knowing where a server keeps its files."""
    path = os.path.abspath(path)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if path.startswith(root + os.sep):
        return os.path.relpath(path, root)
    return os.path.join(os.path.basename(os.path.dirname(path)), os.path.basename(path))


def load_map(
    yaml_path: str | os.PathLike,
    *,
    name: str | None = None,
    crop_box=None,
    goal: tuple[float, float] | None = None,
    start_distance: tuple[float, float] = (1.0, 15.0),
    seed: int = 0,
    rooms: dict | None = None,
) -> Workspace:
    """A :class:`Workspace` (kind ``map``) from a ROS map, cleaned, segmented and painted.

    ``goal`` (world metres) defaults to the kept free cell of largest clearance. ``seed``
    drives the painting only. ``rooms`` overrides keyword arguments of :func:`segment_rooms`
    (for example ``max_region_m2``). Raises :class:`MapError` when the goal is not in the kept
    free space.
    """
    occ, origin, spec = load_occupancy(yaml_path, crop_box)
    if abs(spec.origin[2]) > 1e-12:
        log.warning("%s: origin yaw %.4f rad ignored (grid taken axis-aligned)", yaml_path, spec.origin[2])
    # border ring non-free: nothing walks or looks off the grid (the renderer sees a wall)
    ring = np.zeros(occ.shape, dtype=bool)
    ring[[0, -1], :] = True
    ring[:, [0, -1]] = True
    occ[ring & (occ == FREE)] = OCCUPIED
    occ = keep_reachable(occ)
    occ, sealed = seal_boundary(occ)
    region = segment_rooms(occ, **(rooms or {}))
    if goal is None:
        clear = clearance_m(occ)
        r, c = np.unravel_index(int(np.argmax(clear)), clear.shape)
        goal = (origin[0] + (c + 0.5) * RESOLUTION_M, origin[1] + (r + 0.5) * RESOLUTION_M)
    rng = np.random.default_rng(seed)
    colours = paint.paint(occ, region, rng)
    ws = Workspace(
        name=name or os.path.basename(os.path.dirname(os.path.abspath(yaml_path))),
        occupancy=occ,
        region=colours.region,
        floor_rgb=colours.floor_rgb,
        ceiling_rgb=colours.ceiling_rgb,
        wall_rgb=colours.wall_rgb,
        goal=(float(goal[0]), float(goal[1])),
        start_distance=(float(start_distance[0]), float(start_distance[1])),
        origin=(float(origin[0]), float(origin[1])),
        resolution=RESOLUTION_M,
        kind="map",
        source=f"{_display_path(yaml_path)} crop={list(crop_box) if crop_box is not None else None} paint_seed={seed}"
        + (f" rooms={rooms}" if rooms else ""),
        meta={"origin_yaw_rad": spec.origin[2], "map_resolution_m": spec.resolution, "sealed_cells": sealed,
              **colours.meta},
    )
    goal_problem = _goal_problem(ws, cropped=crop_box is not None)
    if goal_problem:
        raise MapError(goal_problem)
    return ws


def _goal_problem(ws: Workspace, cropped: bool) -> str | None:
    """Why ``ws.goal`` (world metres) cannot be the goal: outside the grid, in a wall, in unknown
    space or in free space the robot cannot reach; None when it lies in the kept free space."""
    gx, gy = ws.goal
    (x0, y0), (h, w) = ws.origin, ws.shape
    x1, y1 = x0 + w * ws.resolution, y0 + h * ws.resolution
    goal = [round(gx, 3), round(gy, 3)]
    if not (x0 <= gx < x1 and y0 <= gy < y1):
        return (f"goal {goal} lies outside the map{' as cropped' if cropped else ''}, which spans "
                f"x {x0:.2f}..{x1:.2f} m and y {y0:.2f}..{y1:.2f} m")
    cell = ws.occupancy[int((gy - y0) // ws.resolution), int((gx - x0) // ws.resolution)]
    if cell == OCCUPIED:
        return f"goal {goal} is in a wall (an occupied cell of the map)"
    if cell != FREE or point_clearance_m(ws, gx, gy) <= 0.0:
        return (f"goal {goal} is not in the free space the robot can reach (unknown space, a speck or a room "
                "sealed off by walls)")
    return None
