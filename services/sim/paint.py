"""Colouring of workspaces, shared by generated and loaded worlds (pure: numpy and cv2).

What it does
------------
Given an occupancy grid (FREE / OCCUPIED / UNKNOWN, row 0 = lowest y, 0.1 m cells) and a room
id per free cell, :func:`paint` returns

- ``region`` int16 (H, W): free cells keep their room; every non-free cell within
  ``WALL_REACH_M`` of free space takes the room of its nearest free cell (the side of the wall
  it faces); farther cells (never visible) stay -1.
- ``floor_rgb`` / ``ceiling_rgb`` uint8 (R, 3): one floor and one ceiling colour per room.
- ``wall_rgb`` uint8 (H, W, 3): the colour of every non-free cell (occupied AND unknown, so a
  ray that stops at an unknown block, e.g. a warehouse shelf, still has a colour) as seen at
  eye height. It varies along a wall: the room's paint, panel shading and seams or stripes,
  door frames where two rooms meet, and posters/pictures at seeded random places; furniture
  blocks (generated worlds) have their own colours.
- ``meta``: optional layers for a renderer that wants vertical structure (all may be ignored):
  ``wall_base_rgb`` (H, W, 3) the wall without posters, ``wall_feature`` uint8 (H, W) with the
  ``FEATURE_*`` codes below, ``skirting_rgb`` (R, 3) a band from the floor up to
  ``SKIRTING_HEIGHT_M``, ``poster_band_m`` the heights a poster spans, ``height_m`` float32
  (H, W) obstacle heights (``WALL_HEIGHT_M`` for walls, lower for furniture).

Honesty
-------
Real buildings repeat themselves: floors, paints, ceilings, frames, posters come from SMALL
palettes (6 floors, 6 paints, 3 ceilings, ...) shared across rooms, so several rooms carry the
same floor or the same paint; neighbouring rooms are given different ones where the palette
allows (greedy colouring in a seeded random order), so rooms still differ in hue for the
local-map descriptor (docs/design.md §4) and the image classifier. Nothing depends on world
coordinates except through the walls' own geometry (panel phase and period are drawn per room,
posters at random wall cells), so neither the 10 x 5 place-class grid nor the goal is encoded.
Every draw comes from the one ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from services.core.grid import FREE, RESOLUTION_M

# Palettes, RGB. Floor hues are spread (terracotta ~13 deg, oak ~30, moss ~131, teal ~178,
# slate ~213, indigo ~255) so that rooms differ in an HSV hue histogram; saturation is kept
# moderate so hue is well defined.
FLOOR_PALETTE = np.array(
    [
        (150, 104, 60),  # oak
        (178, 84, 58),  # terracotta tile
        (92, 118, 148),  # slate-blue tile
        (74, 116, 82),  # moss carpet
        (96, 82, 140),  # indigo carpet
        (72, 138, 136),  # teal tile
    ],
    dtype=np.uint8,
)
WALL_PALETTE = np.array(
    [
        (236, 222, 188),  # cream
        (160, 196, 228),  # sky
        (176, 210, 150),  # sage
        (238, 176, 140),  # peach
        (200, 166, 214),  # lilac
        (240, 214, 106),  # mustard
    ],
    dtype=np.uint8,
)
CEILING_PALETTE = np.array([(246, 246, 240), (236, 232, 220), (222, 228, 236)], dtype=np.uint8)
DOOR_FRAME_PALETTE = np.array([(104, 66, 38), (248, 248, 248)], dtype=np.uint8)  # dark wood, white
SKIRTING_PALETTE = np.array([(88, 58, 38), (244, 244, 244), (64, 64, 64)], dtype=np.uint8)
POSTER_PALETTE = np.array(
    [(196, 40, 40), (36, 76, 176), (28, 138, 60), (230, 146, 20), (120, 40, 140), (20, 146, 156), (30, 30, 30)],
    dtype=np.uint8,
)
FURNITURE_PALETTE = np.array(
    [(120, 84, 50), (180, 140, 96), (60, 60, 66), (140, 40, 44), (46, 84, 120), (210, 206, 196)], dtype=np.uint8
)

FEATURE_PAINT = 0
FEATURE_SEAM = 1
"""A panel seam or the second colour of a striped wallpaper."""
FEATURE_DOOR_FRAME = 2
FEATURE_POSTER = 3
FEATURE_FURNITURE = 4

WALL_HEIGHT_M = 2.5
SKIRTING_HEIGHT_M = 0.12
POSTER_BAND_M = (0.9, 1.7)
"""Heights (metres above the floor) that a poster spans; the camera is at 0.9 m."""
WALL_REACH_M = 1.0
"""Non-free cells farther than this from any free cell get region -1 (they are never seen)."""

STYLE_PLAIN, STYLE_PANELS, STYLE_STRIPES = 0, 1, 2


@dataclass
class Painted:
    """The output of :func:`paint` (see the module docstring for shapes and meanings)."""

    region: np.ndarray
    floor_rgb: np.ndarray
    ceiling_rgb: np.ndarray
    wall_rgb: np.ndarray
    meta: dict = field(default_factory=dict)


def nearest_free(occupancy: np.ndarray, region: np.ndarray):
    """For every cell, the (row, col) of the nearest free cell with a room, and the distance.

    Returns ``(rows int32, cols int32, dist float32 in cells)``; free room cells map to themselves.
    """
    src = (occupancy == FREE) & (region >= 0)
    if not src.any():
        raise ValueError("no free cell with a room id to paint from")
    inv = (~src).astype(np.uint8)  # zeros are the sources
    dist, labels = cv2.distanceTransformWithLabels(inv, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    rows, cols = np.nonzero(src)
    lut_r = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    lut_c = np.zeros_like(lut_r)
    lut_r[labels[rows, cols]] = rows
    lut_c[labels[rows, cols]] = cols
    return lut_r[labels], lut_c[labels], dist


def room_adjacency(region_full: np.ndarray) -> set[tuple[int, int]]:
    """Pairs (a, b), a < b, of rooms whose cells (walls included) touch 4-wise."""
    pairs = set()
    for a, b in ((region_full[1:, :], region_full[:-1, :]), (region_full[:, 1:], region_full[:, :-1])):
        m = (a >= 0) & (b >= 0) & (a != b)
        for u, v in np.unique(np.stack([np.minimum(a[m], b[m]), np.maximum(a[m], b[m])], 1), axis=0):
            pairs.add((int(u), int(v)))
    return pairs


def colour_rooms(n_rooms: int, adjacency: set[tuple[int, int]], n_colours: int, rng: np.random.Generator) -> np.ndarray:
    """Palette index per room: greedy in a random order, avoiding neighbours' colours if possible.

    Where every colour is taken by a neighbour, the one used least among them is chosen. Ties
    are broken by the generator, so colours repeat across the building (a small palette).
    """
    nbrs: list[set[int]] = [set() for _ in range(n_rooms)]
    for a, b in adjacency:
        nbrs[a].add(b)
        nbrs[b].add(a)
    out = np.full(n_rooms, -1, dtype=np.int64)
    for r in rng.permutation(n_rooms):
        used = np.zeros(n_colours, dtype=np.int64)
        for n in nbrs[r]:
            if out[n] >= 0:
                used[out[n]] += 1
        choices = np.flatnonzero(used == used.min())
        out[r] = int(rng.choice(choices))
    return out


def _shade(rgb: np.ndarray, factor) -> np.ndarray:
    return np.clip(rgb.astype(np.float32) * np.asarray(factor, dtype=np.float32)[..., None], 0, 255)


def paint(
    occupancy: np.ndarray,
    region: np.ndarray,
    rng: np.random.Generator,
    furniture: np.ndarray | None = None,
    furniture_height_m: np.ndarray | None = None,
    res: float = RESOLUTION_M,
) -> Painted:
    """Colour a workspace. ``region``: room id per free cell (-1 elsewhere), ids 0..R-1.

    ``furniture`` (optional int (H, W), block id or -1) marks occupied cells that are furniture
    rather than walls; ``furniture_height_m`` gives their height (float (H, W), metres).
    """
    h, w = occupancy.shape
    free = occupancy == FREE
    n_rooms = int(region[free].max(initial=-1)) + 1
    if n_rooms == 0:
        raise ValueError("no rooms to paint")

    # 1. every non-free cell belongs to the room of its nearest free cell
    nr, nc, dist = nearest_free(occupancy, region)
    region_full = np.where(free, region, region[nr, nc]).astype(np.int16)
    region_full[~free & (dist * res > WALL_REACH_M)] = -1

    # 2. per-room colours from small palettes
    adj = room_adjacency(region_full)
    floor_idx = colour_rooms(n_rooms, adj, len(FLOOR_PALETTE), rng)
    wall_idx = colour_rooms(n_rooms, adj, len(WALL_PALETTE), rng)
    ceil_idx = rng.integers(0, len(CEILING_PALETTE), n_rooms)
    skirt_idx = rng.integers(0, len(SKIRTING_PALETTE), n_rooms)
    frame_rgb = DOOR_FRAME_PALETTE[int(rng.integers(0, len(DOOR_FRAME_PALETTE)))]
    style = rng.choice([STYLE_PLAIN, STYLE_PANELS, STYLE_STRIPES], size=n_rooms, p=[0.35, 0.4, 0.25])
    period = rng.choice([0.6, 0.9, 1.2, 1.5], size=n_rooms)
    phase = rng.uniform(0.0, 1.5, n_rooms)
    stripe_idx = (wall_idx + rng.integers(1, len(WALL_PALETTE), n_rooms)) % len(WALL_PALETTE)

    # 3. walls: coordinate along the wall (x on walls facing +-y, y on walls facing +-x)
    rows, cols = np.mgrid[0:h, 0:w]
    facing_y = np.abs(nr - rows) >= np.abs(nc - cols)
    s = np.where(facing_y, cols, rows).astype(np.float32) * res
    t = np.where(facing_y, rows, cols).astype(np.float32) * res  # across the wall
    rid = np.maximum(region_full, 0)
    u = (s + phase[rid]) / period[rid]
    frac = u - np.floor(u)
    wall = _shade(WALL_PALETTE[wall_idx[rid]], np.ones((h, w)))
    feature = np.zeros((h, w), dtype=np.uint8)
    panels = style[rid] == STYLE_PANELS
    alt = (np.floor(u).astype(np.int64) % 2) == 1
    wall[panels & alt] = _shade(wall[panels & alt], 0.9)
    seam = panels & (frac < res / period[rid])
    wall[seam] = _shade(wall[seam], 0.7)
    stripes = (style[rid] == STYLE_STRIPES) & (frac < 0.35)
    wall[stripes] = WALL_PALETTE[stripe_idx[rid][stripes]]
    feature[seam | stripes] = FEATURE_SEAM

    # 4. door frames: wall cells within 2 cells of a place where two rooms' floors meet (a
    #    doorway; in segmented maps also where a room boundary runs into a wall)
    nonfree = ~free
    surface = nonfree & (cv2.dilate(free.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    meet = np.zeros((h, w), dtype=bool)
    fr = np.where(free, region, -1)
    for a, b in ((fr[1:, :], fr[:-1, :]), (fr[:, 1:], fr[:, :-1])):
        m = (a >= 0) & (b >= 0) & (a != b)
        if a.shape[0] < h:
            meet[1:, :] |= m
            meet[:-1, :] |= m
        else:
            meet[:, 1:] |= m
            meet[:, :-1] |= m
    frame = nonfree & (cv2.dilate(meet.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    if furniture is not None:
        frame &= furniture < 0
    wall[frame] = frame_rgb
    feature[frame] = FEATURE_DOOR_FRAME
    base = wall.copy()

    # 5. posters / pictures: a few per room, on random wall-surface cells
    wall_surface = surface & ~frame & (region_full >= 0)
    if furniture is not None:
        wall_surface &= furniture < 0
    for r in range(n_rooms):
        cand = np.flatnonzero((wall_surface & (region_full == r)).ravel())
        if len(cand) == 0:
            continue
        for _ in range(int(rng.integers(1, 4))):
            i = int(cand[int(rng.integers(0, len(cand)))])
            r0, c0 = divmod(i, w)
            width = float(rng.uniform(0.4, 1.0))
            colour = POSTER_PALETTE[int(rng.integers(0, len(POSTER_PALETTE)))]
            # the same face of the same wall: same orientation, same across-coordinate band
            m = (
                wall_surface
                & (region_full == r)
                & (facing_y == facing_y[r0, c0])
                & (np.abs(s - s[r0, c0]) <= width / 2)
                & (np.abs(t - t[r0, c0]) <= 0.15)
            )
            edge = m & (np.abs(s - s[r0, c0]) > width / 2 - res)  # a dark frame at both ends
            wall[m] = colour
            wall[edge] = (40, 36, 32)
            feature[m] = FEATURE_POSTER

    # 6. furniture: one colour per block from its own palette
    height = np.where(free, 0.0, WALL_HEIGHT_M).astype(np.float32)
    if furniture is not None:
        ids = np.unique(furniture[furniture >= 0])
        cols_f = FURNITURE_PALETTE[rng.integers(0, len(FURNITURE_PALETTE), len(ids))]
        for b, colour in zip(ids, cols_f):
            m = furniture == b
            wall[m] = colour
            base[m] = colour
            feature[m] = FEATURE_FURNITURE
        if furniture_height_m is not None:
            fm = furniture >= 0
            height[fm] = furniture_height_m[fm]

    wall_rgb = np.zeros((h, w, 3), dtype=np.uint8)
    wall_rgb[nonfree] = np.round(wall[nonfree]).astype(np.uint8)
    base_rgb = np.zeros((h, w, 3), dtype=np.uint8)
    base_rgb[nonfree] = np.round(base[nonfree]).astype(np.uint8)
    feature[free] = FEATURE_PAINT
    return Painted(
        region=region_full,
        floor_rgb=FLOOR_PALETTE[floor_idx].copy(),
        ceiling_rgb=CEILING_PALETTE[ceil_idx].copy(),
        wall_rgb=wall_rgb,
        meta={
            "wall_base_rgb": base_rgb,
            "wall_feature": feature,
            "skirting_rgb": SKIRTING_PALETTE[skirt_idx].copy(),
            "skirting_height_m": SKIRTING_HEIGHT_M,
            "poster_band_m": POSTER_BAND_M,
            "height_m": height,
            "floor_palette_index": floor_idx.astype(np.int16),
            "wall_palette_index": wall_idx.astype(np.int16),
        },
    )
