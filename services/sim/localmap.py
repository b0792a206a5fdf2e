"""Egocentric bird's-eye local maps (the TPV observation, docs/design.md §2).

Frame
-----
A map of size S (51 by default) covers the disk of radius ``RADIUS_M`` = 2.5 m around the robot.
Pixel pitch p = 2 RADIUS_M / (S - 1) metres (0.1 m for S = 51); the centre c = (S - 1) / 2
(pixel (25, 25) for S = 51) is the robot. Pixel (r, c') shows the point at

    forward = (c - r) p,   left = (c - c') p          (robot frame, metres)

so row 0 is RADIUS_M ahead, column 0 is RADIUS_M to the robot's left, and the image is the
robot frame seen from above with the heading up. World point of a pixel, robot at (x, y, psi):
    x_w = x + forward cos psi - left sin psi,   y_w = y + forward sin psi + left cos psi.
Turning the robot by +a degrees (counter-clockwise seen from above, to its left) rotates the map
content by a degrees clockwise about the centre pixel, i.e. by ``-a`` in the sense of
``cv2.getRotationMatrix2D`` (whose positive angle is counter-clockwise on screen):
    map(x, y, psi + a) ~ cv2.warpAffine(map(x, y, psi), cv2.getRotationMatrix2D((c, c), -a, 1))
up to resampling (tests/unit/sim/test_localmap.py measures it).

Sensor
------
A robot's own sensor (``LocalMapSensor``, robot profiles of issue "step 12") keeps this frame and
changes four numbers:
- side S = ``sensor.size`` (pixels), or the ``size`` asked for when None (``sensor_side``);
- pitch p = ``sensor.resolution_m`` (metres per pixel), or 2 RADIUS_M / (S - 1) when None
  (``sensor_pitch_m``): the map then spans (S - 1) p / 2 metres ahead, behind and to each side;
- the disk: radius R = min(``range_m``, (S - 1) p / 2) (``sensor_radius_m``) replaces RADIUS_M;
  pixels farther than R are unknown, and visibility rays stop at ``range_m`` instead of 2.7 m;
- the field of view: pixels whose robot-frame bearing |atan2(left, forward)| exceeds
  ``fov_deg`` / 2 are unknown (the wedge behind a 270-degree lidar), whatever lies there. Only
  the rays that the other pixels read are cast (about fov_deg + 3 of the 360), so a wall at the
  edge of the field of view shows where a ray of the sensor stopped in it.
``sensor=None`` and ``LocalMapSensor()`` are the map described here: R = RADIUS_M, rays to 2.7 m,
360 degrees. A 4 m, 270-degree sensor at 0.05 m on 101 x 101 pixels (``lidar_270``) covers the
same 2.5 m disk at twice the resolution, less its back quarter.

Content
-------
Pixels outside the disk (forward^2 + left^2 > R^2) or outside the field of view are black
(0, 0, 0) = unknown. Inside, a pixel is filled with the colour of the grid cell under its centre
(nearest cell, no interpolation) when that cell is visible from the robot position. Visibility:
``N_RAYS`` rays (one per degree of world-frame bearing) are cast from the robot by exact grid
traversal (render.cast_rays) to their first OCCUPIED / UNKNOWN / border cell, at most
``range_m`` (2.7 m). A pixel is visible when its distance from the robot is at most the hit
distance of the ray of its bearing (nearest degree), or when its cell is a blocked cell that some
ray stopped in: the wall that a ray hits is seen, the cells behind it are not. Visible free cells
show ``ws.floor_rgb[ws.region]`` (no texture), visible OCCUPIED cells ``ws.wall_rgb``; UNKNOWN
cells and the grid border stay black. Visibility depends on the position only, not on the
heading (the field of view does). Rays one degree apart are under 0.1 m apart up to 5.7 m; at
longer ranges the visible area stays hole-free (each pixel reads its nearest ray) but shadow
edges are quantised to a degree.
A robot on exact multiples of 0.1 m puts pixel centres on cell boundaries, where the cell
chosen is up to float32 rounding (speckle along walls); generic poses do not have this.
Measured (benchmarks/timings/bench_render.py, apartment, batch 64, one core): about 70 us per 51x51 map,
of which the 23,040 visibility rays are about 50 us. A lidar_270 map (101 x 101, 4 m rays over
273 bins) costs about 1.5 times a 51x51 map (apartment, batch 256, one thread: 43 ms against
23-36 ms, best of 40 on a shared machine).

Noise (``LocalMapNoise``, docs/design.md §2): the whole map, visibility included, is rendered from
a jittered pose, then known pixels drop to unknown independently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.core.grid import Workspace
from services.sim.noise import LocalMapNoise, apply_dropout, jitter_poses, require_rng
from services.sim.render import _check_poses, cast_rays, rgba_to_rgb, scratch, tables

RADIUS_M = 2.5
"""Radius of the local map's circular field of view, metres."""
DEFAULT_SIZE = 51
"""Default map size: 0.1 m per pixel over the 2.5 m disk."""
N_RAYS = 360
"""Visibility rays per pose, one per degree (4.4 cm apart at 2.5 m, under a cell)."""


