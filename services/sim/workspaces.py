"""The workspace catalogue: built-in (generated) worlds and shipped ROS maps, by name.

- ``list_workspaces()`` -> ``[(name, "builtin" | "map"), ...]``: built-ins first, in rising size
  (apartment, office, house), then the shipped maps (``services/sim/workspaces/*.yaml``) by name.
- ``load_workspace(name_or_path)``: a built-in name, a shipped workspace name, or a path to a
  workspace yaml. Loads are cached per name (per resolved path for files), so every caller in a
  process shares one object: its arrays are made READ-ONLY to keep the cache honest (copy one
  before changing it).

Workspace yaml (all coordinates world frame, metres)::

    map: ../maps/willow_garage/map.yaml   # ROS map_server yaml, relative to this file
    crop: [x_min, y_min, x_max, y_max]    # optional; cells whose centres are inside are kept
    goal: [x, y]                          # in the kept free space, clearance >= 0.3 m
    start_distance: [min, max]            # geodesic metres
    paint_seed: 0                         # optional; seeds the colours
    rooms: {max_region_m2: 6.0}           # optional; overrides of maps.segment_rooms
    name: my_map                          # optional; defaults to the file's stem
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np
import yaml

from services.core.grid import Workspace
from services.sim import generate, maps

WORKSPACE_DIR = Path(__file__).resolve().parent / "workspaces"
"""Shipped workspace files, one ``<name>.yaml`` each."""

GOAL_CLEARANCE_M = 0.3
"""Least clearance (metres) of a workspace's goal from any non-free cell."""

_KEYS = {"map", "crop", "goal", "start_distance", "paint_seed", "rooms", "name"}


def _shipped() -> list[str]:
    return sorted(p.stem for p in WORKSPACE_DIR.glob("*.yaml"))


def list_workspaces() -> list[tuple[str, str]]:
    """Every known workspace as ``(name, kind)``, kind ``builtin`` or ``map``."""
    return [(n, "builtin") for n in generate.BUILTINS] + [(n, "map") for n in _shipped()]


def _freeze(ws: Workspace) -> Workspace:
    for arr in (ws.occupancy, ws.region, ws.floor_rgb, ws.ceiling_rgb, ws.wall_rgb, *ws.meta.values()):
        if isinstance(arr, np.ndarray):
            arr.flags.writeable = False
    return ws


def load_workspace_file(path: str | os.PathLike) -> Workspace:
    """Load a workspace yaml (see the module docstring); not cached."""
    path = Path(path).resolve()
    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a workspace file must be a yaml mapping")
    unknown = set(doc) - _KEYS
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown)}; known: {sorted(_KEYS)}")
    for key in ("map", "goal", "start_distance"):
        if key not in doc:
            raise ValueError(f"{path}: missing key {key!r}")
    goal = tuple(float(v) for v in doc["goal"])
    dmin, dmax = (float(v) for v in doc["start_distance"])
    if len(goal) != 2 or not 0 <= dmin < dmax:
        raise ValueError(f"{path}: goal must be [x, y] and start_distance [min, max] with 0 <= min < max")
    ws = maps.load_map(
        path.parent / doc["map"],
        name=str(doc.get("name", path.stem)),
        crop_box=doc.get("crop"),
        goal=goal,  # type: ignore[arg-type]
        start_distance=(dmin, dmax),
        seed=int(doc.get("paint_seed", 0)),
        rooms=doc.get("rooms"),
    )
    clear = maps.point_clearance_m(ws, *ws.goal)
    if clear < GOAL_CLEARANCE_M:
        raise ValueError(f"{path}: goal {ws.goal} has clearance {clear:.2f} m < {GOAL_CLEARANCE_M} m")
    return ws


@functools.lru_cache(maxsize=None)
def _load_cached(key: str) -> Workspace:
    if key in generate.BUILTINS:
        return _freeze(generate.generate(key))
    return _freeze(load_workspace_file(key))


def load_workspace(name_or_path: str) -> Workspace:
    """A workspace by built-in name, shipped name, or path to a workspace yaml (cached).

    Raises ``ValueError`` naming the known workspaces when ``name_or_path`` is none of these.
    """
    key = str(name_or_path)
    if key in generate.BUILTINS:
        return _load_cached(key)
    shipped = WORKSPACE_DIR / f"{key}.yaml"
    if os.sep not in key and "/" not in key and shipped.is_file():
        return _load_cached(str(shipped.resolve()))
    if key.endswith((".yaml", ".yml")) and Path(key).is_file():
        return _load_cached(str(Path(key).resolve()))
    known = ", ".join(n for n, _ in list_workspaces())
    raise ValueError(f"unknown workspace {key!r}; known workspaces: {known} (or a path to a workspace .yaml)")


def summary() -> list[dict]:
    """One row per workspace: grid size and free area (m, m^2), regions, goal, start range."""
    rows = []
    for name, kind in list_workspaces():
        ws = load_workspace(name)
        h, w = ws.shape
        rows.append({
            "name": name,
            "kind": kind,
            "size_m": (round(w * ws.resolution, 2), round(h * ws.resolution, 2)),
            "free_m2": round(float(ws.free.sum()) * ws.resolution**2, 1),
            "regions": int(len(ws.floor_rgb)),
            "goal": ws.goal,
            "start_distance": ws.start_distance,
        })
    return rows


if __name__ == "__main__":  # python -m services.sim.workspaces: the catalogue at a glance
    for row in summary():
        print("{name:15s} {kind:8s} {size_m[0]:5.1f} x {size_m[1]:5.1f} m  free {free_m2:6.1f} m^2  "
              "regions {regions:3d}  goal ({goal[0]:.2f}, {goal[1]:.2f})  start {start_distance}".format(**row))
