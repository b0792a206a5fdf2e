"""The transfer module's pure parts (services/distill): the change of action frame, merging, the
sample store, and the rollouts (``rollouts.collect``) over an in-process toy world.

Frames: robot action k >= 1 points at robot-frame angle (k-1)*30 degrees (counter-clockwise), i.e.
at world heading ``psi + (k-1)*30``; the canonical frame of a local map lies at ``phi`` from the
robot's heading (``embed/{ws}/lmd``), so canonical action j points at world heading
``psi + phi + (j-1)*30``, and ``psi + phi`` is the same at one place whatever the heading.

The toy world (``ToyWorld``) is a simulator, a teacher and an embedding service in one object, the
three things a ``KdEnv`` stands for. Its episode ids are the simulator's (``kd-{seed}-{k}``), its
episodes end after a length fixed by the id, and it can be made to lose its episodes in the middle
of a round, as a restarted simulator does.
"""

from __future__ import annotations

import os
import threading
from collections import Counter

import numpy as np
import pytest

from protocol.common import ErrorCode, ErrorReply
from services.core import motion
from services.core.seeds import training_reset_seed
from services.distill import collect as mesh_collect
from services.distill import rollouts
from services.distill.frames import to_canonical, to_robot
from services.distill.merge import DEFAULT_THRESHOLD, merge
from services.distill.rollouts import Batch, Config
from services.distill.store import KdStore, StoreError, store_path
from services.embedding.invariance import circular_diff, circular_median
from services.embedding.lmd import find_phi
from services.mesh import retry
from services.mesh.runtime import NoReply, RemoteError
from services.sim.localmap import render_local_map
from services.sim.workspaces import load_workspace

WS = "apartment"


# -- frames ----------------------------------------------------------------------------------------

def _robot_rows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    targets = rng.random((n, 13)).astype(np.float32)
    safe = rng.random((n, 13)) < 0.5
    # any phi: negative, past 360, on the halves (x*30 + 15) and just beside them
    phi = np.concatenate([rng.uniform(-720.0, 720.0, n - 8), [15.0, -15.0, 14.999, 15.001, 345.0, 360.0, -375.0, 0.0]])
    return targets, safe, phi


def test_egocentric_to_canonical_to_egocentric_is_the_identity_for_targets():
    targets, safe, phi = _robot_rows(64, 0)
    t_can, _, _ = to_canonical(targets, safe, phi)
    np.testing.assert_array_equal(to_robot(t_can, phi), targets)


def test_egocentric_to_canonical_to_egocentric_is_the_identity_for_safe_masks():
    targets, safe, phi = _robot_rows(64, 1)
    _, s_can, _ = to_canonical(targets, safe, phi)
    back = to_robot(s_can, phi)
    assert back.dtype == bool
    np.testing.assert_array_equal(back, safe)


def test_to_canonical_keeps_theta_o_and_reports_the_shift_phi_implies():
    targets, safe, phi = _robot_rows(64, 2)
    t_can, s_can, shift = to_canonical(targets, safe, phi)
    np.testing.assert_array_equal(t_can[:, 0], targets[:, 0])
    np.testing.assert_array_equal(s_can[:, 0], safe[:, 0])
    np.testing.assert_array_equal(shift, np.mod(np.floor(phi / 30.0 + 0.5), 12).astype(np.int64))


PLACES = 48
KAPPA = 3.0
THETA_O_WEIGHT = 0.25


