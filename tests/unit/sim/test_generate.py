"""The procedural built-ins (services.sim.generate) and their colouring (services.sim.paint)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.core.grid import FREE, OCCUPIED, RESOLUTION_M
from services.sim import generate, maps, paint

NAMES = list(generate.BUILTINS)


@pytest.fixture(scope="module")
def built():
    return {n: generate.generate(n) for n in NAMES}


def test_builtins_rise_in_size():
    areas = [generate.BUILTINS[n].size_m[0] * generate.BUILTINS[n].size_m[1] for n in NAMES]
    assert NAMES == ["apartment", "office", "house"]
    assert areas == sorted(areas)


@pytest.mark.parametrize("name", NAMES)
def test_generation_is_deterministic(name, built):
    again = generate.generate(name)
    ws = built[name]
    for field in ("occupancy", "region", "floor_rgb", "ceiling_rgb", "wall_rgb"):
        assert np.array_equal(getattr(ws, field), getattr(again, field)), field
    assert np.array_equal(ws.meta["furniture"], again.meta["furniture"])
    assert ws.goal == again.goal


@pytest.mark.parametrize("name", NAMES)
def test_generation_gives_the_named_builtin(name):
    ws = generate.generate(name)
    assert ws.name == name and ws.kind == "builtin"


@pytest.mark.parametrize("name", NAMES)
def test_grid_matches_the_specified_size(name, built):
    w, h = generate.BUILTINS[name].size_m
    assert built[name].shape == (round(h / RESOLUTION_M), round(w / RESOLUTION_M))
    assert built[name].kind == "builtin"


@pytest.mark.parametrize("name", NAMES)
def test_outer_walls_close_the_building(name, built):
    occ = built[name].occupancy
    assert (occ[:2, :] == OCCUPIED).all() and (occ[-2:, :] == OCCUPIED).all()
    assert (occ[:, :2] == OCCUPIED).all() and (occ[:, -2:] == OCCUPIED).all()


@pytest.mark.parametrize("name", NAMES)
def test_every_room_holds_the_robot_disk(name, built):
    ws = built[name]
    fit = maps.disk_fit(ws.occupancy)
    for r in range(len(ws.floor_rgb)):
        assert (fit & (ws.region == r)).any(), r


@pytest.mark.parametrize("name", NAMES)
def test_goal_is_free_with_clearance(name, built):
    assert maps.point_clearance_m(built[name], *built[name].goal) >= generate.GOAL_CLEARANCE_M


@pytest.mark.parametrize("name", NAMES)
def test_furniture_is_occupied_and_marked_as_furniture(name, built):
    ws = built[name]
    furn = ws.meta["furniture"]
    assert (furn >= 0).any()
    assert (ws.occupancy[furn >= 0] == OCCUPIED).all()
    assert (ws.meta["wall_feature"][furn >= 0] == paint.FEATURE_FURNITURE).all()


@pytest.mark.parametrize("name", NAMES)
def test_free_cells_all_have_a_room(name, built):
    ws = built[name]
    assert (ws.region[ws.free] >= 0).all()
    assert ws.region.max() == len(ws.floor_rgb) - 1 == len(ws.ceiling_rgb) - 1


def test_rooms_share_floor_colours_in_the_house(built):
    ws = built["house"]
    _, counts = np.unique(ws.floor_rgb, axis=0, return_counts=True)
    assert counts.max() >= 2


@pytest.mark.parametrize("name", NAMES)
def test_colours_come_from_the_small_palettes(name, built):
    ws = built[name]
    palette = {tuple(c) for c in paint.FLOOR_PALETTE}
    assert {tuple(c) for c in ws.floor_rgb} <= palette
    assert {tuple(c) for c in ws.ceiling_rgb} <= {tuple(c) for c in paint.CEILING_PALETTE}


@pytest.mark.parametrize("name", NAMES)
def test_neighbouring_rooms_look_different(name, built):
    ws = built[name]
    idx = np.stack([ws.meta["floor_palette_index"], ws.meta["wall_palette_index"]], 1)
    for a, b in paint.room_adjacency(ws.region):
        assert tuple(idx[a]) != tuple(idx[b]), (a, b)


@pytest.mark.parametrize("name", NAMES)
def test_walls_vary_along_their_length(name, built):
    ws = built[name]
    wall = (ws.occupancy == OCCUPIED) & (ws.meta["furniture"] < 0)
    surface = wall & (cv2.dilate(ws.free.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    for r in range(len(ws.floor_rgb)):
        colours = np.unique(ws.wall_rgb[surface & (ws.region == r)], axis=0)
        assert len(colours) >= 3, r  # paint and at least a poster and its frame
    feature = ws.meta["wall_feature"]
    for code in (paint.FEATURE_SEAM, paint.FEATURE_DOOR_FRAME, paint.FEATURE_POSTER):
        assert (feature == code).any(), code


def test_walls_take_the_room_of_their_nearest_free_cell():
    occ = np.full((10, 21), OCCUPIED, np.uint8)
    occ[1:-1, 1:10] = FREE
    occ[1:-1, 11:20] = FREE
    region = np.full(occ.shape, -1, np.int16)
    region[1:-1, 1:10] = 0
    region[1:-1, 11:20] = 1
    out = paint.paint(occ, region, np.random.default_rng(0))
    assert out.region[5, 0] == 0 and out.region[5, 20] == 1
    assert out.region[0, 3] == 0 and out.region[0, 17] == 1


def test_paint_is_seeded_by_the_generator_passed_in():
    occ, region, furn, height = generate.generate_layout((10.0, 6.0), "flat", np.random.default_rng(5))
    a = paint.paint(occ, region, np.random.default_rng(1), furn, height)
    b = paint.paint(occ, region, np.random.default_rng(1), furn, height)
    c = paint.paint(occ, region, np.random.default_rng(2), furn, height)
    assert np.array_equal(a.wall_rgb, b.wall_rgb) and np.array_equal(a.floor_rgb, b.floor_rgb)
    assert not np.array_equal(a.wall_rgb, c.wall_rgb)


def test_other_seeds_make_valid_layouts():
    # the generator's constraints hold beyond the three shipped seeds
    for seed in range(8):
        for size, layout in (((10.0, 6.0), "flat"), ((16.0, 10.0), "office"), ((20.0, 12.0), "house")):
            occ, region, _, _ = generate.generate_layout(size, layout, np.random.default_rng(seed))
            assert maps.disk_components(occ)[0] == 1, (seed, layout)
            assert (region[occ == FREE] >= 0).all()


def test_unknown_builtin_name_is_a_value_error():
    with pytest.raises(ValueError, match="apartment"):
        generate.generate("castle")