def pixel_pitch_m(size: int) -> float:
    """Metres per pixel of a local map of the given size (the default sensor: the 2.5 m disk)."""
    return 2.0 * RADIUS_M / (size - 1)


def pixel_to_robot(size: int, r, c, pitch_m: float | None = None):
    """Pixel (row, col) -> robot frame (forward, left) in metres; ``pitch_m`` None: ``pixel_pitch_m(size)``."""
    p, ctr = pixel_pitch_m(size) if pitch_m is None else pitch_m, (size - 1) / 2.0
    return (ctr - np.asarray(r, np.float64)) * p, (ctr - np.asarray(c, np.float64)) * p


def robot_to_pixel(size: int, forward, left, pitch_m: float | None = None):
    """Robot frame (forward, left) metres -> continuous pixel (row, col); ``pitch_m`` as in ``pixel_to_robot``."""
    p, ctr = pixel_pitch_m(size) if pitch_m is None else pitch_m, (size - 1) / 2.0
    return ctr - np.asarray(forward, np.float64) / p, ctr - np.asarray(left, np.float64) / p


@dataclass(frozen=True)
class LocalMapSensor:
    """A robot's bird's-eye sensor (robot profiles, issue "step 12"); the defaults give the sensorless map.

    How each field enters the map: module docstring, section Sensor.
    """

    fov_deg: float = 360.0
    """Horizontal field of view, degrees, centred on the heading; pixels at a robot-frame bearing
    |atan2(left, forward)| > fov_deg / 2 are unknown."""
    range_m: float = RADIUS_M + 0.2
    """Visibility rays stop here, metres; pixels farther are unknown. The default 2.7 m is the
    ray length of the sensorless map (RADIUS_M plus two cells)."""
    resolution_m: float | None = None
    """Metres per pixel; None: ``pixel_pitch_m(side)``, the 2.5 m disk spread over the side."""
    size: int | None = None
    """Pixels per side; None: the ``size`` the caller asks for."""

    def __post_init__(self):
        if not 0.0 < self.fov_deg <= 360.0:
            raise ValueError(f"LocalMapSensor fov_deg must be in (0, 360] degrees, got {self.fov_deg}")
        if not 0.0 < self.range_m < math.inf:
            raise ValueError(f"LocalMapSensor range_m must be a positive number of metres, got {self.range_m}")
        if self.resolution_m is not None and not 0.0 < self.resolution_m < math.inf:
            raise ValueError(f"LocalMapSensor resolution_m must be positive metres per pixel or None, got {self.resolution_m}")
        if self.size is not None and (isinstance(self.size, bool) or int(self.size) != self.size or not 8 <= self.size <= 512):
            raise ValueError(f"LocalMapSensor size must be an integer in 8..512 or None, got {self.size}")


def sensor_side(sensor: LocalMapSensor | None, size: int = DEFAULT_SIZE) -> int:
    """Pixels per side of the map that ``render_local_map(..., size, sensor=sensor)`` returns."""
    return int(sensor.size) if sensor is not None and sensor.size is not None else int(size)


def sensor_pitch_m(sensor: LocalMapSensor | None, size: int = DEFAULT_SIZE) -> float:
    """Metres per pixel of that map."""
    if sensor is not None and sensor.resolution_m is not None:
        return float(sensor.resolution_m)
    return pixel_pitch_m(sensor_side(sensor, size))


def sensor_radius_m(sensor: LocalMapSensor | None, size: int = DEFAULT_SIZE) -> float:
    """Radius of that map's disk, metres: min(range_m, half the side's span); RADIUS_M without a sensor."""
    if sensor is None:
        return RADIUS_M
    half = RADIUS_M if sensor.resolution_m is None else (sensor_side(sensor, size) - 1) / 2.0 * sensor.resolution_m
    return min(float(sensor.range_m), half)


@dataclass(frozen=True)
class _Layout:
    """Per-(side, pitch, disk, field of view, range) constants over all S*S pixels, in cell units."""

    size: int
    fwd: np.ndarray
    left: np.ndarray
    """float32 (1, S*S): robot-frame offsets of the pixel centres, cells."""
    rho: np.ndarray
    """float32 (1, S*S): distance from the robot, cells; +inf outside the disk or the field of view."""
    inside: np.ndarray
    """bool (1, S*S): inside the disk of radius R and the field of view."""
    bearing: np.ndarray
    """float32 (1, S*S): robot-frame bearing atan2(left, forward) in ray bins (degrees / step)."""
    max_t: float
    """Ray length, cells (range_m / res)."""
    window: int
    """Half-height, grid rows, of the band of rows that holds every pixel of the disk."""
    n_rays: int
    """Rays cast per pose: the bins around the heading that the field of view reads (pixel bins
    lie within fov / 2 + 1/2 step of the heading's bin; one more each side for float32 rounding)."""


