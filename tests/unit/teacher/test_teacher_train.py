"""The NNQL teacher's trainer (services/teacher/train.py) without a router: a toy corridor stands
in for the mesh (the trainer only ever sees a ``TeacherEnv``).

The corridor: cells 0..4 on a line, 0.5 m apart (x = 0.5 m * cell, y 0, psi 0, world frame), the
goal in cell 0. Action TURN_180 moves one cell left (towards the goal), TURN_0 one cell right;
every other action is unsafe, and so is TURN_0 in cell 4 (a wall). An image is one pixel holding
the cell index; its state is the one-hot of the cell padded to 600 dims (train.Config has no
``dim``: the trainer's table is always 600-dim). One-hot states are sqrt(2) > h apart, so every
cell is its own centre. Reward: the progress x(before) - x(after), metres, as the oracle's.

TURN_0 (index 1) wins Q ties against TURN_180 (index 7), so an untrained greedy policy walks away
from the goal: success has to be learnt.
"""

from __future__ import annotations

import csv
import threading
from pathlib import Path

import numpy as np
import pytest

from protocol.actions import NUM_ACTIONS, Action
from services.teacher import train
from services.teacher.nnql import NNQL, NNQLError
from services.teacher.train import CURVE_FIELDS, Batch, Config, epsilon, planned_episodes

DIM = 600
CELLS = 5
GOAL = 0
CELL_M = 0.5
TOWARDS, AWAY = int(Action.TURN_180), int(Action.TURN_0)
FREE_AREA_M2 = 1.25
"""5 cells of 0.5 m x 0.5 m (only read when a config leaves ``episodes`` 0)"""


def safe_at(cells: np.ndarray) -> np.ndarray:
    safe = np.zeros((len(cells), NUM_ACTIONS), bool)
    safe[:, TOWARDS] = True
    safe[:, AWAY] = cells < CELLS - 1
    return safe


def state_of(cells: np.ndarray) -> np.ndarray:
    x = np.zeros((len(cells), DIM), np.float32)
    x[np.arange(len(cells)), cells] = 1.0
    return x


def cell_of(states: np.ndarray) -> np.ndarray:
    return np.argmax(states[:, :CELLS], axis=1)


def move(cells: np.ndarray, actions: np.ndarray) -> np.ndarray:
    return cells + np.where(actions == AWAY, 1, -1)


