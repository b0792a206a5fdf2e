"""ROS map_server loading (services.sim.maps): orientation, origin, negate, thresholds, resampling,
cleaning and room segmentation, on tiny synthetic maps written into tmp_path."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.core.grid import FREE, OCCUPIED, UNKNOWN, Workspace, occupancy_at
from services.sim import maps

BLACK, GREY, WHITE = 0, 205, 254


def write_map(tmp_path, pixels, resolution=0.1, origin=(0.0, 0.0, 0.0), negate=0, occupied_thresh=0.65,
              free_thresh=0.196, mode="trinary", image="map.pgm"):
    """Write ``pixels`` (image row 0 = top, as in ROS) and a map.yaml; returns the yaml path."""
    img = np.asarray(pixels, dtype=np.uint8)
    assert cv2.imwrite(str(tmp_path / image), img)
    y = tmp_path / "map.yaml"
    y.write_text(
        f"image: {image}\nresolution: {resolution!r}\norigin: [{origin[0]!r}, {origin[1]!r}, {origin[2]!r}]\n"
        f"negate: {negate}\noccupied_thresh: {occupied_thresh!r}\nfree_thresh: {free_thresh!r}\nmode: {mode}\n"
    )
    return y


def as_workspace(occ, origin):
    h, w = occ.shape
    return Workspace("t", occ, np.full((h, w), -1, np.int16), np.zeros((1, 3), np.uint8), np.zeros((1, 3), np.uint8),
                     np.zeros((h, w, 3), np.uint8), goal=(0.0, 0.0), origin=origin)


def test_image_row_zero_lands_at_the_top_in_world_y(tmp_path):
    img = np.full((4, 3), WHITE)
    img[0, :] = BLACK  # top row of the picture
    occ, origin, _ = maps.load_occupancy(write_map(tmp_path, img))
    assert (occ[-1, :] == OCCUPIED).all()  # highest row index = highest y
    assert (occ[:-1, :] == FREE).all()
    ws = as_workspace(occ, origin)
    assert occupancy_at(ws, 0.15, 0.35) == OCCUPIED  # y in [0.3, 0.4): the top row
    assert occupancy_at(ws, 0.15, 0.05) == FREE


def test_origin_is_the_outer_corner_of_the_lower_left_pixel(tmp_path):
    img = np.full((3, 3), WHITE)
    img[-1, 0] = BLACK  # bottom-left pixel of the picture
    occ, origin, _ = maps.load_occupancy(write_map(tmp_path, img, origin=(2.0, -3.0, 0.0)))
    assert origin == (2.0, -3.0)
    ws = as_workspace(occ, origin)
    assert occupancy_at(ws, 2.05, -2.95) == OCCUPIED
    assert occupancy_at(ws, 2.15, -2.95) == FREE
    assert occupancy_at(ws, 1.95, -2.95) == UNKNOWN  # left of the origin: off the grid


def test_negate_flips_free_and_occupied(tmp_path):
    img = np.array([[0, 255]])
    plain, _, _ = maps.load_occupancy(write_map(tmp_path, img, negate=0))
    flipped, _, _ = maps.load_occupancy(write_map(tmp_path, img, negate=1))
    assert plain.tolist() == [[OCCUPIED, FREE]]
    assert flipped.tolist() == [[FREE, OCCUPIED]]


def test_thresholds_classify_with_strict_comparisons(tmp_path):
    # p = (255 - v) / 255; occupied iff p > occupied_thresh, free iff p < free_thresh
    occ_t, free_t = (255 - 89) / 255, (255 - 205) / 255  # exactly the p of v = 89 and v = 205
    img = np.array([[0, 88, 89, 90, 204, 205, 206, 254]])
    occ, _, _ = maps.load_occupancy(write_map(tmp_path, img, occupied_thresh=occ_t, free_thresh=free_t))
    assert occ[0].tolist() == [OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN, FREE, FREE]


def test_default_thresholds_read_map_saver_values(tmp_path):
    occ, _, _ = maps.load_occupancy(write_map(tmp_path, np.array([[BLACK, GREY, WHITE]])))
    assert occ[0].tolist() == [OCCUPIED, UNKNOWN, FREE]


def test_resampling_005_to_01_lets_occupied_win_over_unknown_over_free(tmp_path):
    # 4 x 4 pixels at 0.05 m -> 2 x 2 cells; picture rows are top first
    img = np.array([
        [WHITE, WHITE, GREY, WHITE],
        [WHITE, BLACK, WHITE, WHITE],   # top-left cell: one occupied pixel among free
        [WHITE, WHITE, GREY, BLACK],    # bottom-right cell: unknown and occupied
        [WHITE, WHITE, WHITE, GREY],
    ])
    occ, _, _ = maps.load_occupancy(write_map(tmp_path, img, resolution=0.05))
    assert occ.shape == (2, 2)
    assert occ[1, 0] == OCCUPIED   # top-left (row 1 = higher y)
    assert occ[1, 1] == UNKNOWN    # top-right: unknown + free
    assert occ[0, 0] == FREE       # bottom-left: all free
    assert occ[0, 1] == OCCUPIED   # bottom-right: occupied + unknown


def test_resampling_non_integer_factor_assigns_pixels_by_centre(tmp_path):
    # 0.03 m pixels: centres 0.015, 0.045, 0.075 | 0.105 .. 0.195 | 0.225 .. 0.285
    for px, cell in ((2, 0), (3, 1), (6, 1), (7, 2)):
        img = np.full((1, 10), WHITE)
        img[0, px] = BLACK
        occ, _, _ = maps.load_occupancy(write_map(tmp_path, img, resolution=0.03))
        assert occ.shape == (1, 3)
        assert np.flatnonzero(occ[0] == OCCUPIED).tolist() == [cell], px


def test_raw_mode_is_rejected_with_a_clear_error(tmp_path):
    with pytest.raises(maps.MapError, match="raw"):
        maps.load_occupancy(write_map(tmp_path, np.array([[WHITE]]), mode="raw"))


def test_colour_png_is_averaged_over_channels(tmp_path):
    img = np.zeros((1, 2, 3), np.uint8)
    img[0, 1] = (254, 254, 254)
    cv2.imwrite(str(tmp_path / "map.png"), img)
    y = write_map(tmp_path, np.array([[0]]), image="unused.pgm")
    y.write_text(y.read_text().replace("unused.pgm", "map.png"))
    occ, _, _ = maps.load_occupancy(y)
    assert occ[0].tolist() == [OCCUPIED, FREE]


def test_crop_keeps_cells_whose_centres_lie_in_the_box():
    occ = np.arange(100, dtype=np.uint8).reshape(10, 10) % 3
    out, origin = maps.crop(occ, (1.0, 2.0), (1.27, 2.05, 1.6, 2.5))
    # centres x = 1.05 + 0.1 c: 1.35, 1.45, 1.55 -> cols 3..5; y = 2.05 + 0.1 r: 2.05 .. 2.45 -> rows 0..4
    # (centres on the edge, y = 2.05 and 2.45, are kept)
    assert origin == pytest.approx((1.3, 2.0))
    assert np.array_equal(out, occ[0:5, 3:6])


def room_grid(h=60, w=100):
    occ = np.full((h, w), OCCUPIED, np.uint8)
    occ[1:-1, 1:-1] = FREE
    return occ


def test_keep_reachable_turns_sealed_rooms_and_streaks_unknown():
    occ = room_grid()
    occ[:, 60] = OCCUPIED              # wall: the east part (cols 61..98) is sealed off
    occ[20:40, 40:60] = FREE
    occ[30, 20:40] = OCCUPIED          # harmless furniture in the west
    out = maps.keep_reachable(occ)
    assert (out[1:-1, 61:-1] == UNKNOWN).all()   # the smaller, sealed part
    assert (out[1:-1, 1:60] != UNKNOWN).all()    # the west part, corners included
    assert maps.disk_components(out)[0] == 1


def test_keep_reachable_drops_pockets_behind_gaps_narrower_than_the_disk():
    occ = room_grid()
    occ[:, 50] = OCCUPIED
    occ[10:13, 50] = FREE              # a 0.3 m gap: the 0.36 m disk cannot pass
    out = maps.keep_reachable(occ)
    assert maps.disk_components(out)[0] == 1
    assert not maps.disk_fit(out)[:, 51:].any()   # the smaller east side holds no disk centre
    assert out[30, 80] == UNKNOWN
    assert maps.disk_fit(out)[30, 20]


def test_segment_rooms_cuts_at_a_door():
    occ = room_grid(42, 82)
    occ[:, 41] = OCCUPIED
    occ[16:25, 41] = FREE              # a 0.9 m door
    region = maps.segment_rooms(occ)
    assert set(np.unique(region[occ == FREE])) == {0, 1}
    assert region[20, 20] != region[20, 60]
    assert (region[occ != FREE] == -1).all()


def test_segment_rooms_gives_a_long_corridor_several_regions():
    occ = np.full((18, 252), OCCUPIED, np.uint8)
    occ[1:-1, 1:-1] = FREE             # 1.6 m x 25 m
    region = maps.segment_rooms(occ)
    assert len(np.unique(region[occ == FREE])) >= 3
    assert (region[occ == FREE] >= 0).all()


def test_load_map_records_and_ignores_origin_yaw(tmp_path):
    img = np.full((30, 30), WHITE)
    img[[0, -1], :] = BLACK
    img[:, [0, -1]] = BLACK
    ws = maps.load_map(write_map(tmp_path, img, origin=(1.0, 1.0, 0.5)), goal=(2.5, 2.5))
    assert ws.meta["origin_yaw_rad"] == 0.5
    assert ws.origin == (1.0, 1.0)
    assert occupancy_at(ws, 2.5, 2.5) == FREE
    assert ws.kind == "map"


def test_load_map_rejects_a_goal_outside_free_space(tmp_path):
    img = np.full((30, 30), WHITE)
    img[[0, -1], :] = BLACK
    img[:, [0, -1]] = BLACK
    with pytest.raises(maps.MapError, match="goal"):
        maps.load_map(write_map(tmp_path, img), goal=(0.05, 0.05))
