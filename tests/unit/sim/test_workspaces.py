"""The workspace catalogue (services.sim.workspaces): every built-in and shipped workspace."""

from __future__ import annotations

import hashlib
import heapq
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.core.grid import FREE, UNKNOWN, world_to_cell
from services.sim import maps, workspaces

ALL = workspaces.list_workspaces()
NAMES = [n for n, _ in ALL]
MAP_DIR = Path(workspaces.__file__).resolve().parent / "maps"


def geodesic_m(ws, start_rc) -> np.ndarray:
    """Dijkstra (8-connected, no corner cutting) over disk-fit cells, metres; a test-only check."""
    fit = maps.disk_fit(ws.occupancy)
    h, w = fit.shape
    d = np.full((h, w), np.inf)
    d[start_rc] = 0.0
    heap = [(0.0, *start_rc)]
    steps = [(dr, dc, math.hypot(dr, dc)) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    while heap:
        dd, r, c = heapq.heappop(heap)
        if dd > d[r, c]:
            continue
        for dr, dc, k in steps:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and fit[rr, cc] and fit[r, cc] and fit[rr, c] and dd + k < d[rr, cc]:
                d[rr, cc] = dd + k
                heapq.heappush(heap, (dd + k, rr, cc))
    return d * ws.resolution


@pytest.fixture(scope="module")
def loaded():
    return {n: workspaces.load_workspace(n) for n in NAMES}


def test_catalogue_lists_builtins_then_maps():
    assert ALL[:3] == [("apartment", "builtin"), ("office", "builtin"), ("house", "builtin")]
    assert {n for n, k in ALL if k == "map"} == {"intel_lab", "nav2_warehouse", "tb3_world", "willow_garage"}


@pytest.mark.parametrize("name", NAMES)
def test_workspace_loads_from_scratch_by_name(name):
    workspaces._load_cached.cache_clear()
    ws = workspaces.load_workspace(name)
    assert ws.name == name and ws.free.any()


def test_loads_are_cached_per_name():
    assert workspaces.load_workspace("office") is workspaces.load_workspace("office")


def test_cached_arrays_are_read_only(loaded):
    ws = loaded["apartment"]
    with pytest.raises(ValueError):
        ws.occupancy[0, 0] = FREE


def test_unknown_name_is_a_value_error_naming_the_known_workspaces():
    with pytest.raises(ValueError, match="willow_garage") as err:
        workspaces.load_workspace("atlantis")
    assert "apartment" in str(err.value)


def test_a_workspace_yaml_loads_by_path(loaded):
    path = workspaces.WORKSPACE_DIR / "tb3_world.yaml"
    ws = workspaces.load_workspace(str(path))
    assert np.array_equal(ws.occupancy, loaded["tb3_world"].occupancy)


def test_a_workspace_yaml_with_an_unknown_key_is_rejected(tmp_path):
    y = tmp_path / "bad.yaml"
    y.write_text((workspaces.WORKSPACE_DIR / "tb3_world.yaml").read_text() + "goals: [1, 2]\n")
    text = y.read_text().replace("../maps/", str(MAP_DIR) + "/")
    y.write_text(text)
    with pytest.raises(ValueError, match="goals"):
        workspaces.load_workspace(str(y))


@pytest.mark.parametrize("name", NAMES)
def test_goal_is_in_free_space_with_clearance(name, loaded):
    ws = loaded[name]
    assert maps.point_clearance_m(ws, *ws.goal) >= workspaces.GOAL_CLEARANCE_M


@pytest.mark.parametrize("name", NAMES)
def test_free_space_is_one_component_for_the_robot_disk(name, loaded):
    assert maps.disk_components(loaded[name].occupancy)[0] == 1


@pytest.mark.parametrize("name", NAMES)
def test_arrays_have_the_workspace_shapes(name, loaded):
    ws = loaded[name]
    h, w = ws.shape
    assert ws.occupancy.dtype == np.uint8 and set(np.unique(ws.occupancy)) <= {0, 1, 2}
    assert ws.region.shape == (h, w) and ws.region.dtype == np.int16
    assert ws.wall_rgb.shape == (h, w, 3) and ws.wall_rgb.dtype == np.uint8
    n = int(ws.region.max()) + 1
    assert ws.floor_rgb.shape == ws.ceiling_rgb.shape == (n, 3)
    assert (ws.region[ws.free] >= 0).all()
    assert ws.resolution == 0.1


@pytest.mark.parametrize("name", NAMES)
def test_start_distance_range_is_reachable_and_fits_fifty_moves(name, loaded):
    ws = loaded[name]
    r, c = world_to_cell(ws, *ws.goal)
    d = geodesic_m(ws, (int(r), int(c)))
    lo, hi = ws.start_distance
    assert np.isfinite(d).sum() == maps.disk_fit(ws.occupancy).sum()  # all disk cells reachable
    assert d[np.isfinite(d)].max() >= hi                               # the whole range is drawable
    assert ((d >= lo) & (d <= hi)).sum() > 500
    assert hi <= 0.6 * 50 * 0.5                                        # 50 moves of 0.5 m: room to spare


@pytest.mark.parametrize("name", ["intel_lab", "willow_garage", "nav2_warehouse", "tb3_world"])
def test_maps_are_cut_into_several_rooms(name, loaded):
    assert len(loaded[name].floor_rgb) >= 5


@pytest.mark.parametrize("name", ["intel_lab", "willow_garage", "nav2_warehouse"])
def test_big_maps_are_cropped_to_training_size(name, loaded):
    ws = loaded[name]
    h, w = ws.shape
    assert 15.0 <= w * ws.resolution <= 25.0 and 15.0 <= h * ws.resolution <= 25.0


def test_intel_laser_streaks_are_dropped(loaded):
    ws = loaded["intel_lab"]
    # every free cell lies within 0.45 m of a disk centre: no thin streaks remain
    fit = maps.disk_fit(ws.occupancy).astype(np.uint8)
    near = cv2.dilate(fit, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (11, 11))) > 0
    assert (near[ws.free]).all()
    assert (ws.occupancy == UNKNOWN).any()


@pytest.mark.parametrize("folder", sorted(p.name for p in MAP_DIR.iterdir() if p.is_dir()))
def test_shipped_map_images_match_their_source_sha256(folder):
    text = (MAP_DIR / folder / "SOURCE.md").read_text()
    image, digest = re.search(r"sha256 of `([^`]+)` \| `([0-9a-f]{64})`", text).groups()
    assert hashlib.sha256((MAP_DIR / folder / image).read_bytes()).hexdigest() == digest