_LAYOUTS: dict[tuple[int, float, float, float, float, float], _Layout] = {}


def _layout(size: int, pitch: float, radius: float, fov_deg: float, range_m: float, res: float) -> _Layout:
    key = (size, pitch, radius, fov_deg, range_m, res)
    lay = _LAYOUTS.get(key)
    if lay is None:
        r, c = np.indices((size, size))
        fwd, left = pixel_to_robot(size, r.ravel(), c.ravel(), pitch)
        rho = np.hypot(fwd, left)
        bearing = np.degrees(np.arctan2(left, fwd))
        inside = rho <= radius + 1e-9
        if fov_deg < 360.0:
            inside &= np.abs(bearing) <= fov_deg / 2.0 + 1e-9
        as_row = lambda a, dt=np.float32: np.ascontiguousarray(a, dtype=dt)[None]  # noqa: E731
        lay = _Layout(size=size, fwd=as_row(fwd / res), left=as_row(left / res),
                      rho=as_row(np.where(inside, rho / res, np.inf)), inside=as_row(inside, bool),
                      bearing=as_row(bearing / (360.0 / N_RAYS)), max_t=range_m / res,
                      window=int(math.ceil(radius / res)) + 4,
                      n_rays=min(N_RAYS, 2 * (int(math.ceil(fov_deg / 2.0 / (360.0 / N_RAYS))) + 1) + 1))
        _LAYOUTS[key] = lay
    return lay


_ANG = np.radians(np.arange(N_RAYS) * (360.0 / N_RAYS))
_RAY_DX, _RAY_DY = np.cos(_ANG), np.sin(_ANG)
CHUNK_PIXELS = 1 << 16
"""Pixels processed per chunk of poses (intermediates stay in cache)."""
MAX_BATCH = 4096
"""Poses rendered together; larger calls are split (keeps int32 indices below 2^31 on grids
up to ~6,000 cells wide)."""


def render_local_map(ws: Workspace, poses, size: int = DEFAULT_SIZE, noise: LocalMapNoise | None = None,
                     rng: np.random.Generator | None = None, sensor: LocalMapSensor | None = None) -> np.ndarray:
    """Egocentric local maps, uint8 (N, S, S, 3) RGB; frame in the module docstring.

    ``poses``: float (N, 3) of (x metres, y metres, psi degrees), world frame.
    ``noise``: a ``LocalMapNoise`` (pose jitter and dropout drawn from ``rng``) or None (exact).
    ``sensor``: the robot's ``LocalMapSensor`` or None (the map of the module docstring); S = ``sensor_side(sensor, size)``.
    """
    poses = _check_poses(poses)
    size = int(size)
    if not 8 <= size <= 512:
        raise ValueError(f"size must be in 8..512, got {size}")
    pitch, radius = sensor_pitch_m(sensor, size), sensor_radius_m(sensor, size)
    fov_deg, range_m = (360.0, RADIUS_M + 0.2) if sensor is None else (float(sensor.fov_deg), float(sensor.range_m))
    size = sensor_side(sensor, size)
    if noise is not None:
        rng = require_rng(noise, rng)
        poses = jitter_poses(poses, noise, rng)
    tab = tables(ws)
    lay = _layout(size, pitch, radius, fov_deg, range_m, tab.res)
    n = poses.shape[0]
    packed = np.empty((n, size * size), dtype="<u4")
    for a in range(0, n, MAX_BATCH):  # bounds every index below 2^31 (int32 arithmetic)
        _render_batch(tab, lay, poses[a:a + MAX_BATCH], packed[a:a + MAX_BATCH])
    out = rgba_to_rgb(packed.reshape(n, size, size))
    if noise is not None:
        out = apply_dropout(out, noise, rng)
    return out