class Corridor:
    """A ``TeacherEnv`` over the corridor; starts drawn from ``default_rng(seed)`` in cells 1..4."""

    free_area_m2 = FREE_AREA_M2
    embedding_model = "corridor-one-hot"

    def __init__(self) -> None:
        self.episodes: dict[str, list[int]] = {}  # id -> [cell, steps, step_limit, done]
        self.start_distances: list[tuple[float, float] | None] = []  # each reset's range, in order

    def _batch(self, ids: list[str]) -> Batch:
        e = np.array([self.episodes[i] for i in ids], dtype=np.int64).reshape(-1, 4)
        cells = e[:, 0]
        return Batch(ids=list(ids), poses=np.column_stack([CELL_M * cells, np.zeros((len(ids), 2))]),
                     safe=safe_at(cells), done=e[:, 3].astype(bool), success=cells == GOAL,
                     collided=np.zeros(len(ids), bool),
                     fpv=np.broadcast_to(cells[:, None, None, None], (len(ids), 1, 1, 3)).astype(np.uint8))

    def reset(self, n: int, seed: int, step_limit: int, fpv_size: int, start_distance=None) -> Batch:
        self.episodes.clear()
        self.start_distances.append(start_distance)
        farthest = CELLS - 1 if start_distance is None else min(CELLS - 1, int(start_distance[1] / CELL_M))
        starts = np.random.default_rng(seed).integers(1, farthest + 1, n)
        ids = [f"{seed}/{j}" for j in range(n)]
        for i, c in zip(ids, starts):
            self.episodes[i] = [int(c), 0, step_limit, 0]
        return self._batch(ids)

    def step(self, ids: list[str], actions: np.ndarray, fpv_size: int) -> Batch:
        for i, a in zip(ids, actions):
            e = self.episodes[i]
            assert not e[3], f"episode {i} stepped after it ended"
            assert safe_at(np.array([e[0]]))[0, a], f"unsafe action {a} in cell {e[0]}"
            e[0] = int(move(np.array([e[0]]), np.array([a]))[0])
            e[1] += 1
            e[3] = int(e[0] == GOAL or e[1] >= e[2])
        return self._batch(ids)

    def embed(self, images: np.ndarray) -> np.ndarray:
        return state_of(images[:, 0, 0, 0].astype(np.int64))

    def reward(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        return before[:, 0] - after[:, 0]


def config(tmp: Path, **kw) -> Config:
    base = dict(workspace="corridor", data_dir=str(tmp), episodes=192, parallel=16, checkpoint_s=3600.0, threads=1)
    return Config(**{**base, **kw})


def greedy_successes(table: NNQL, step_limit: int = 4) -> np.ndarray:
    """bool (4,): the greedy safe policy reaches the goal from each start cell 1..4 within step_limit."""
    cells = np.arange(1, CELLS)
    reached = np.zeros(len(cells), bool)
    for _ in range(step_limit):
        a = table.greedy(state_of(cells), safe_at(cells))
        cells = np.where(reached, cells, move(cells, a))
        reached |= cells == GOAL
    return reached


def curve_rows(data_dir: Path) -> tuple[list[str], list[dict]]:
    (path,) = (data_dir / "runs").glob("*/curve.csv")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], [dict(zip(rows[0], r)) for r in rows[1:]]


def same_table(a: NNQL, b: NNQL) -> bool:
    return (np.array_equal(a.centres, b.centres) and np.array_equal(a.q, b.q)
            and np.array_equal(a.counts, b.counts))


# -- learning ------------------------------------------------------------------------------------

def test_training_on_the_corridor_gives_a_greedy_policy_that_reaches_the_goal(tmp_path):
    assert not greedy_successes(NNQL()).any(), "an untrained table must fail, or this test proves nothing"
    result = train.train(config(tmp_path), Corridor())
    table, meta = NNQL.load(result["model"])
    assert result["finished"] and meta["finished"]
    assert greedy_successes(table).all()
    assert table.n_centres == CELLS - 1  # the goal is only ever a next state, never inserted


def test_the_success_bonus_is_added_on_the_transition_that_reaches_the_goal_only(tmp_path, monkeypatch):
    seen = []
    update = NNQL.update

    def spy(self, states, actions, rewards, next_states, next_safe, terminal):
        seen.append((cell_of(states), cell_of(next_states), np.array(rewards), np.array(terminal)))
        return update(self, states, actions, rewards, next_states, next_safe, terminal)

    monkeypatch.setattr(NNQL, "update", spy)
    train.train(config(tmp_path, episodes=64, success_bonus=2.5), Corridor())
    before, after, rewards, terminal = (np.concatenate(c) for c in zip(*seen))
    reached = after == GOAL
    assert reached.any() and (~reached).any()
    np.testing.assert_array_equal(terminal, reached)
    np.testing.assert_allclose(rewards, CELL_M * (before - after) + 2.5 * reached, rtol=0, atol=1e-12)


# -- the schedule ----------------------------------------------------------------------------------

def test_epsilon_is_eps_start_at_the_first_episode():
    assert epsilon(Config(eps_start=1.0, eps_end=0.1, eps_fraction=0.7), 0, 1000) == 1.0


def test_epsilon_falls_linearly_to_eps_end_over_eps_fraction_of_the_episodes_then_stays():
    c = Config(eps_start=1.0, eps_end=0.1, eps_fraction=0.5)
    assert epsilon(c, 250, 1000) == pytest.approx(0.55)
    assert epsilon(c, 100, 1000) == pytest.approx(1.0 - 0.9 * 0.2)
    assert epsilon(c, 500, 1000) == pytest.approx(0.1)
    assert epsilon(c, 999, 1000) == pytest.approx(0.1)