def _places(ws, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) world x, y metres where the robot fits."""
    x0, y0, x1, y1 = ws.free_bbox()
    c = np.c_[rng.uniform(x0, x1, 40 * n), rng.uniform(y0, y1, 40 * n)]
    c = c[motion.disk_fits(ws, c[:, 0], c[:, 1])]
    assert len(c) >= n
    return c[:n]


def _phis(ws, places: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """phi (P, M) of the local maps rendered at each place, headings psi (P, M) degrees."""
    p, m = psi.shape
    poses = np.c_[np.repeat(places, m, axis=0), psi.reshape(-1)]
    return find_phi(render_local_map(ws, poses)).reshape(p, m)


def test_a_robot_turned_in_place_by_m_times_30_degrees_gets_the_same_canonical_target():
    """Pins the sign convention end to end: real local maps, real phi (no classifier), the project's
    frames. At each place a target is defined in the world (a weight peaked at a world direction,
    a world-frame safe mask); turned by m*30 degrees the robot sees it shifted by m actions; carried
    into the canonical frame with each map's phi it must be one and the same canonical target.

    The headings are aligned so that psi + phi falls mid-way between two rounding boundaries of phi
    (a first pass measures psi + phi); what is left is the rare map whose phi jumps to another
    minimum of the entropy profile.
    """
    ws = load_workspace(WS)
    rng = np.random.default_rng(11)
    places = _places(ws, PLACES, rng)
    steps = np.arange(12)
    first = (rng.uniform(0.0, 360.0, PLACES)[:, None] + 30.0 * steps) % 360.0
    axis = circular_median((first + _phis(ws, places, first)) % 360.0)  # world direction of the canonical axis
    psi0 = (axis + rng.uniform(-3.0, 3.0, PLACES)) % 360.0
    psi = (psi0[:, None] + 30.0 * steps) % 360.0  # (P, 12): heading m is psi0 + m*30
    phi = _phis(ws, places, psi)

    # World frame: direction i is psi0 + i*30. A weight peaked at a world direction gamma, and a
    # world-frame safe mask (free but for the directions near beta); theta_o has a fixed weight.
    gamma = rng.uniform(0.0, 360.0, PLACES)
    beta = rng.uniform(0.0, 360.0, PLACES)
    world_dir = psi0[:, None] + 30.0 * steps
    w = np.exp(KAPPA * np.cos(np.radians(world_dir - gamma[:, None])))
    w_free = np.cos(np.radians(world_dir - beta[:, None])) < 0.6
    total = THETA_O_WEIGHT + w.sum(axis=1, keepdims=True)
    world_t = np.concatenate([np.full((PLACES, 1), THETA_O_WEIGHT), w], axis=1) / total
    world_s = np.concatenate([np.ones((PLACES, 1), bool), w_free], axis=1)

    # Robot frame at heading m: action k >= 1 points at world direction (m + k - 1) mod 12.
    idx = np.concatenate([np.zeros((12, 1), int), 1 + (steps[:, None] + steps[None, :]) % 12], axis=1)  # (m, k)
    robot_t = world_t[:, idx]  # (P, 12 headings, 13)
    robot_s = world_s[:, idx]
    t_can, s_can, _ = to_canonical(robot_t.reshape(-1, 13), robot_s.reshape(-1, 13), phi.reshape(-1))
    t_can, s_can = t_can.reshape(PLACES, 12, 13), s_can.reshape(PLACES, 12, 13)

    agree = np.array([(t_can[p] == t_can[p, :1]).all() and (s_can[p] == s_can[p, :1]).all() for p in range(PLACES)])
    assert agree.mean() >= 0.95, f"canonical targets differ across headings at places {np.flatnonzero(~agree)}"

    # Exactly, wherever psi + phi is within 10 degrees of its circular median: canonical action
    # j >= 1 points at world direction median + (j-1)*30, i.e. world direction (r + j - 1) mod 12
    # with r = round((median - psi0) / 30) (mid-bin by the alignment above).
    a = (psi + phi) % 360.0
    med = circular_median(a)
    off = circular_diff(med, psi0)
    r = np.rint(off / 30.0).astype(int)
    mid_bin = np.abs(off - 30.0 * r) <= 4.0
    assert mid_bin.mean() >= 0.9
    close = np.abs(circular_diff(a, med[:, None])) <= 10.0
    checked = 0
    for p in np.flatnonzero(mid_bin):
        src = np.concatenate([[0], 1 + (r[p] + steps) % 12])
        for m in np.flatnonzero(close[p]):
            np.testing.assert_array_equal(t_can[p, m], world_t[p, src].astype(np.float32), err_msg=f"place {p} heading {m}")
            np.testing.assert_array_equal(s_can[p, m], world_s[p, src], err_msg=f"place {p} heading {m}")
            checked += 1
    assert checked >= 0.9 * PLACES * 12


# -- merge -----------------------------------------------------------------------------------------

def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _rows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = rng.random((n, 13)).astype(np.float32)
    return t / t.sum(axis=1, keepdims=True), rng.random((n, 13)) < 0.5


def test_identical_descriptors_merge_into_one_sample_averaging_targets_and_counting_members():
    d = np.abs(np.random.default_rng(0).normal(size=50)).astype(np.float32)
    target, safe = _rows(3, 1)
    m = merge(np.stack([d, d, d]), target, safe)
    assert len(m.merged) == 1 and m.merged.tolist() == [3]
    np.testing.assert_allclose(m.target[0], target.astype(np.float64).mean(axis=0), rtol=1e-6)
    np.testing.assert_array_equal(m.lmd[0], d)
    assert m.members.tolist() == [0, 0, 0]


def test_descriptors_below_the_cosine_threshold_stay_apart_and_those_at_or_above_it_merge():
    rng = np.random.default_rng(2)
    u = _unit(np.abs(rng.normal(size=50)))
    w = rng.normal(size=50)
    w = _unit(w - (w @ u) * u)  # orthogonal to u

    def at(cos: float) -> np.ndarray:
        return (cos * u + np.sqrt(1.0 - cos * cos) * w).astype(np.float32)

    target, safe = _rows(2, 3)
    below = DEFAULT_THRESHOLD - 0.01
    above = min(1.0, DEFAULT_THRESHOLD + 0.005)
    assert merge(np.stack([u.astype(np.float32), at(below)]), target, safe).merged.tolist() == [1, 1]
    assert merge(np.stack([u.astype(np.float32), at(above)]), target, safe).merged.tolist() == [2]
    # the threshold is a parameter: the same pair apart at a stricter one
    assert merge(np.stack([u.astype(np.float32), at(above)]), target, safe, threshold=0.9999).merged.tolist() == [1, 1]


def _clustered(n: int, seed: int, places: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Descriptors of ``places`` places (one-hot-like RRE over 5 cells), each seen with a little noise."""
    rng = np.random.default_rng(seed)
    base = np.zeros((places, 50), np.float32)
    for p in range(places):
        base[p, rng.choice(50, 5, replace=False)] = 1.0 / np.arange(1, 6)
    which = rng.integers(0, places, n)
    lmd = base[which] + rng.normal(0, 0.01, (n, 50)).astype(np.float32) * (rng.random((n, 1)) < 0.5)
    target, safe = _rows(n, seed + 1)
    return lmd.astype(np.float32), target, safe


