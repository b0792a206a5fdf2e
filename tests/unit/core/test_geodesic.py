"""Dijkstra distance fields and continuous geodesic distances (services.core.geodesic)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.core import geodesic
from services.core.grid import FREE, OCCUPIED, cell_to_world
from tests.unit.worlds import from_ascii, make_workspace, rooms_world

S2 = math.sqrt(2.0) * 0.1


def bellman_ford(nodes: np.ndarray, seeds: dict) -> np.ndarray:
    """Brute force: relax every edge until nothing changes (same graph rules as Dijkstra)."""
    h, w = nodes.shape
    d = np.full((h, w), np.inf)
    for (r, c), v in seeds.items():
        d[r, c] = v
    changed = True
    while changed:
        changed = False
        for r in range(h):
            for c in range(w):
                if not nodes[r, c]:
                    continue
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        if dr == dc == 0:
                            continue
                        rr, cc = r + dr, c + dc
                        if not (0 <= rr < h and 0 <= cc < w and nodes[rr, cc]):
                            continue
                        if dr and dc and not (nodes[r + dr, c] and nodes[r, c + dc]):
                            continue
                        nd = d[rr, cc] + (S2 if dr and dc else 0.1)
                        if nd < d[r, c] - 1e-12:
                            d[r, c] = nd
                            changed = True
    return d


@pytest.mark.parametrize("seed", range(8))
def test_dijkstra_equals_bellman_ford_on_small_random_grids(seed):
    rng = np.random.default_rng(seed)
    nodes = rng.random((9, 12)) > 0.3
    free = np.argwhere(nodes)
    seeds = {tuple(free[i]): float(rng.random() * 0.1) for i in rng.choice(len(free), 2, replace=False)}
    got = geodesic.dijkstra(nodes, seeds)
    want = bellman_ford(nodes, seeds)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], atol=1e-9)


def test_straight_corridor_gives_known_distances():
    occ = np.ones((7, 40), dtype=np.uint8)
    occ[1:6, 1:39] = FREE  # 0.5 m wide: only the centre row (row 3) is traversable
    ws = make_workspace(occ, goal=(0.0, 0.0))
    gx, gy = cell_to_world(ws, 3, 5)
    ws.goal = (float(gx), float(gy))
    field = geodesic.compute_field(ws)
    for col in range(5, 37):
        assert field[3, col] == pytest.approx(0.1 * (col - 5), abs=1e-5)
    assert np.isinf(field[2]).all() and np.isinf(field[4]).all()  # inside the inflated zone


def test_diagonal_steps_cost_sqrt2_tenths_of_a_metre():
    occ = np.zeros((30, 30), dtype=np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    ws = make_workspace(occ, goal=(1.05, 1.05))  # centre of cell (10, 10)
    field = geodesic.compute_field(ws)
    for k in range(4, 15):
        assert field[10 + k, 10 + k] == pytest.approx(k * S2, abs=1e-5)
    assert field[10 + 7, 10 + 3] == pytest.approx(3 * S2 + 4 * 0.1, abs=0.02)  # near-goal seeds: any angle


def test_field_equals_bellman_ford_from_the_goal_seeds_in_a_furnished_room():
    ws = from_ascii(
        """
################
#..............#
#...##.........#
#...##....#....#
#.........#..G.#
#.........#....#
################
""",
        scale=2,
    )
    nodes = geodesic.traversable(ws)
    gr, gc = int(ws.goal[1] / 0.1), int(ws.goal[0] / 0.1)
    nodes[gr, gc] = True
    seeds = {}
    for r, c in np.argwhere(nodes):
        x, y = cell_to_world(ws, r, c)
        d = math.hypot(x - ws.goal[0], y - ws.goal[1])
        if (r, c) == (gr, gc) or d <= geodesic.SEED_M:  # the room is open around the goal
            seeds[(int(r), int(c))] = d
    want = bellman_ford(nodes, seeds)
    got = geodesic.compute_field(ws)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], atol=1e-5)


def test_no_corner_cutting_past_inflated_cells():
    nodes = np.array([[1, 0], [0, 1]], dtype=bool)
    d = geodesic.dijkstra(nodes, {(0, 0): 0.0})
    assert np.isinf(d[1, 1])


def test_a_sealed_room_is_unreachable():
    ws = from_ascii(
        """