def test_each_curve_row_has_the_epsilon_of_its_round_s_first_episode(tmp_path):
    c = config(tmp_path, episodes=160, eps_fraction=0.5)
    train.train(c, Corridor())
    _, rows = curve_rows(tmp_path)
    want = [round(epsilon(c, 16 * r, 160), 4) for r in range(10)]
    assert [float(r["epsilon"]) for r in rows] == want
    assert want[0] == 1.0 and want[-1] == c.eps_end


def test_planned_episodes_is_the_given_count_rounded_up_to_whole_rounds():
    assert planned_episodes(Config(episodes=300, parallel=128), 1e6) == 384
    assert planned_episodes(Config(episodes=256, parallel=128), 1e6) == 256


@pytest.mark.parametrize("area_m2, scaled", [(100.0, 15_000), (1.0, 10_000)], ids=["scaled", "clipped-to-min"])
def test_planned_episodes_scale_with_free_area_clipped_then_rounded_to_whole_rounds(area_m2, scaled):
    c = Config(episodes=0, episodes_per_m2=150.0, min_episodes=10_000, max_episodes=40_000, parallel=128)
    n = planned_episodes(c, area_m2)
    assert n % 128 == 0 and scaled <= n < scaled + 128


def test_with_goal_share_0_every_reset_uses_the_workspace_s_range_as_the_paper(tmp_path):
    env = Corridor()
    train.train(config(tmp_path, goal_share=0.0), env)
    assert env.start_distances == [None] * 12


def test_goal_share_of_the_rounds_start_within_one_episode_s_reach_of_the_goal_spread_evenly(tmp_path):
    env = Corridor()
    train.train(config(tmp_path, goal_share=0.25, step_limit=2), env)
    near = [i for i, r in enumerate(env.start_distances) if r is not None]
    assert near == [3, 7, 11]
    assert {env.start_distances[i] for i in near} == {(0.0, 2 * 0.5)}


@pytest.mark.parametrize("share", [0.0, 0.1, 0.25, 0.5, 1.0])
def test_goal_round_picks_the_share_of_rounds_it_is_given(share):
    picked = sum(train.goal_round(Config(goal_share=share), r) for r in range(1000))
    assert picked == round(1000 * share)


def test_planned_episodes_never_exceed_max_episodes():
    c = Config(episodes=0, episodes_per_m2=150.0, min_episodes=10_000, max_episodes=40_000, parallel=128)
    assert 40_000 - 128 < planned_episodes(c, 1_000.0) <= 40_000


# -- determinism, stop and resume ------------------------------------------------------------------

def test_the_same_seed_gives_the_same_table(tmp_path):
    a = NNQL.load(train.train(config(tmp_path / "a", seed=3), Corridor())["model"])[0]
    b = NNQL.load(train.train(config(tmp_path / "b", seed=3), Corridor())["model"])[0]
    assert same_table(a, b)


def test_another_seed_gives_another_table(tmp_path):
    a = NNQL.load(train.train(config(tmp_path / "a", seed=3), Corridor())["model"])[0]
    b = NNQL.load(train.train(config(tmp_path / "b", seed=4), Corridor())["model"])[0]
    assert not np.array_equal(a.q, b.q)


def stop_after(rounds: int, stop: threading.Event):
    seen = []

    def progress(n: int, row: dict) -> None:
        seen.append(row["episodes"])
        if len(seen) == rounds:
            stop.set()

    return progress


def test_a_stopped_run_leaves_a_checkpoint_at_its_episode_count_and_no_model(tmp_path):
    c = config(tmp_path)
    stop = threading.Event()
    result = train.train(c, Corridor(), stop=stop, progress=stop_after(3, stop))
    assert not result["finished"] and result["episodes"] == 48
    assert not c.model_path.exists()
    table, meta = NNQL.load(c.checkpoint_path)
    assert meta["episodes"] == 48 and meta["planned_episodes"] == 192 and not meta["finished"]
    assert table.n_centres == result["centres"]