def test_merging_is_deterministic_for_the_same_samples_in_the_same_order():
    lmd, target, safe = _clustered(300, 4)
    a, b = merge(lmd, target, safe), merge(lmd.copy(), target.copy(), safe.copy())
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_a_merged_sample_keeps_its_first_members_descriptor():
    lmd, target, safe = _clustered(300, 5)
    m = merge(lmd, target, safe)
    first = [int(np.flatnonzero(m.members == g)[0]) for g in range(len(m.merged))]
    assert first == sorted(first)  # merged samples come in the order their first member came
    np.testing.assert_array_equal(m.lmd, lmd[first])


def test_the_merged_safe_mask_is_the_union_of_its_members_masks():
    lmd, target, safe = _clustered(300, 6)
    m = merge(lmd, target, safe)
    assert len(m.merged) < 300  # something merged
    for g in range(len(m.merged)):
        np.testing.assert_array_equal(m.safe[g], safe[m.members == g].any(axis=0), err_msg=f"merged sample {g}")


def test_the_merged_target_is_the_mean_of_its_members_targets():
    lmd, target, safe = _clustered(300, 7)
    m = merge(lmd, target, safe)
    for g in range(len(m.merged)):
        np.testing.assert_allclose(m.target[g], target[m.members == g].astype(np.float64).mean(axis=0), rtol=1e-5, atol=1e-7)