##############
#......#.....#
#..G...#.....#
#......#.....#
##############
""",
        scale=3,
    )
    field = geodesic.compute_field(ws)
    right = ws.free.copy()
    right[:, : 8 * 3] = False
    assert np.isinf(field[right]).all()
    assert np.isfinite(field[geodesic.traversable(ws) & ~right]).all()


def test_goal_next_to_a_wall_is_still_reachable():
    occ = np.zeros((20, 20), dtype=np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    ws = make_workspace(occ, goal=(1.0, 0.12))  # 0.02 m from the south wall's face
    field = geodesic.compute_field(ws)
    assert np.isfinite(field[10, 10])
    d = geodesic.geodesic_distance(ws, field, [(1.0, 1.05)])[0]
    assert d == pytest.approx(0.93, abs=0.12)


def test_goal_on_an_occupied_cell_is_an_error():
    ws = rooms_world()
    ws.goal = (4.05, 3.05)  # the x = 4.0 m wall
    with pytest.raises(ValueError, match="non-free"):
        geodesic.compute_field(ws)


def test_continuous_distance_is_zero_at_the_goal_and_field_plus_offset_near_a_centre():
    ws = rooms_world()
    field = geodesic.distance_field(ws)
    assert geodesic.geodesic_distance(ws, field, [ws.goal])[0] == 0.0
    x, y = cell_to_world(ws, 30, 20)
    d = geodesic.geodesic_distance(ws, field, [(x + 0.02, y + 0.01, 45.0)])[0]
    assert field[30, 20] - 0.03 <= d <= field[30, 20] + math.hypot(0.02, 0.01) + 1e-6


def test_point_in_the_inflated_zone_uses_a_reachable_neighbour_within_0_2_m():
    ws = rooms_world()
    field = geodesic.distance_field(ws)
    near_wall = (3.89, 2.0)  # 0.11 m from the x = 4.0 m wall: its own cell is not a node
    d = geodesic.geodesic_distance(ws, field, [near_wall])[0]
    assert math.isfinite(d)
    inside_wall = geodesic.geodesic_distance(ws, field, [(0.02, 0.02)])[0]
    assert math.isinf(inside_wall)


def test_field_is_cached_in_memory_and_in_an_npz_directory(tmp_path):
    ws = rooms_world("cache-test")
    a = geodesic.distance_field(ws, cache_dir=tmp_path)
    assert geodesic.distance_field(ws, cache_dir=tmp_path) is a
    assert len(list(tmp_path.glob("geodesic-cache-test-*.npz"))) == 1
    geodesic._MEMO.clear()
    b = geodesic.distance_field(ws, cache_dir=tmp_path)
    np.testing.assert_array_equal(a, b)
    assert not b.flags.writeable


def test_changed_occupancy_is_not_served_from_the_cache():
    ws = rooms_world("cache-key")
    a = geodesic.distance_field(ws)
    ws2 = rooms_world("cache-key")
    ws2.occupancy[15:25, 40] = OCCUPIED  # close a door
    b = geodesic.distance_field(ws2)
    assert a is not b and not np.array_equal(a, b)


def test_dijkstra_reaches_every_open_cell_of_a_600_by_500_grid():
    occ = np.zeros((500, 600), dtype=np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    occ[100:400:50, 50:550] = OCCUPIED
    ws = make_workspace(occ, goal=(30.05, 27.55))
    field = geodesic.compute_field(ws)
    assert np.isfinite(field).sum() > 250_000