def test_a_stopped_and_resumed_run_ends_with_the_table_of_an_undisturbed_run(tmp_path):
    reference = NNQL.load(train.train(config(tmp_path / "ref"), Corridor())["model"])[0]
    c = config(tmp_path / "stopped")
    stop = threading.Event()
    train.train(c, Corridor(), stop=stop, progress=stop_after(3, stop))
    result = train.train(c, Corridor(), resume=True)
    resumed, meta = NNQL.load(c.model_path)
    assert result["finished"] and meta["episodes"] == 192
    assert same_table(resumed, reference)
    assert not c.checkpoint_path.exists()


def test_a_resume_with_another_seed_is_refused_or_goes_on_as_the_checkpointed_run(tmp_path):
    reference = NNQL.load(train.train(config(tmp_path / "ref"), Corridor())["model"])[0]
    c = config(tmp_path / "stopped")
    stop = threading.Event()
    train.train(c, Corridor(), stop=stop, progress=stop_after(3, stop))
    try:
        train.train(config(tmp_path / "stopped", seed=1), Corridor(), resume=True)
    except (NNQLError, ValueError):
        return  # refused: as good as going on with the checkpoint's seed
    resumed, meta = NNQL.load(c.model_path)
    assert meta["seed"] == 0 and same_table(resumed, reference)


class Killed(Exception):
    """Raised from the progress callback: the run dies between a round's curve row and its
    checkpoint, as a SIGKILL there would."""


def kill_at(rounds: int):
    seen = []

    def progress(n: int, row: dict) -> None:
        seen.append(row["episodes"])
        if len(seen) == rounds:
            raise Killed

    return progress


def test_a_run_killed_after_its_last_checkpoint_resumes_to_the_table_of_an_undisturbed_run(tmp_path):
    reference = NNQL.load(train.train(config(tmp_path / "ref"), Corridor())["model"])[0]
    c = config(tmp_path / "killed", checkpoint_s=0.0)  # a checkpoint after every round
    with pytest.raises(Killed):
        train.train(c, Corridor(), progress=kill_at(4))
    assert NNQL.load(c.checkpoint_path)[1]["episodes"] == 48  # round 4's checkpoint was never written
    train.train(c, Corridor(), resume=True)
    assert same_table(NNQL.load(c.model_path)[0], reference)


def test_the_curve_of_a_killed_and_resumed_run_has_one_row_per_round(tmp_path):
    c = config(tmp_path, checkpoint_s=0.0)
    with pytest.raises(Killed):
        train.train(c, Corridor(), progress=kill_at(4))
    train.train(c, Corridor(), resume=True)
    _, rows = curve_rows(tmp_path)
    assert [int(r["episodes"]) for r in rows] == list(range(16, 193, 16))


# -- what a run leaves -----------------------------------------------------------------------------

def test_the_curve_has_one_row_per_round_with_the_curve_fields_and_a_png_beside_it(tmp_path):
    result = train.train(config(tmp_path), Corridor())
    header, rows = curve_rows(tmp_path)
    assert tuple(header) == CURVE_FIELDS
    assert [int(r["episodes"]) for r in rows] == list(range(16, 193, 16))
    assert int(rows[-1]["transitions"]) == result["transitions"]
    assert int(rows[-1]["centres"]) == result["centres"] == CELLS - 1
    png = Path(result["run_dir"]) / "curve.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_model_s_meta_names_workspace_embedding_seed_and_counts(tmp_path):
    result = train.train(config(tmp_path, seed=5), Corridor())
    _, meta = NNQL.load(result["model"])
    assert meta["workspace"] == "corridor" and meta["embedding_model"] == "corridor-one-hot" and meta["seed"] == 5
    assert meta["episodes"] == meta["planned_episodes"] == 192
    assert meta["transitions"] == result["transitions"]
