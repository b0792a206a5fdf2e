"""The rollouts of the transfer module (``rollouts.collect``, services/distill/rollouts.py) over an
in-process toy world, with the real ``on_lost`` policy of services/distill/collect.py.

The toy world (``ToyWorld``) is a simulator, a teacher and an embedding service in one object, the
three things a ``KdEnv`` stands for. Its episode ids are the simulator's (``kd-{seed}-{k}``), its
episodes end after a length fixed by the id, and it can be made to lose its episodes in the middle
of a round, as a restarted simulator does. Targets go into the canonical frame as
tests/unit/distill/test_frames.py pins.
"""

from __future__ import annotations

import threading
from collections import Counter

import numpy as np
import pytest

from protocol.common import ErrorCode, ErrorReply
from services.core.seeds import training_reset_seed
from services.distill import collect as mesh_collect
from services.distill import rollouts
from services.distill.frames import to_canonical
from services.distill.rollouts import Batch, Config
from services.distill.store import KdStore, StoreError, store_path
from services.mesh import retry
from services.mesh.runtime import NoReply, RemoteError

WS = "apartment"


def _not_found(ep: str) -> RemoteError:
    return RemoteError("toy/sim/apartment/step", ErrorReply(code=ErrorCode.not_found, message=f"no episode {ep}"))


