"""The workspace catalogue: built-in (generated) worlds and shipped ROS maps, by name.

- ``list_workspaces()`` -> ``[(name, "builtin" | "map"), ...]``: built-ins first, in rising size
  (apartment, office, house), then the shipped maps (``services/sim/workspaces/*.yaml``) by name.
- ``hosted_names(names_or_paths)``: the names they go by (a file: its stem), every file loaded
  and checked, as the demo does before it starts anything.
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

from services.core.grid import Workspace
from services.sim import generate, maps

WORKSPACE_DIR = Path(__file__).resolve().parent / "workspaces"
"""Shipped workspace files, one ``<name>.yaml`` each."""

GOAL_CLEARANCE_M = 0.3
"""Least clearance (metres) of a workspace's goal from any non-free cell."""

_KEYS = {"map", "crop", "goal", "start_distance", "paint_seed", "rooms", "name"}


class WorkspaceError(ValueError):
    """A workspace name that names none, or a workspace file that cannot be loaded: one sentence
    naming the file (as given, never the absolute path of a server's files) and the problem."""


def _numbers(doc: dict, key: str, n: int, path) -> tuple[float, ...]:
    """``doc[key]`` as ``n`` finite numbers, else WorkspaceError naming the key."""
    value = doc[key]
    ok = isinstance(value, list) and len(value) == n and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    if not ok:
        raise WorkspaceError(f"workspace file {maps.shown(path)}: {key} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _checked_name(value, from_field: bool, shown_path: str) -> str:
    """The workspace's name (its ``name:``, else the file's stem) if it can go into a key and a
    file name (``sim/{ws}/info``, ``models/{ws}/fpv.pt``), else WorkspaceError naming where it
    came from: a simulator could not host it under any other."""
    from protocol import keys

    where = "its name:" if from_field else "its file name's stem"
    try:
        return keys.check_param("workspace", value)
    except ValueError:
        raise WorkspaceError(f"workspace file {shown_path}: {where} {value!r} cannot name a workspace: use 1-64 letters, "
                             "digits, '_', '.' or '-' (no spaces)") from None


def check_starts(ws: Workspace, path=None) -> None:
    """Refuse a start-distance range that no start can meet: no cell where the robot fits lies
    that far (geodesic metres) from the goal."""
    from services.core import geodesic

    try:
        geodesic.StartSampler(ws, geodesic.distance_field(ws, cache_dir=None))
    except ValueError as exc:
        where = f"workspace file {maps.shown(path)}" if path is not None else f"workspace {ws.name!r}"
        raise WorkspaceError(f"{where}: start_distance {list(ws.start_distance)} cannot be met ({exc})") from None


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
    """Load a workspace yaml (see the module docstring); not cached. Raises ``WorkspaceError``
    (a ValueError) with one sentence for anything wrong in it or in its map."""
    given = path
    path = Path(path).resolve()
    try:
        doc = maps._yaml_file(path, "workspace file")
    except maps.MapError as exc:
        raise WorkspaceError(str(exc).replace(str(path), maps.shown(given))) from None
    name = maps.shown(given)
    if not isinstance(doc, dict):
        raise WorkspaceError(f"workspace file {name} is not a YAML mapping of map, goal, start_distance, ...")
    unknown = set(doc) - _KEYS
    if unknown:
        raise WorkspaceError(f"workspace file {name}: unknown key(s) {sorted(unknown)}; known: {sorted(_KEYS)}")
    missing = [k for k in ("map", "goal", "start_distance") if k not in doc]
    if missing:
        raise WorkspaceError(f"workspace file {name} lacks {', '.join(missing)}")
    goal = _numbers(doc, "goal", 2, given)
    dmin, dmax = _numbers(doc, "start_distance", 2, given)
    if not 0 <= dmin < dmax:
        raise WorkspaceError(f"workspace file {name}: start_distance must be [min, max] metres with 0 <= min < max, "
                             f"got {[dmin, dmax]}")
    crop = _numbers(doc, "crop", 4, given) if doc.get("crop") is not None else None
    seed = doc.get("paint_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise WorkspaceError(f"workspace file {name}: paint_seed must be a whole number >= 0, got {seed!r}")
    rooms = doc.get("rooms")
    if rooms is not None and not (isinstance(rooms, dict) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0 for v in rooms.values())):
        raise WorkspaceError(f"workspace file {name}: rooms must map segment_rooms settings to positive numbers, got {rooms!r}")
    if not isinstance(doc["map"], str) or not doc["map"]:
        raise WorkspaceError(f"workspace file {name}: map must be the path of a ROS map yaml, got {doc['map']!r}")
    ws_name = _checked_name(doc.get("name", path.stem), "name" in doc, name)
    try:
        ws = maps.load_map(
            path.parent / doc["map"],
            name=ws_name,
            crop_box=crop,
            goal=goal,  # type: ignore[arg-type]
            start_distance=(dmin, dmax),
            seed=seed,
            rooms=rooms,
        )
    except TypeError as exc:  # a rooms key segment_rooms does not take
        raise WorkspaceError(f"workspace file {name}: rooms: {exc}") from None
    except maps.MapError as exc:
        raise WorkspaceError(f"workspace file {name}: {exc}") from None
    clear = maps.point_clearance_m(ws, *ws.goal)
    if clear < GOAL_CLEARANCE_M:
        raise WorkspaceError(f"workspace file {name}: goal {list(ws.goal)} has clearance {clear:.2f} m, "
                             f"less than {GOAL_CLEARANCE_M} m")
    check_starts(ws, given)
    return ws


@functools.lru_cache(maxsize=None)
def _load_cached(key: str) -> Workspace:
    if key in generate.BUILTINS:
        return _freeze(generate.generate(key))
    return _freeze(load_workspace_file(key))


def load_workspace(name_or_path: str) -> Workspace:
    """A workspace by built-in name, shipped name, or path to a workspace yaml (cached).

    Raises ``WorkspaceError`` (a ValueError) naming the known workspaces when ``name_or_path`` is
    none of these, and saying what is wrong with a file that is one.
    """
    key = str(name_or_path)
    check_name(key)
    if key in generate.BUILTINS:
        return _load_cached(key)
    shipped = WORKSPACE_DIR / f"{key}.yaml"
    if os.sep not in key and "/" not in key and shipped.is_file():
        return _load_cached(str(shipped.resolve()))
    try:
        return _load_cached(str(Path(key).resolve()))
    except WorkspaceError as exc:  # the cache is keyed by the resolved path: say it as it was given
        raise WorkspaceError(str(exc).replace(maps.shown(Path(key).resolve()), key)) from None


def known_names() -> list[str]:
    """Every built-in and shipped workspace name."""
    return [n for n, _ in list_workspaces()]


def _did_you_mean(key: str) -> str:
    import difflib

    close = difflib.get_close_matches(key, known_names(), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_name(name_or_path: str) -> None:
    """Raise ``WorkspaceError`` unless ``name_or_path`` names a workspace (without loading it)."""
    key = str(name_or_path)
    if key in generate.BUILTINS or ("/" not in key and os.sep not in key and (WORKSPACE_DIR / f"{key}.yaml").is_file()):
        return
    if key.endswith((".yaml", ".yml")):
        if not Path(key).is_file():
            raise WorkspaceError(f"workspace file {key} does not exist")
        return
    raise WorkspaceError(f"unknown workspace {key!r}{_did_you_mean(key)}; known workspaces: {', '.join(known_names())} "
                         "(or the path of a workspace .yaml)")


def is_file(name_or_path: str) -> bool:
    """Does ``name_or_path`` name a workspace YAML file rather than a built-in or shipped workspace?"""
    key = str(name_or_path)
    return key.endswith((".yaml", ".yml")) and not (key in generate.BUILTINS or key in _shipped())


def hosted_names(workspaces: list[str]) -> list[str]:
    """The name each of ``workspaces`` (names, or workspace YAML files) is hosted, trained and
    reported under, in order, checked before anything starts: a name must be known; a file is
    loaded (whatever is wrong in it or in its map is one sentence) and goes by its stem (or its
    ``name:``), which must not be a built-in or shipped workspace's name unless it is that
    shipped file (their models would be taken for its own), nor the name of another workspace
    given. Raises ``WorkspaceError``."""
    names: dict[str, str] = {}
    for given in workspaces:
        check_name(given)
        name = load_workspace(given).name if is_file(given) else str(given)
        if is_file(given) and name in known_names() and Path(given).resolve() != (WORKSPACE_DIR / f"{name}.yaml").resolve():
            raise WorkspaceError(f"workspace file {given} would be named {name!r}, the name of a built-in or shipped "
                                 "workspace whose models it would share: rename the file")
        if name in names and names[name] == str(given):
            raise WorkspaceError(f"workspace {given} is given twice")
        if name in names:
            raise WorkspaceError(f"workspaces {names[name]} and {given} would both be named {name!r} (a workspace file "
                                 "goes by its stem): rename one of them")
        names[name] = str(given)
    return list(names)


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
