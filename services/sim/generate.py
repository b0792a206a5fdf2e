"""Procedural homes and offices: the built-in workspaces (pure: numpy, cv2).

Spec sheet
----------
- Grid: 0.1 m cells, row 0 = lowest y, origin (0, 0) at the outer corner of the outer wall
  (``services.core.grid`` conventions). Walls are 0.2 m thick (2 cells), outer walls included.
- Rooms: rectangles from a seeded binary space partition, optionally around a corridor. Every
  split wall gets one door between the two sides (a spanning tree, so the building is
  connected), corridors get a door into each room along them, and a few extra doors make
  loops. Doors are 0.9-1.2 m wide, openings between living areas 1.4-2.0 m, never closer than
  0.2 m to a room corner, so the 0.18 m robot passes them (a 0.9 m door leaves 0.4 m of
  clearance at its centre).
- Furniture: occupied rectangles inside rooms, flush with a wall (beds, sofas, shelves,
  counters) or free-standing (tables), never within 1 m of a door; a block is kept only if the
  cells where the robot's disk fits stay one 4-connected component and the cells with 0.35 m
  clearance do too (so passages stay >= 0.7 m wide for 0.5 m moves at 30 degree headings).
- Regions: one per room and corridor; door openings join the room nearest to them.
- Built-ins (:data:`BUILTINS`): ``apartment`` (10 x 6 m), ``office`` (16 x 10 m), ``house``
  (20 x 12 m), in rising size and difficulty; each has a fixed goal (world metres, clearance
  >= 0.3 m, checked) and a start-distance range in geodesic metres sized so that 50 moves of
  0.5 m are plenty for an oracle (the longest start, 15 m, is 60% of the 25 m an episode can
  travel; the oracle planner succeeded in 100/100 episodes on each, mean 9-17 moves).
- Deterministic: one ``numpy.random.Generator`` seeded per name drives layout, furniture and
  paint; the same name gives identical arrays. Each takes well under 1 s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.core.grid import FREE, OCCUPIED, RESOLUTION_M, ROBOT_RADIUS_M, Workspace
from services.sim import paint
from services.sim.maps import (
    clearance_m,
    disk_components,
    grow_labels,
    point_clearance_m,
)

WALL = 2
"""Wall thickness, cells (0.2 m)."""
DOOR_MARGIN = 2
"""Least distance from a door to a room corner, cells (0.2 m)."""
COMFORT_RADIUS_M = 0.35
"""Clearance whose cells must stay connected when furniture is placed (metres)."""
GOAL_CLEARANCE_M = 0.3


class GenerationError(RuntimeError):
    """A layout that cannot satisfy its constraints (should not happen for the built-ins)."""


@dataclass(frozen=True)
class BuiltinSpec:
    """One built-in workspace."""

    name: str
    size_m: tuple[float, float]
    """Outer size (width along x, height along y), metres, outer walls included."""
    layout: str
    """``flat`` (partition only), ``office`` (corridor with rooms on both sides and a lobby),
    ``house`` (living block plus a corridor with partitioned sides)."""
    seed: int
    goal: tuple[float, float]
    """Goal, world metres."""
    start_distance: tuple[float, float]
    """Geodesic range of episode starts, metres."""


BUILTINS: dict[str, BuiltinSpec] = {
    s.name: s
    for s in (
        BuiltinSpec("apartment", (10.0, 6.0), "flat", seed=11, goal=(7.75, 1.35), start_distance=(1.0, 8.0)),
        BuiltinSpec("office", (16.0, 10.0), "office", seed=12, goal=(1.95, 2.55), start_distance=(1.0, 12.0)),
        BuiltinSpec("house", (20.0, 12.0), "house", seed=13, goal=(15.45, 10.55), start_distance=(1.0, 15.0)),
    )
}


@dataclass
class Rect:
    """Half-open cell rectangle of floor: rows [r0, r1), cols [c0, c1)."""

    r0: int
    c0: int
    r1: int
    c1: int

    @property
    def h(self) -> int:
        return self.r1 - self.r0

    @property
    def w(self) -> int:
        return self.c1 - self.c0


@dataclass
class _Node:
    rect: Rect
    children: tuple["_Node", "_Node"] | None = None
    axis: int = 0
    """0: split wall runs along x (rows split); 1: along y (columns split)."""
    pos: int = 0
    """First wall row/column of the split."""
    room: int = -1


class _Builder:
    """Carves rooms and doors into an all-occupied grid."""

    def __init__(self, h: int, w: int, rng: np.random.Generator):
        self.occ = np.full((h, w), OCCUPIED, dtype=np.uint8)
        self.rooms: list[Rect] = []
        self.doors: list[Rect] = []
        self.links: list[tuple[int, int]] = []
        """The pair of rooms each door joins."""
        self.rng = rng

    def add_room(self, r: Rect) -> int:
        self.occ[r.r0 : r.r1, r.c0 : r.c1] = FREE
        self.rooms.append(r)
        return len(self.rooms) - 1

    # -- partition -----------------------------------------------------------------------------
    def bsp(self, rect: Rect, min_side: int, max_area: int, max_side: int) -> _Node:
        node = _Node(rect)
        area = rect.h * rect.w
        target = max_area * self.rng.uniform(0.55, 1.0)
        if area <= target and max(rect.h, rect.w) <= max_side:
            node.room = self.add_room(rect)
            return node
        axes = [0, 1] if rect.h > rect.w else [1, 0]
        if abs(rect.h - rect.w) < 0.2 * max(rect.h, rect.w) and self.rng.random() < 0.5:
            axes.reverse()
        for axis in axes:
            length = rect.h if axis == 0 else rect.w
            lo, hi = min_side, length - min_side - WALL
            if hi < lo:
                continue
            p = int(self.rng.integers(lo, hi + 1))
            if axis == 0:
                a = Rect(rect.r0, rect.c0, rect.r0 + p, rect.c1)
                b = Rect(rect.r0 + p + WALL, rect.c0, rect.r1, rect.c1)
                node.pos = rect.r0 + p
            else:
                a = Rect(rect.r0, rect.c0, rect.r1, rect.c0 + p)
                b = Rect(rect.r0, rect.c0 + p + WALL, rect.r1, rect.c1)
                node.pos = rect.c0 + p
            node.axis = axis
            node.children = (self.bsp(a, min_side, max_area, max_side), self.bsp(b, min_side, max_area, max_side))
            return node
        node.room = self.add_room(rect)
        return node

    @staticmethod
    def leaves(node: _Node) -> list[int]:
        if node.children is None:
            return [node.room]
        return _Builder.leaves(node.children[0]) + _Builder.leaves(node.children[1])

    def tree_doors(self, node: _Node) -> None:
        """One door across every split wall of the partition: the rooms form a connected tree."""
        if node.children is None:
            return
        a, b = node.children
        self.tree_doors(a)
        self.tree_doors(b)
        pairs = [(i, j) for i in self.leaves(a) for j in self.leaves(b) if self.shared(i, j)]
        self.rng.shuffle(pairs)
        for i, j in pairs:
            if self.door(i, j):
                return
        raise GenerationError(f"no door fits across the split at {node.pos}")

    # -- doors ---------------------------------------------------------------------------------
    def shared(self, i: int, j: int):
        """The wall between rooms i and j: (axis, wall start, lo, hi) or None.

        axis 0: a horizontal wall (rows [start, start + WALL)), doors span columns [lo, hi);
        axis 1: a vertical wall, doors span rows [lo, hi). Only walls exactly WALL thick count.
        """
        a, b = self.rooms[i], self.rooms[j]
        for p, q in ((a, b), (b, a)):
            if p.r1 + WALL == q.r0:
                lo, hi = max(p.c0, q.c0), min(p.c1, q.c1)
                if hi - lo > 0:
                    return 0, p.r1, lo, hi
            if p.c1 + WALL == q.c0:
                lo, hi = max(p.r0, q.r0), min(p.r1, q.r1)
                if hi - lo > 0:
                    return 1, p.c1, lo, hi
        return None

    def door(self, i: int, j: int, width: int | None = None) -> bool:
        """Carve a door between rooms i and j if their shared wall is long enough."""
        wall = self.shared(i, j)
        if wall is None:
            return False
        axis, start, lo, hi = wall
        width = width if width is not None else int(self.rng.choice([9, 10, 10, 11, 12]))
        lo, hi = lo + DOOR_MARGIN, hi - DOOR_MARGIN
        if hi - lo < width:
            if hi - lo >= 9:  # fall back to the narrowest door that still passes the robot
                width = hi - lo
            else:
                return False
        d0 = int(self.rng.integers(lo, hi - width + 1))
        if axis == 0:
            r = Rect(start, d0, start + WALL, d0 + width)
        else:
            r = Rect(d0, start, d0 + width, start + WALL)
        self.occ[r.r0 : r.r1, r.c0 : r.c1] = FREE
        self.doors.append(r)
        self.links.append((i, j))
        return True

    def connect_all(self) -> None:
        """Add doors between adjacent rooms of different door-connected groups until one remains.

        The layouts' own doors usually connect everything already; this repairs the rare draw
        where a planned door did not fit (e.g. a corridor end meeting two rooms' corner).
        """
        while True:
            group = list(range(len(self.rooms)))

            def find(a: int) -> int:
                while group[a] != a:
                    group[a] = group[group[a]]
                    a = group[a]
                return a

            for i, j in self.links:
                group[find(i)] = find(j)
            roots = {find(i) for i in range(len(self.rooms))}
            if len(roots) == 1:
                return
            pairs = [
                (i, j)
                for i in range(len(self.rooms))
                for j in range(i + 1, len(self.rooms))
                if find(i) != find(j) and self.shared(i, j) is not None
            ]
            if not any(self.door(i, j) for i, j in pairs):
                raise GenerationError("rooms cannot all be joined by doors")

def _layout_flat(b: _Builder, inner: Rect) -> None:
    root = b.bsp(inner, min_side=22, max_area=2000, max_side=60)
    b.tree_doors(root)


def _layout_office(b: _Builder, inner: Rect) -> None:
    rng = b.rng
    # a lobby across the full height at the east end, then a corridor along x with offices
    lobby_w = int(rng.integers(30, 38))
    lobby = b.add_room(Rect(inner.r0, inner.c1 - lobby_w, inner.r1, inner.c1))
    west = Rect(inner.r0, inner.c0, inner.r1, inner.c1 - lobby_w - WALL)
    cw = 16
    depth = (west.h - cw - 2 * WALL) // 2
    corridor = b.add_room(Rect(west.r0 + depth + WALL, west.c0, west.r0 + depth + WALL + cw, west.c1))
    b.door(corridor, lobby, width=14)
    for r0, r1 in ((west.r0, west.r0 + depth), (west.r0 + depth + 2 * WALL + cw, west.r1)):
        c = west.c0
        side = []
        while c < west.c1:
            width = int(rng.integers(26, 46))
            if west.c1 - (c + width + WALL) < 26:  # the rest is too narrow for an office: take it
                width = west.c1 - c
            side.append(b.add_room(Rect(r0, c, r1, c + width)))
            c += width + WALL
        for k in side:
            b.door(k, corridor)
        # a few doors between neighbouring offices (meeting rooms, suites): loops
        for k0, k1 in zip(side[:-1], side[1:]):
            if rng.random() < 0.3:
                b.door(k0, k1)
        for k in side:  # offices at the east end open onto the lobby too
            if b.shared(k, lobby) is not None and rng.random() < 0.5:
                b.door(k, lobby)


def _layout_house(b: _Builder, inner: Rect) -> None:
    rng = b.rng
    living_w = int(rng.integers(60, 72))
    living = Rect(inner.r0, inner.c0, inner.r1, inner.c0 + living_w)
    # living block: living room and kitchen/dining, joined by a wide opening
    split = int(rng.integers(int(0.45 * living.h), int(0.6 * living.h)))
    lr = b.add_room(Rect(living.r0, living.c0, living.r0 + split, living.c1))
    kit = b.add_room(Rect(living.r0 + split + WALL, living.c0, living.r1, living.c1))
    b.door(lr, kit, width=int(rng.integers(16, 21)))
    rest = Rect(inner.r0, living.c1 + WALL, inner.r1, inner.c1)
    cw = 14
    mid = int(rng.integers(int(0.4 * rest.h), int(0.55 * rest.h)))
    corridor = b.add_room(Rect(rest.r0 + mid, rest.c0, rest.r0 + mid + cw, rest.c1))
    b.door(corridor, lr if b.shared(corridor, lr) else kit, width=10)
    if b.shared(corridor, kit) and b.shared(corridor, lr):
        b.door(corridor, kit, width=10)
    sides = [Rect(rest.r0, rest.c0, rest.r0 + mid - WALL, rest.c1), Rect(rest.r0 + mid + cw + WALL, rest.c0, rest.r1, rest.c1)]
    for side in sides:
        root = b.bsp(side, min_side=24, max_area=1500, max_side=55)
        b.tree_doors(root)
        rooms = b.leaves(root)
        along = [k for k in rooms if b.shared(k, corridor) is not None]
        rng.shuffle(along)
        for n, k in enumerate(along):
            if n == 0 or rng.random() < 0.6:
                b.door(k, corridor)
        # the living block opens into its neighbours now and then
        for k in rooms:
            for blk in (lr, kit):
                if b.shared(k, blk) is not None and rng.random() < 0.35:
                    b.door(k, blk)


_LAYOUTS = {"flat": _layout_flat, "office": _layout_office, "house": _layout_house}


def _connected(occ: np.ndarray) -> bool:
    n, _ = disk_components(occ, ROBOT_RADIUS_M)
    m, _ = disk_components(occ, COMFORT_RADIUS_M)
    return n == 1 and m == 1


def _furnish(b: _Builder):
    """Place furniture blocks; returns (block id int32 (H, W), -1 none; height metres float32)."""
    rng = b.rng
    h, w = b.occ.shape
    block = np.full((h, w), -1, dtype=np.int32)
    height = np.zeros((h, w), dtype=np.float32)
    keepout = np.zeros((h, w), dtype=np.uint8)
    for d in b.doors:
        keepout[max(0, d.r0 - 10) : d.r1 + 10, max(0, d.c0 - 10) : d.c1 + 10] = 1
    n_blocks = 0
    for k, room in enumerate(b.rooms):
        area_m2 = room.h * room.w * RESOLUTION_M**2
        if area_m2 < 5.0 or room.h < 18 or room.w < 18:  # corridors and closets stay empty
            continue
        wanted = min(3, int(area_m2 // 5))
        for _ in range(6 * wanted):
            if wanted == 0:
                break
            if rng.random() < 0.7:  # against a wall
                length = int(rng.integers(8, 21))
                depth = int(rng.integers(4, 9))
                side = int(rng.integers(0, 4))
                if side in (0, 1):  # south / north wall: length along x
                    if room.w - length < 2:
                        continue
                    c0 = int(rng.integers(room.c0, room.c1 - length + 1))
                    r0 = room.r0 if side == 0 else room.r1 - depth
                    cand = Rect(r0, c0, r0 + depth, c0 + length)
                else:
                    if room.h - length < 2:
                        continue
                    r0 = int(rng.integers(room.r0, room.r1 - length + 1))
                    c0 = room.c0 if side == 2 else room.c1 - depth
                    cand = Rect(r0, c0, r0 + length, c0 + depth)
                z = float(rng.choice([0.5, 0.8, 0.9, 1.8]))
            else:  # a free-standing table, 0.8 m from the walls
                th, tw = int(rng.integers(6, 11)), int(rng.integers(6, 13))
                if room.h - th < 17 or room.w - tw < 17:
                    continue
                r0 = int(rng.integers(room.r0 + 8, room.r1 - th - 8 + 1))
                c0 = int(rng.integers(room.c0 + 8, room.c1 - tw - 8 + 1))
                cand = Rect(r0, c0, r0 + th, c0 + tw)
                z = 0.75
            sl = (slice(cand.r0, cand.r1), slice(cand.c0, cand.c1))
            if keepout[sl].any() or (b.occ[sl] != FREE).any():
                continue
            trial = b.occ.copy()
            trial[sl] = OCCUPIED
            if not _connected(trial):
                continue
            b.occ = trial
            block[sl] = n_blocks
            height[sl] = z
            n_blocks += 1
            wanted -= 1
    return block, height


def generate_layout(size_m: tuple[float, float], layout: str, rng: np.random.Generator):
    """Build a layout: ``(occupancy uint8 (H, W), region int32 (free cells), furniture, height)``.

    ``size_m`` is (width along x, height along y) in metres, outer walls included.
    """
    w = int(round(size_m[0] / RESOLUTION_M))
    h = int(round(size_m[1] / RESOLUTION_M))
    b = _Builder(h, w, rng)
    inner = Rect(WALL, WALL, h - WALL, w - WALL)
    _LAYOUTS[layout](b, inner)
    b.connect_all()
    if not _connected(b.occ):
        raise GenerationError(f"{layout}: rooms are not connected for the robot disk")
    region = np.full((h, w), -1, dtype=np.int32)
    for k, r in enumerate(b.rooms):
        region[r.r0 : r.r1, r.c0 : r.c1] = k
    region = grow_labels(region, b.occ == FREE)  # door openings join the nearest room
    furniture, height = _furnish(b)
    region[b.occ != FREE] = -1
    return b.occ, region, furniture, height


def generate(name: str) -> Workspace:
    """The built-in workspace ``name`` (see :data:`BUILTINS`), generated deterministically."""
    if name not in BUILTINS:
        raise ValueError(f"unknown built-in workspace {name!r}; built-ins: {sorted(BUILTINS)}")
    spec = BUILTINS[name]
    rng = np.random.default_rng(spec.seed)
    occ, region, furniture, height = generate_layout(spec.size_m, spec.layout, rng)
    colours = paint.paint(occ, region, rng, furniture=furniture, furniture_height_m=height)
    ws = Workspace(
        name=name,
        occupancy=occ,
        region=colours.region,
        floor_rgb=colours.floor_rgb,
        ceiling_rgb=colours.ceiling_rgb,
        wall_rgb=colours.wall_rgb,
        goal=spec.goal,
        start_distance=spec.start_distance,
        origin=(0.0, 0.0),
        resolution=RESOLUTION_M,
        kind="builtin",
        source=f"services.sim.generate layout={spec.layout} size={spec.size_m[0]:g}x{spec.size_m[1]:g}m seed={spec.seed}",
        meta={"furniture": furniture, **colours.meta},
    )
    c = point_clearance_m(ws, *spec.goal)
    if c < GOAL_CLEARANCE_M:
        raise GenerationError(f"{name}: goal {spec.goal} has clearance {c:.2f} m < {GOAL_CLEARANCE_M} m")
    return ws


def suggest_goal(ws: Workspace) -> tuple[float, float]:
    """The free cell centre of largest clearance (metres); a helper for choosing goals by hand."""
    clear = clearance_m(ws.occupancy)
    r, c = np.unravel_index(int(np.argmax(clear)), clear.shape)
    return (ws.origin[0] + (c + 0.5) * RESOLUTION_M, ws.origin[1] + (r + 0.5) * RESOLUTION_M)


__all__ = ["BUILTINS", "BuiltinSpec", "GenerationError", "generate", "generate_layout", "suggest_goal"]
