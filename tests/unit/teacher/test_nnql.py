"""Nearest-neighbour Q-learning and the rank targets (services/teacher/nnql.py, ranks.py; docs/design.md §5)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from protocol.actions import NUM_ACTIONS, Action
from services.teacher import nnql
from services.teacher.nnql import NNQL, NNQLConfig, NNQLError
from services.teacher.ranks import best_safe_action, rank_targets, safe_ranks


def copy_of(table: NNQL) -> NNQL:
    return NNQL.from_arrays(table.centres, table.q, table.counts, table.config)


def mask(*actions: int) -> np.ndarray:
    m = np.zeros(NUM_ACTIONS, bool)
    m[list(actions)] = True
    return m


# -- tabular MDPs whose states are one-hot vectors: every pair is sqrt(2) > h apart --------------

def train(table: NNQL, embed: np.ndarray, safe_of, step, goal: int, rng: np.random.Generator,
          episodes: int, epsilon: float = 0.3, max_steps: int = 40) -> None:
    """Epsilon-greedy episodes from random starts; reward 1 on reaching the goal, else 0.

    A sparse reward (not docs/design.md §5's geodesic progress) so that only bootstrapping through gamma
    can carry the goal back along the chain: a greedy-on-reward policy would not pass.
    """
    starts = [s for s in range(len(embed)) if s != goal]
    for _ in range(episodes):
        s = int(rng.choice(starts))
        for _ in range(max_steps):
            safe = safe_of(s)
            if rng.random() < epsilon:
                a = int(rng.choice(np.flatnonzero(safe)))
            else:
                a = int(table.greedy(embed[s][None], safe[None])[0])
            s2 = step(s, a)
            done = s2 == goal
            table.update(embed[s][None], [a], [float(done)], embed[s2][None], safe_of(s2)[None], [done])
            if done:
                break
            s = s2


LEFT, RIGHT = int(Action.TURN_180), int(Action.TURN_0)
CHAIN = 8  # states 0..7 on a line, the goal at 7


def chain_safe(s: int) -> np.ndarray:
    return mask(RIGHT) if s == 0 else mask(LEFT, RIGHT)  # a wall left of state 0


def chain_step(s: int, a: int) -> int:
    return s + 1 if a == RIGHT else s - 1


def train_chain(seed: int) -> NNQL:
    table = NNQL(NNQLConfig(dim=CHAIN, alpha=0.5))
    train(table, np.eye(CHAIN, dtype=np.float32), chain_safe, chain_step, CHAIN - 1,
          np.random.default_rng(seed), episodes=150)
    return table


def test_chain_converges_to_the_optimal_greedy_policy():
    table = train_chain(seed=0)
    states = np.eye(CHAIN, dtype=np.float32)[:-1]
    safe = np.stack([chain_safe(s) for s in range(CHAIN - 1)])
    np.testing.assert_array_equal(table.greedy(states, safe), [RIGHT] * (CHAIN - 1))
    # One centre per state (they are farther apart than h) but the goal, which is only ever a next state.
    assert table.n_centres == CHAIN - 1


def test_same_seed_same_table():
    a, b = train_chain(seed=3), train_chain(seed=3)
    np.testing.assert_array_equal(a.centres, b.centres)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.counts, b.counts)


def test_grid_converges_to_a_shortest_path_policy():
    side = 4
    goal = side * side - 1  # the corner (3, 3); state s is the cell (s // side, s % side)
    moves = {int(Action.TURN_0): (0, 1), int(Action.TURN_90): (1, 0),
             int(Action.TURN_180): (0, -1), int(Action.TURN_270): (-1, 0)}

    def safe_of(s: int) -> np.ndarray:
        r, c = divmod(s, side)
        return mask(*[a for a, (dr, dc) in moves.items() if 0 <= r + dr < side and 0 <= c + dc < side])

    def step(s: int, a: int) -> int:
        r, c = divmod(s, side)
        dr, dc = moves[a]
        return (r + dr) * side + c + dc

    table = NNQL(NNQLConfig(dim=side * side, alpha=0.5))
    embed = np.eye(side * side, dtype=np.float32)
    train(table, embed, safe_of, step, goal, np.random.default_rng(1), episodes=400)
    for s in range(goal):
        a = int(table.greedy(embed[s][None], safe_of(s)[None])[0])
        r, c = divmod(step(s, a), side)
        r0, c0 = divmod(s, side)
        assert (side - 1 - r) + (side - 1 - c) == (side - 1 - r0) + (side - 1 - c0) - 1, (s, a)


# -- centres ------------------------------------------------------------------------------------

def one_centre(init: str = "neighbours") -> NNQL:
    q = np.arange(NUM_ACTIONS, dtype=np.float32)[None]
    return NNQL.from_arrays(np.zeros((1, 4), np.float32), q, config=NNQLConfig(dim=4, init=init))


def test_a_new_centre_appears_only_beyond_h():
    h = NNQLConfig().h
    table = one_centre()
    near = table.add_centres(np.array([[0.9 * h, 0, 0, 0]], np.float32))
    assert table.n_centres == 1 and not near.added[0]
    far = table.add_centres(np.array([[0, 1.1 * h, 0, 0]], np.float32))
    assert table.n_centres == 2 and far.added[0]
    assert far.index[0, 0] == 1 and far.distance[0, 0] == 0  # it answers for itself


def test_a_batch_skips_a_state_within_h_of_an_earlier_one_of_the_batch():
    h = NNQLConfig().h
    table = one_centre()
    first = np.array([0, 0, 2 * h, 0], np.float32)
    answer = table.add_centres(np.stack([first, first + np.array([0, 0, 0, 0.5 * h], np.float32)]))
    np.testing.assert_array_equal(answer.added, [True, False])
    assert table.n_centres == 2


@pytest.mark.parametrize("init", ["neighbours", "zero"])
def test_a_new_centre_starts_from_its_neighbours_vote_or_zero(init):
    table = one_centre(init)
    table.add_centres(np.array([[1.0, 0, 0, 0]], np.float32))
    expected = table.q[0] if init == "neighbours" else np.zeros(NUM_ACTIONS)
    np.testing.assert_array_equal(table.q[1], expected)
    assert table.counts[1] == 0


@pytest.mark.parametrize("chunk", [256, 3])
def test_a_batch_of_insertions_equals_insertions_one_at_a_time(monkeypatch, chunk):
    monkeypatch.setattr(nnql, "_INSERT_CHUNK", chunk)
    rng = np.random.default_rng(5)
    cfg = NNQLConfig(dim=4, h=0.3)
    start = NNQL.from_arrays(rng.random((5, 4), dtype=np.float32),
                             rng.standard_normal((5, NUM_ACTIONS)).astype(np.float32), config=cfg)
    seeds = rng.random((12, 4), dtype=np.float32)
    states = np.concatenate([seeds, seeds + 0.05, start.centres[:3] + 0.1,  # near-duplicates of both kinds
                             rng.random((20, 4), dtype=np.float32)])
    states = states[rng.permutation(len(states))]
    batch, single = copy_of(start), copy_of(start)
    added = batch.add_centres(states).added
    for s in states:
        single.add_centres(s[None])
    assert 5 < batch.n_centres < 5 + len(states)  # some inserted, some screened out
    assert added.sum() == batch.n_centres - 5
    np.testing.assert_array_equal(batch.centres, single.centres)
    np.testing.assert_allclose(batch.q, single.q, rtol=1e-6)  # bit-equal here; allow rounding elsewhere


# -- the kernel vote ----------------------------------------------------------------------------

def hand_table(**cfg) -> NNQL:
    """Centres at (0, 0), (0.2, 0), (0.2, 0.2); Q of action 0 is 3, 6, 9; h = 0.1 so 2 h^2 = 0.02."""
    q = np.zeros((3, NUM_ACTIONS), np.float32)
    q[:, 0] = [3, 6, 9]
    centres = np.array([[0, 0], [0.2, 0], [0.2, 0.2]], np.float32)
    return NNQL.from_arrays(centres, q, config=NNQLConfig(dim=2, h=0.1, **cfg))


def test_the_gaussian_vote_matches_a_hand_computation():
    nb = hand_table(k=4).query(np.zeros((1, 2), np.float32))
    np.testing.assert_array_equal(nb.index, [[0, 1, 2]])  # k' = min(k, 3 centres), nearest first
    np.testing.assert_allclose(nb.distance, [[0, 0.2, math.sqrt(0.08)]], rtol=1e-6)
    # d^2 / (2 h^2) = 0, 0.04 / 0.02 = 2, 0.08 / 0.02 = 4
    z = 1 + math.exp(-2) + math.exp(-4)
    np.testing.assert_allclose(nb.weight, [[1 / z, math.exp(-2) / z, math.exp(-4) / z]], rtol=1e-6)
    q = hand_table(k=4).q_values(np.zeros((1, 2), np.float32))
    np.testing.assert_allclose(q[0, 0], (3 + 6 * math.exp(-2) + 9 * math.exp(-4)) / z, rtol=1e-6)
    np.testing.assert_array_equal(q[0, 1:], 0)


def test_only_the_k_nearest_vote():
    q = hand_table(k=2).q_values(np.zeros((1, 2), np.float32))
    np.testing.assert_allclose(q[0, 0], (3 + 6 * math.exp(-2)) / (1 + math.exp(-2)), rtol=1e-6)


def test_the_uniform_kernel_averages():
    q = hand_table(k=3, kernel="uniform").q_values(np.zeros((1, 2), np.float32))
    np.testing.assert_allclose(q[0, 0], 6.0, rtol=1e-6)


def test_a_state_far_from_every_centre_is_still_answered_by_its_nearest():
    nb = hand_table(k=3).query(np.array([[50.0, 0]], np.float32))  # exp(-d^2 / 2h^2) underflows
    np.testing.assert_allclose(nb.weight.sum(axis=1), 1.0, rtol=1e-6)
    assert np.argmax(nb.weight[0]) == 0


def test_an_empty_table_answers_zeros_and_the_first_safe_action():
    table = NNQL(NNQLConfig(dim=3))
    states = np.ones((2, 3), np.float32)
    assert table.query(states).index.shape == (2, 0)
    np.testing.assert_array_equal(table.q_values(states), np.zeros((2, NUM_ACTIONS)))
    np.testing.assert_array_equal(table.greedy(states, np.stack([mask(4, 9), mask()])), [4, 0])


# -- updates ------------------------------------------------------------------------------------

def separated_table(seed: int) -> tuple[NNQL, np.ndarray]:
    """8 centres at 2 x the one-hot vectors, k = 1: each state is answered by its own centre alone."""
    rng = np.random.default_rng(seed)
    centres = 2 * np.eye(8, dtype=np.float32)
    table = NNQL.from_arrays(centres, rng.standard_normal((8, NUM_ACTIONS)).astype(np.float32),
                             config=NNQLConfig(dim=8, k=1))
    return table, centres


def test_a_batch_update_equals_the_same_updates_one_at_a_time_on_disjoint_centres():
    table, centres = separated_table(0)
    rng = np.random.default_rng(1)
    states, next_states = centres[:4], centres[4:]  # no next state is updated in the batch
    actions = rng.integers(0, NUM_ACTIONS, 4)
    rewards = rng.standard_normal(4)
    next_safe = rng.random((4, NUM_ACTIONS)) < 0.5
    next_safe[2] = False  # no safe action: bootstraps 0
    terminal = np.array([False, True, False, False])
    batch, single = copy_of(table), copy_of(table)
    td_batch = batch.update(states, actions, rewards, next_states, next_safe, terminal)
    tds = [single.update(states[i:i + 1], actions[i:i + 1], rewards[i:i + 1], next_states[i:i + 1],
                         next_safe[i:i + 1], terminal[i:i + 1]) for i in range(4)]
    np.testing.assert_array_equal(batch.q, single.q)
    np.testing.assert_array_equal(batch.counts, single.counts)
    assert td_batch == pytest.approx(np.mean(tds), rel=1e-12)
    assert batch.n_centres == 8


def test_the_update_bootstraps_from_the_best_safe_next_action_unless_terminal():
    table, centres = separated_table(2)
    alpha, gamma = table.config.alpha, table.config.gamma
    q0 = table.q.copy()
    safe = mask(3, 5)
    cases = [(False, safe, float(q0[1, [3, 5]].max())), (True, safe, 0.0), (False, mask(), 0.0)]
    for terminal, next_safe, bootstrap in cases:
        t = copy_of(table)
        t.update(centres[:1], [7], [0.5], centres[1:2], next_safe[None], [terminal])
        expected = q0[0, 7] + alpha * (0.5 + gamma * bootstrap - q0[0, 7])
        assert t.q[0, 7] == pytest.approx(expected, rel=1e-6)
        changed = t.q != q0
        changed[0, 7] = False
        assert not changed.any()  # only Q(s, a) moved


def test_a_batch_sums_increments_computed_from_the_table_before_it():
    table, centres = separated_table(3)
    alpha, gamma = table.config.alpha, table.config.gamma
    q0 = table.q.copy()
    safe = np.stack([mask(2), mask(2)])
    # Both transitions update Q(centre 0, action 2); the second bootstraps from centre 0 too.
    table.update(centres[[0, 0]], [2, 2], [1.0, 0.0], centres[[1, 0]], safe, [False, False])
    td1 = 1.0 + gamma * q0[1, 2] - q0[0, 2]
    td2 = 0.0 + gamma * q0[0, 2] - q0[0, 2]
    assert table.q[0, 2] == pytest.approx(q0[0, 2] + alpha * (td1 + td2), rel=1e-6)
    assert table.counts[0] == 2


def test_the_update_weights_the_increment_by_each_answering_centre():
    table = hand_table(k=3)
    q0, alpha = table.q.copy(), table.config.alpha
    s = np.zeros((1, 2), np.float32)
    w = table.query(s).weight[0]
    q_sa = float(w @ q0[:, 0])
    table.update(s, [0], [10.0], s, mask(0)[None], [True])
    np.testing.assert_allclose(table.q[:, 0], q0[:, 0] + alpha * w * (10.0 - q_sa), rtol=1e-6)
    np.testing.assert_array_equal(table.counts, [1, 1, 1])


def test_the_update_inserts_states_but_not_next_states():
    table = one_centre()
    table.update(np.array([[0, 5.0, 0, 0]], np.float32), [1], [0.0], np.array([[0, 0, 5.0, 0]], np.float32),
                 mask(1)[None], [False])
    assert table.n_centres == 2
    np.testing.assert_array_equal(table.centres[1], [0, 5, 0, 0])


# -- files --------------------------------------------------------------------------------------

def trained_table() -> NNQL:
    rng = np.random.default_rng(7)
    table = NNQL(NNQLConfig(dim=6, h=0.25, k=3))
    states = rng.random((30, 6), dtype=np.float32)
    table.update(states, rng.integers(0, NUM_ACTIONS, 30), rng.standard_normal(30),
                 rng.random((30, 6), dtype=np.float32), rng.random((30, NUM_ACTIONS)) < 0.7, rng.random(30) < 0.1)
    return table


META = {"workspace": "apartment", "embedding": "fpv-lmd-2026", "seed": 7, "episodes": 12, "transitions": 30}


def test_save_and_load_round_trip_exactly(tmp_path):
    table = trained_table()
    path = tmp_path / "teacher.npz"
    table.save(path, META)
    loaded, meta = NNQL.load(path)
    for name in ("centres", "q", "counts"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(table, name))
        assert getattr(loaded, name).dtype == getattr(table, name).dtype
    assert loaded.config == table.config
    assert meta == META
    assert os.listdir(tmp_path) == ["teacher.npz"]  # no temp file left beside it


def test_a_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "teacher.npz"
    old = trained_table()
    old.save(path, META)
    before = path.read_bytes()

    def half_written(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise OSError("No space left on device")

    monkeypatch.setattr(np, "savez", half_written)
    with pytest.raises(NNQLError, match="could not write"):
        NNQL(NNQLConfig(dim=6)).save(path, {})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["teacher.npz"]


def test_unserialisable_meta_is_refused_before_writing(tmp_path):
    with pytest.raises(NNQLError, match="JSON"):
        trained_table().save(tmp_path / "t.npz", {"seed": object()})
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("kind", ["missing", "garbage", "truncated", "foreign_npz", "npy", "bad_config"])
def test_loading_a_corrupt_or_foreign_file_raises_a_named_error(tmp_path, kind):
    path = tmp_path / "teacher.npz"
    if kind == "garbage":
        path.write_bytes(b"this is not an archive")
    elif kind == "truncated":
        trained_table().save(path, META)
        path.write_bytes(path.read_bytes()[:500])
    elif kind == "foreign_npz":
        np.savez(path, x=np.zeros(3))
    elif kind == "npy":
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    elif kind == "bad_config":
        with open(path, "wb") as f:
            np.savez(f, format_version=np.array(nnql.FORMAT), config=np.array('{"h": -1}'), meta=np.array("{}"),
                     centres=np.zeros((0, 600), np.float32), q=np.zeros((0, 13), np.float32), counts=np.zeros(0))
    with pytest.raises(NNQLError):
        NNQL.load(path)


# -- ranks and targets --------------------------------------------------------------------------

def test_ranks_and_targets_by_hand():
    q = np.zeros((2, NUM_ACTIONS), np.float32)
    q[0, :5] = [0.5, 0.9, 2.0, 0.9, 0.3]
    safe = np.stack([mask(0, 1, 3, 4), mask()])  # action 2 has the highest Q but is unsafe
    ranks = safe_ranks(q, safe)
    assert ranks.dtype == np.int16
    np.testing.assert_array_equal(ranks[0, :5], [3, 1, 0, 2, 4])  # 1 and 3 tie at 0.9: the lower index first
    np.testing.assert_array_equal(ranks[0, 5:], 0)
    np.testing.assert_array_equal(ranks[1], 0)
    targets = rank_targets(ranks)
    assert targets.dtype == np.float32
    # 1/3, 1, 1/2, 1/4 over 1 + 1/2 + 1/3 + 1/4 = 25/12
    np.testing.assert_allclose(targets[0, :5], [4 / 25, 12 / 25, 0, 6 / 25, 3 / 25], rtol=1e-6)
    np.testing.assert_array_equal(targets[1], 0)
    np.testing.assert_array_equal(best_safe_action(q, safe), [1, 0])


def test_unsafe_actions_rank_0_and_weigh_0_and_targets_sum_to_1():
    rng = np.random.default_rng(0)
    q = rng.integers(-2, 3, (200, NUM_ACTIONS)).astype(np.float32)  # many ties
    safe = rng.random((200, NUM_ACTIONS)) < 0.5
    safe[0] = False
    ranks, targets = safe_ranks(q, safe), rank_targets(safe_ranks(q, safe))
    np.testing.assert_array_equal(ranks[~safe], 0)
    np.testing.assert_array_equal(targets[~safe], 0)
    for r, s in zip(ranks, safe):
        np.testing.assert_array_equal(np.sort(r[s]), np.arange(1, s.sum() + 1))
    any_safe = safe.any(axis=1)
    np.testing.assert_allclose(targets[any_safe].sum(axis=1), 1.0, rtol=1e-6)
    best = best_safe_action(q, safe)
    np.testing.assert_array_equal(ranks[any_safe, best[any_safe]], 1)


# -- scale --------------------------------------------------------------------------------------

def test_a_chunked_query_equals_an_unchunked_one(monkeypatch):
    rng = np.random.default_rng(4)
    table = NNQL.from_arrays(rng.random((50, 8), dtype=np.float32), np.zeros((50, NUM_ACTIONS), np.float32),
                             config=NNQLConfig(dim=8))
    states = rng.random((9, 8), dtype=np.float32)
    whole = table.query(states)
    monkeypatch.setattr(nnql, "_CHUNK_BYTES", 64)  # 16 centres and 1 state per step
    chunked = table.query(states)
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)


def test_query_at_100k_centres_returns_the_true_nearest():
    rng = np.random.default_rng(0)
    scale = np.float32(0.02)  # uniform in [0, 0.02)^600: norms ~0.28, near production's ~0.35
    centres = rng.random((100_000, 600), dtype=np.float32) * scale
    table = NNQL.from_arrays(centres, np.zeros((len(centres), NUM_ACTIONS), np.float32), config=NNQLConfig())
    near = centres[rng.integers(0, len(centres), 6)] + rng.random((6, 600), dtype=np.float32) * np.float32(1e-4)
    states = np.concatenate([near, rng.random((6, 600), dtype=np.float32) * scale])
    nb = table.query(states)
    for i, s in enumerate(states):
        # brute force, 8192 centres at a time so that the difference array stays in cache
        d = np.concatenate([np.sqrt(((centres[c0:c0 + 8192] - s) ** 2).sum(axis=1))
                            for c0 in range(0, len(centres), 8192)])
        np.testing.assert_array_equal(nb.index[i], np.argsort(d)[:4])
        assert nb.distance[i, 0] == pytest.approx(d.min(), rel=1e-5)
