"""Episode state without transport (services.sim.episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from services.core import geodesic, motion
from services.sim.episodes import (
    EpisodeFinished,
    EpisodeNotFound,
    EpisodeTable,
    InvalidRequest,
    TableFull,
)
from tests.unit.worlds import rooms_world

WS = rooms_world()
FIELD = geodesic.distance_field(WS)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _run(table: EpisodeTable, seed: int, actions_per_step) -> list:
    eps = table.reset(len(actions_per_step[0]), seed, step_limit=50)
    ids = [e.id for e in eps]
    out = [[tuple(e.start) for e in eps]]
    for acts in actions_per_step:
        live = [i for i in ids if not table.get(i).done]
        res = table.step(live, [acts[ids.index(i)] for i in live])
        out.append([(r.id, r.pose, r.collided, r.done, r.success, r.steps, r.path_length_m) for r in res])
    return out


def test_two_episodes_with_the_same_seed_give_identical_results_step_by_step():
    rng = np.random.default_rng(0)
    plan = rng.integers(0, 13, size=(30, 4))
    plan[::3] = 0  # plenty of theta_o, the only random draws after the start
    a = _run(EpisodeTable(WS, FIELD), 42, plan)
    b = _run(EpisodeTable(WS, FIELD), 42, plan)
    assert a == b


def test_different_seeds_give_different_starts():
    t = EpisodeTable(WS, FIELD)
    a = t.reset(3, 1, 50)
    b = t.reset(3, 2, 50)
    assert not np.array_equal(np.stack([e.start for e in a]), np.stack([e.start for e in b]))


def test_episode_ids_name_seed_and_index_and_starts_do_not_depend_on_batch_size():
    small = EpisodeTable(WS, FIELD).reset(2, 7, 50)
    large = EpisodeTable(WS, FIELD).reset(5, 7, 50)
    assert [e.id for e in small] == ["7-0", "7-1"]
    np.testing.assert_array_equal(small[1].start, large[1].start)


def test_random_starts_fit_and_lie_in_the_workspace_start_range():
    eps = EpisodeTable(WS, FIELD).reset(50, 3, 50)
    starts = np.stack([e.start for e in eps])
    assert motion.disk_fits(WS, starts[:, 0], starts[:, 1]).all()
    lo, hi = WS.start_distance
    d = np.array([e.start_distance_m for e in eps])
    assert ((d >= lo) & (d <= hi)).all()


def test_stepping_an_unknown_episode_raises_episode_not_found():
    t = EpisodeTable(WS, FIELD)
    t.reset(1, 0, 50)
    with pytest.raises(EpisodeNotFound):
        t.step(["nope"], [1])


def test_stepping_a_finished_episode_raises_episode_finished():
    t = EpisodeTable(WS, FIELD)
    (e,) = t.reset(1, 0, step_limit=2)
    t.step([e.id], [1])
    (r,) = t.step([e.id], [1])
    assert r.done and r.steps == 2
    with pytest.raises(EpisodeFinished):
        t.step([e.id], [1])


def test_reaching_the_goal_ends_the_episode_with_success():
    gx, gy = WS.goal
    t = EpisodeTable(WS, FIELD)
    (e,) = t.reset(1, 0, 50, start=(gx - 0.5, gy, 0.0))
    (r,) = t.step([e.id], [1])
    assert r.success and r.done and r.steps == 1 and not r.collided
    assert r.path_length_m == pytest.approx(0.5)
    rec = t.records([e.id])[0]
    assert rec["success"] and rec["final_distance_m"] <= 0.25
    assert rec["shortest_path_m"] == pytest.approx(0.5, abs=0.05)


def test_path_length_adds_the_moves_and_collisions_are_counted():
    t = EpisodeTable(WS, FIELD)
    (e,) = t.reset(1, 0, 50, start=(0.5, 0.5, 180.0))  # facing the west wall
    (r,) = t.step([e.id], [1])
    assert r.collided and r.collisions == 1 and r.path_length_m < 0.5
    (r2,) = t.step([e.id], [7])  # turn around: open floor
    assert not r2.collided and r2.path_length_m == pytest.approx(r.path_length_m + 0.5)


def test_a_bad_request_moves_nothing():
    t = EpisodeTable(WS, FIELD)
    a, b = t.reset(2, 0, 50)
    before = a.pose.copy()
    with pytest.raises(InvalidRequest):
        t.step([a.id, b.id], [1, 13])
    with pytest.raises(InvalidRequest):
        t.step([a.id, a.id], [1, 1])
    with pytest.raises(EpisodeNotFound):
        t.step([a.id, "x"], [1, 1])
    np.testing.assert_array_equal(a.pose, before)
    assert a.steps == 0


def test_a_start_where_the_disk_does_not_fit_is_refused():
    with pytest.raises(InvalidRequest):
        EpisodeTable(WS, FIELD).reset(1, 0, 50, start=(4.05, 3.0, 0.0))


def test_the_cap_drops_finished_episodes_first_then_the_least_recently_stepped():
    t = EpisodeTable(WS, FIELD, max_live=4, clock=FakeClock())
    (done,) = t.reset(1, 1, step_limit=1)
    t.step([done.id], [1])  # finished
    t.reset(1, 4, 50)
    t.reset(2, 2, 50)
    t.step(["4-0"], [1])  # touched recently
    t.reset(2, 3, 50)  # needs two slots: the finished 1-0, then the least recently stepped, 2-0
    assert set(t.episodes) == {"2-1", "4-0", "3-0", "3-1"}
    with pytest.raises(TableFull):
        t.reset(5, 9, 50)


def test_finished_episodes_are_dropped_after_the_keep_time():
    clock = FakeClock()
    t = EpisodeTable(WS, FIELD, keep_finished_s=60.0, clock=clock)
    (e,) = t.reset(1, 0, step_limit=1)
    t.step([e.id], [1])
    clock.t = 30.0
    assert t.purge() == 0 and e.id in t
    clock.t = 61.0
    assert t.purge() == 1
    with pytest.raises(EpisodeNotFound):
        t.get(e.id)


def test_resetting_an_existing_id_replaces_the_episode():
    t = EpisodeTable(WS, FIELD)
    (a,) = t.reset(1, 5, 50)
    t.step([a.id], [1])
    (b,) = t.reset(1, 5, 50)
    assert t.get("5-0") is b and b.steps == 0 and len(t) == 1


def test_a_step_reports_the_safe_mask_at_the_new_pose():
    t = EpisodeTable(WS, FIELD)
    eps = t.reset(8, 11, 50)
    res = t.step([e.id for e in eps], [1] * 8)
    for e, r in zip(eps, res):
        assert r.safe == tuple(motion.safe_mask(WS, e.pose)[0].tolist())


def test_a_tag_namespaces_ids_without_changing_the_trajectory():
    table = EpisodeTable(WS, FIELD)
    plain = table.reset(1, seed=9, step_limit=5)[0]
    tagged = table.reset(1, seed=9, step_limit=5, tag="eval.oracle")[0]
    assert (plain.id, tagged.id) == ("9-0", "eval.oracle-9-0")
    assert np.array_equal(plain.start, tagged.start)
    assert "9-0" in table and "eval.oracle-9-0" in table