class ToyWorld:
    """A ``KdEnv``: simulator, teacher and embedding in one object.

    Episode ``kd-{seed}-{k}`` lasts ``length(seed, k)`` steps (capped by the step limit); every state
    has a safe action. A state is (seed, k, step): the first-person image and the local map are
    its three numbers (mod 256) as pixels; the teacher's Q and the descriptor and phi are functions
    of them. ``lose_at``: the number of the ``step`` call at which the simulator restarts once,
    losing every episode: with ``how`` "no_reply" that call raises ``NoReply``, with "not_found"
    the restart happens silently before it and the call fails on an episode it no longer knows.
    """

    def __init__(self, lose_at: int | None = None, how: str = "no_reply"):
        self.live: dict[str, tuple[int, int, int, int]] = {}  # id -> (seed, k, step, limit)
        self.resets: list[int] = []
        self.step_calls = 0
        self.lose_at, self.how = lose_at, how
        self.lost = 0

    @staticmethod
    def length(seed: int, k: int) -> int:
        return 1 + (seed * 7 + k * 3) % 6

    @staticmethod
    def observe(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(image uint8 (N, 1, 1, 3), safe bool (N, 13), robot frame) of states (N, 3) = (seed, k, step)."""
        px = (np.asarray(states, dtype=np.int64) % 256).astype(np.uint8)
        safe = np.ones((len(px), 13), bool)
        safe[:, 1:] = (states[:, 1:2] + states[:, 2:3] + np.arange(12)) % 3 != 0  # some unsafe, never none
        return px.reshape(-1, 1, 1, 3), safe

    def _batch(self, ids: list[str], done: list[bool]) -> Batch:
        st = np.array([self.live[i][:3] for i in ids], dtype=np.int64).reshape(-1, 3)
        px, safe = self.observe(st)
        return Batch(ids=list(ids), steps=st[:, 2].copy(), safe=safe, done=np.array(done, bool), fpv=px, local_map=px)

    def reset(self, n: int, seed: int, step_limit: int) -> Batch:
        self.resets.append(seed)
        ids = [f"kd-{seed}-{k}" for k in range(n)]
        for k, i in enumerate(ids):
            self.live[i] = (seed, k, 0, min(step_limit, self.length(seed, k)))
        return self._batch(ids, [False] * n)

    def step(self, ids, actions) -> Batch:
        self.step_calls += 1
        if self.step_calls == self.lose_at:
            self.live.clear()
            self.lost += 1
            if self.how == "no_reply":
                raise NoReply("no reply on toy/sim/apartment/step within 60 s")
        ids = [str(i) for i in ids]
        if len(ids) != len(actions):  # as protocol.sim.StepRequest refuses it
            raise ValueError(f"{len(ids)} episodes but {len(actions)} actions")
        for i in ids:
            if i not in self.live:
                raise _not_found(i)
        done = []
        for i in ids:
            seed, k, s, limit = self.live[i]
            self.live[i] = (seed, k, s + 1, limit)
            done.append(s + 1 >= limit)
        return self._batch(ids, done)

    def ranks(self, fpv, safe):
        s = fpv.reshape(-1, 3).astype(np.float64)
        q = np.cos(s[:, 1:2] * 0.7 + s[:, 2:3] * 1.3 + np.arange(13))
        t = np.where(safe, np.exp(q), 0.0)
        return q, t / t.sum(axis=1, keepdims=True)

    def lmd(self, maps):
        s = maps.reshape(-1, 3).astype(np.int64)
        desc = np.zeros((len(s), 50), np.float32)
        desc[np.arange(len(s)), (s[:, 1] * 5 + s[:, 2]) % 50] = 1.0
        return 30.0 * ((s[:, 1] + s[:, 2]) % 12) + 7.0, desc


def _config(tmp_path, **kw) -> Config:
    base = dict(workspace=WS, seed=3, episodes=12, parallel=4, step_limit=5, epsilon=0.3, data_dir=str(tmp_path))
    return Config(**{**base, **kw})


def _expected_ids(config: Config) -> set[str]:
    """Every (episode, step) the toy world visits before each episode's end."""
    out = set()
    for r in range(-(-config.episodes // config.parallel)):
        seed = training_reset_seed(config.seed, r)
        for k in range(config.parallel):
            out |= {f"kd-{seed}-{k}/{s}" for s in range(min(config.step_limit, ToyWorld.length(seed, k)))}
    return out


def _no_wait(monkeypatch):
    """The real ``on_lost`` policy, without its back-off."""
    monkeypatch.setattr(retry, "_default_backoff", (0.0,) * len(retry.BACKOFF_S))
    return mesh_collect.on_lost


def test_collect_gathers_every_state_of_every_episode_into_the_store(tmp_path):
    config = _config(tmp_path)
    result = rollouts.collect(config, ToyWorld())
    st = KdStore.load(config.path, WS)
    assert set(st.ids()) == _expected_ids(config) and len(st) == len(st.ids())
    assert result["finished"] and result["raw_samples"] == len(st) and result["episodes"] == 12
    assert st.meta["rounds"] == 3 and st.meta["teacher_queries"] == result["teacher_queries"] == len(st)


def test_collect_stores_the_canonical_target_and_safe_mask_with_the_maps_phi(tmp_path):
    config = _config(tmp_path, episodes=4)
    world = ToyWorld()
    rollouts.collect(config, world)
    st = KdStore.load(config.path, WS)
    a = st.arrays()
    # the state of each sample, (seed, k, step), as the toy world observes it
    states = np.array([[int(e.split("-")[1]), int(e.split("-")[2]), s] for e, s in zip(a["episode"], a["step"])])
    px, safe = world.observe(states)
    _, targets = world.ranks(px, safe)
    phi, desc = world.lmd(px)
    t_can, s_can, _ = to_canonical(targets, safe, phi)
    np.testing.assert_allclose(a["target"], t_can, rtol=1e-6)
    np.testing.assert_array_equal(a["safe"], s_can)
    np.testing.assert_array_equal(a["phi"], phi)
    np.testing.assert_array_equal(a["lmd"], desc)


def test_every_rounds_samples_are_published_once_after_the_store_is_written(tmp_path):
    config = _config(tmp_path)
    published: list[list[str]] = []

    def publish(samples):
        ids = [f"{s[0]}/{s[1]}" for s in samples]
        on_disk = KdStore.load(config.path, WS)
        assert set(ids) <= set(on_disk.ids()), "published before the store was written"
        assert on_disk.meta["rounds"] == len(published) + 1
        published.append(ids)

    rollouts.collect(config, ToyWorld(), publish=publish)
    assert len(published) == 3
    flat = [i for ids in published for i in ids]
    assert len(flat) == len(set(flat))
    assert set(flat) == set(KdStore.load(config.path, WS).ids())


def test_a_collection_stopped_and_started_again_goes_on_from_its_stored_rounds(tmp_path):
    config = _config(tmp_path, episodes=16)  # 4 rounds
    stop = threading.Event()
    published: list[str] = []

    def progress(n, row):
        if len(first.resets) == 2:
            stop.set()

    first = ToyWorld()
    r1 = rollouts.collect(config, first, publish=lambda s: published.extend(f"{x[0]}/{x[1]}" for x in s),
                          stop=stop, progress=progress)
    assert not r1["finished"] and r1["episodes"] == 8
    assert KdStore.load(config.path, WS).meta["rounds"] == 2

    second = ToyWorld()
    r2 = rollouts.collect(config, second, publish=lambda s: published.extend(f"{x[0]}/{x[1]}" for x in s))
    base = training_reset_seed(config.seed, 0)
    assert second.resets == [base + 2, base + 3]  # rounds 0 and 1 are not rolled out again
    assert r2["finished"] and r2["episodes"] == 16
    st = KdStore.load(config.path, WS)
    assert set(st.ids()) == set(published) == _expected_ids(config)
    assert len(published) == len(set(published)) == len(st)
    assert st.meta["teacher_queries"] == r2["teacher_queries"] == len(st)


@pytest.mark.parametrize("how", ["no_reply", "not_found"])
def test_a_sample_stream_interrupted_by_a_simulator_restart_resumes_without_duplicates_or_gaps(tmp_path, monkeypatch, how):
    config = _config(tmp_path)
    world = ToyWorld(lose_at=6, how=how)  # the 2nd step of round 1 (round 0 takes 4 step calls, round 1 five)
    published: list[str] = []
    result = rollouts.collect(config, world, publish=lambda s: published.extend(f"{x[0]}/{x[1]}" for x in s),
                              on_lost=_no_wait(monkeypatch))
    assert world.lost == 1 and result["finished"]
    base = training_reset_seed(config.seed, 0)
    assert world.resets == [base, base + 1, base + 1, base + 2]  # the cut round redone from its reset
    stored = KdStore.load(config.path, WS).ids()
    assert len(published) == len(set(published)), [i for i, c in Counter(published).items() if c > 1]
    assert len(stored) == len(set(stored))
    assert set(published) == set(stored)
    steps: dict[str, set[int]] = {}
    for sid in stored:
        ep, s = sid.rsplit("/", 1)
        steps.setdefault(ep, set()).add(int(s))
    assert {ep: sorted(s) for ep, s in steps.items()} == {ep: list(range(max(s) + 1)) for ep, s in steps.items()}
    assert set(stored) == _expected_ids(config)


def test_a_round_redone_after_a_restart_gives_the_same_samples_as_an_uncut_run(tmp_path, monkeypatch):
    cut, uncut = _config(tmp_path / "cut"), _config(tmp_path / "uncut")
    rollouts.collect(cut, ToyWorld(lose_at=6), on_lost=_no_wait(monkeypatch))
    rollouts.collect(uncut, ToyWorld())
    a, b = KdStore.load(cut.path, WS).arrays(), KdStore.load(uncut.path, WS).arrays()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_refusal_that_waiting_will_not_change_ends_the_collection_keeping_finished_rounds(tmp_path, monkeypatch):
    config = _config(tmp_path)

    class Refusing(ToyWorld):
        def step(self, ids, actions):
            if len(self.resets) == 2:
                raise RemoteError("toy/sim/apartment/step", ErrorReply(code=ErrorCode.bad_request, message="no", field="actions"))
            return super().step(ids, actions)

    with pytest.raises(RemoteError):
        rollouts.collect(config, Refusing(), on_lost=_no_wait(monkeypatch))
    assert KdStore.load(config.path, WS).meta["rounds"] == 1


def test_a_service_that_stays_lost_ends_the_collection_after_the_back_off(tmp_path, monkeypatch):
    config = _config(tmp_path)

    class Gone(ToyWorld):
        def step(self, ids, actions):
            self.step_calls += 1
            raise NoReply("nothing serves toy/sim/apartment/step")

    world = Gone()
    with pytest.raises(NoReply):
        rollouts.collect(config, world, on_lost=_no_wait(monkeypatch))
    assert world.step_calls == len(retry.BACKOFF_S) + 1
    assert not config.path.exists()


def test_an_episode_done_at_its_reset_teaches_nothing_and_the_round_goes_on(tmp_path):
    config = _config(tmp_path)

    class DoneAtStart(ToyWorld):
        def reset(self, n, seed, step_limit):
            b = super().reset(n, seed, step_limit)
            return b._replace(done=np.arange(n) == 1)

    result = rollouts.collect(config, DoneAtStart())
    ids = set(KdStore.load(config.path, WS).ids())
    assert result["finished"]
    assert ids == {i for i in _expected_ids(config) if i.split("/")[0].split("-")[2] != "1"}


def test_a_collection_resumed_under_another_lmd_classifier_is_refused_keeping_its_rounds(tmp_path):
    config = _config(tmp_path, episodes=16)  # 4 rounds
    stop = threading.Event()
    first = ToyWorld()
    first.lmd_model = "lmd-run-a"
    rollouts.collect(config, first, stop=stop, progress=lambda n, row: stop.set())
    assert KdStore.load(config.path, WS).meta["lmd_model"] == "lmd-run-a"
    second = ToyWorld()
    second.lmd_model = "lmd-run-b"  # descriptors of another classifier would not mix with the stored ones
    with pytest.raises(StoreError, match="lmd-run-a"):
        rollouts.collect(config, second)
    st = KdStore.load(config.path, WS)
    assert st.meta["rounds"] == 1 and st.meta["lmd_model"] == "lmd-run-a"


class StudentDriven(ToyWorld):
    """The toy world with a student (its highest safe action) and a record of the actions stepped."""

    def __init__(self):
        super().__init__()
        self.stepped: list[int] = []
        self.chosen: list[int] = []

    @staticmethod
    def student_choice(safe: np.ndarray) -> np.ndarray:
        return (12 - np.argmax(safe[:, ::-1], axis=1)).astype(np.int64)

    def student_act(self, name, maps, safe, ids, steps):
        assert name == "s1"
        out = self.student_choice(safe)
        self.chosen += [int(a) for a in out]
        return out

    def step(self, ids, actions):
        self.stepped += [int(a) for a in actions]
        return super().step(ids, actions)


def test_a_student_behaviour_drives_the_episodes_by_the_students_actions(tmp_path):
    world = StudentDriven()
    rollouts.collect(_config(tmp_path, epsilon=0.0, behaviour="student:s1"), world)
    assert world.stepped and world.stepped == world.chosen
    teacher = StudentDriven()
    rollouts.collect(_config(tmp_path / "t", epsilon=0.0), teacher)
    assert teacher.chosen == [] and teacher.stepped != world.stepped  # the teacher's greedy actions are not the student's


def test_under_a_student_behaviour_the_teacher_still_labels_every_visited_state(tmp_path):
    config = _config(tmp_path, behaviour="student:s1")
    result = rollouts.collect(config, StudentDriven())
    st = KdStore.load(config.path, WS)
    assert set(st.ids()) == _expected_ids(config)
    assert st.meta["teacher_queries"] == result["teacher_queries"] == len(st)


def test_a_collection_resumed_under_a_student_behaviour_adds_new_rounds_counted_by_behaviour(tmp_path):
    first = _config(tmp_path, episodes=8)
    rollouts.collect(first, ToyWorld())
    before = set(KdStore.load(first.path, WS).ids())
    more = _config(tmp_path, episodes=12, behaviour="student:s1")
    rollouts.collect(more, StudentDriven())
    st = KdStore.load(more.path, WS)
    assert before < set(st.ids()) and len(st) == len(set(st.ids())) == len(_expected_ids(more))
    assert st.meta["rounds_by_behaviour"] == {"teacher": 2, "student:s1": 1}


@pytest.mark.parametrize("behaviour", ["student", "student:", "student:a/b", "Teacher", "oracle"])
def test_a_behaviour_other_than_teacher_or_student_name_is_refused_before_any_work(tmp_path, behaviour):
    world = ToyWorld()
    with pytest.raises(ValueError, match="behaviour"):
        rollouts.collect(_config(tmp_path, behaviour=behaviour), world)
    assert world.resets == [] and not store_path(str(tmp_path), WS).exists()