def test_the_merged_counts_sum_to_the_raw_count():
    lmd, target, safe = _clustered(300, 8)
    m = merge(lmd, target, safe)
    assert int(m.merged.sum()) == 300
    np.testing.assert_array_equal(m.merged, np.bincount(m.members, minlength=len(m.merged)))


def test_merging_nothing_gives_nothing():
    m = merge(np.zeros((0, 50), np.float32), np.zeros((0, 13), np.float32), np.zeros((0, 13), bool))
    assert len(m.merged) == 0 and m.lmd.shape == (0, 50) and m.target.shape == (0, 13)


# -- store -----------------------------------------------------------------------------------------

def _filled_store(n: int = 5, seed: int = 0) -> KdStore:
    rng = np.random.default_rng(seed)
    st = KdStore(workspace=WS, meta={"rounds": 2, "teacher_queries": 17, "config": {"seed": seed}})
    for i in range(n):
        st.add(f"kd-{seed}-{i // 2}", i % 2, rng.random(50), float(rng.uniform(0, 360)), rng.random(13), rng.random(13) < 0.5)
    return st


def test_a_store_saved_and_loaded_holds_the_same_samples_ids_and_meta(tmp_path):
    st = _filled_store()
    path = store_path(tmp_path, WS)
    st.save(path)
    back = KdStore.load(path, WS)
    assert back.ids() == st.ids() and back.meta == st.meta
    for k, v in st.arrays().items():
        np.testing.assert_array_equal(back.arrays()[k], v, err_msg=k)
        assert back.arrays()[k].dtype == v.dtype, k


def test_open_gives_an_empty_store_where_there_is_none(tmp_path):
    st = KdStore.open(tmp_path, WS)
    assert len(st) == 0 and st.workspace == WS and st.meta == {}


def test_a_sample_whose_id_is_there_is_not_added_twice(tmp_path):
    st = _filled_store()
    n = len(st)
    assert st.add("kd-0-0", 1, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is False
    assert len(st) == n and Counter(st.ids())["kd-0-0/1"] == 1
    st.save(store_path(tmp_path, WS))
    back = KdStore.load(store_path(tmp_path, WS), WS)
    assert back.add("kd-0-0", 1, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is False
    assert back.add("kd-0-9", 0, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is True


def test_a_corrupt_store_file_raises_store_error(tmp_path):
    path = store_path(tmp_path, WS)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(StoreError):
        KdStore.load(path, WS)


def test_a_store_of_another_workspace_raises_store_error(tmp_path):
    path = store_path(tmp_path, "office")
    _filled_store().save(path)
    with pytest.raises(StoreError):
        KdStore.load(path, "office")


def test_saving_a_store_leaves_no_temp_file(tmp_path):
    path = store_path(tmp_path, WS)
    _filled_store(3).save(path)
    _filled_store(7).save(path)
    assert os.listdir(path.parent) == [path.name]
    assert len(KdStore.load(path, WS)) == 7


def test_a_save_that_fails_keeps_the_old_file_and_leaves_no_temp_file(tmp_path, monkeypatch):
    path = store_path(tmp_path, WS)
    _filled_store(3).save(path)
    before = path.read_bytes()

    def half_written(f, **_arrays):
        f.write(b"PK\x03\x04 half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", half_written)
    with pytest.raises(OSError):
        _filled_store(7).save(path)
    assert path.read_bytes() == before
    assert os.listdir(path.parent) == [path.name]


# -- rollouts over a toy world ---------------------------------------------------------------------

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