def _render_batch(tab, lay: _Layout, poses: np.ndarray, packed: np.ndarray) -> None:
    """Render packed maps (n, S*S) of at most MAX_BATCH poses."""
    n, size = poses.shape[0], lay.size
    # Visibility rays, world-frame bearings 0, 1, ..., 359 degrees, in cell units.
    x0, y0 = tab.to_cells(poses[:, 0], poses[:, 1])
    max_t, per_pose = lay.max_t, lay.n_rays
    if per_pose == N_RAYS:
        dx, dy = np.tile(_RAY_DX, n), np.tile(_RAY_DY, n)
    else:  # a narrower field of view: only the bins its pixels read (the rest stay 0, unread)
        centre = np.floor(np.mod(poses[:, 2], 360.0) / (360.0 / N_RAYS) + 0.5).astype(np.int64)
        bins = np.mod(centre[:, None] + np.arange(per_pose) - per_pose // 2, N_RAYS)
        dx, dy = _RAY_DX[bins].ravel(), _RAY_DY[bins].ravel()
    t, cell, _ = cast_rays(tab, np.repeat(x0, per_pose), np.repeat(y0, per_pose), dx, dy, max_t=max_t)
    if per_pose == N_RAYS:
        hit_r = t.astype(np.float32).reshape(n, N_RAYS)
    else:
        hit_r = np.zeros((n, N_RAYS), np.float32)
        hit_r[np.arange(n)[:, None], bins] = t.reshape(n, per_pose)
    hit_r3 = np.concatenate([hit_r, hit_r, hit_r], axis=1).ravel()  # bins -360..719 without modulo

    # Walls hit by a ray, marked in a per-pose band of grid rows around the robot (the band
    # holds every pixel of the disk, the only pixels that read it: half-height R plus a margin).
    window = lay.window
    band = (2 * window + 1) * tab.wp
    base = (np.floor(y0).astype(np.int64) - window) * tab.wp  # flat index of the band's first cell
    offset = np.arange(n) * band - base                         # grid flat index -> seen index
    seen = np.zeros(n * band, dtype=bool)
    local = cell - np.repeat(base, per_pose)
    wall_hit = (t <= max_t) & tab.blocked[cell] & (local >= 0) & (local < band)
    seen[(cell + np.repeat(offset, per_pose))[wall_hit]] = True

    psi = np.radians(poses[:, 2])
    cos = np.cos(psi).astype(np.float32)[:, None]
    sin = np.sin(psi).astype(np.float32)[:, None]
    # Bin of a pixel = floor(bearing + psi + 0.5 step) + N_RAYS in [0, 3 N_RAYS) of its pose's
    # row of hit_r3; the float part stays small (exact), the row offset is added as an integer.
    bin_shift = (np.mod(poses[:, 2], 360.0) / (360.0 / N_RAYS) + 0.5 + N_RAYS).astype(np.float32)[:, None]
    bin_row = (np.arange(n) * 3 * N_RAYS).astype(np.int32)[:, None]
    x32, y32 = x0.astype(np.float32)[:, None], y0.astype(np.float32)[:, None]
    offset32 = offset.astype(np.int32)[:, None]

    step = max(1, CHUNK_PIXELS // (size * size))
    for a in range(0, n, step):
        b = min(n, a + step)
        _fill_chunk(tab, lay, x32[a:b], y32[a:b], cos[a:b], sin[a:b], bin_shift[a:b], bin_row[a:b],
                    offset32[a:b], hit_r3, seen, packed[a:b])


def _fill_chunk(tab, lay: _Layout, x0, y0, cos, sin, bin_shift, bin_row, offset, hit_r3, seen, out) -> None:
    """Colour the pixels of k poses into packed ``out`` (k, S*S); arguments are (k, 1) columns."""
    shape = out.shape
    px = scratch("lm_px", shape, np.float32)
    py = scratch("lm_py", shape, np.float32)
    tmp = scratch("lm_tmp", shape, np.float32)
    pcell = scratch("lm_cell", shape, np.int32)
    ix = scratch("lm_ix", shape, np.int32)
    vis = scratch("lm_vis", shape, bool)
    hit = scratch("lm_hit", shape, np.float32)
    seen_px = scratch("lm_seen", shape, bool)

    # World cell of each pixel: (x, y) + forward (cos, sin) + left (-sin, cos).
    np.multiply(lay.fwd, cos, out=px)
    np.multiply(lay.left, sin, out=tmp)
    px -= tmp
    px += x0
    np.multiply(lay.fwd, sin, out=py)
    np.multiply(lay.left, cos, out=tmp)
    py += tmp
    py += y0
    np.clip(px, 0, tab.wp - 1, out=px)
    np.clip(py, 0, tab.hp - 1, out=py)
    np.copyto(pcell, py, casting="unsafe")
    np.copyto(ix, px, casting="unsafe")
    pcell *= tab.wp
    pcell += ix

    # Free line of sight: no farther than the hit distance of the pixel's world-frame ray bin.
    np.add(lay.bearing, bin_shift, out=tmp)
    np.copyto(ix, tmp, casting="unsafe")
    ix += bin_row
    np.take(hit_r3, ix, out=hit, mode="clip")
    np.less_equal(lay.rho, hit, out=vis)
    # Or a wall cell that a ray stopped in.
    np.add(pcell, offset, out=ix)
    np.take(seen, ix, out=seen_px, mode="clip")
    seen_px &= lay.inside
    vis |= seen_px

    np.take(tab.map_rgb, pcell, out=out, mode="clip")
    out *= vis
