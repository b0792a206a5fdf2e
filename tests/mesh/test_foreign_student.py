"""The foreign student (examples/foreign_student/student.py) as a real process on a real mesh: it
downloads the real transfer module's data set (``Datasets`` over a ``KdStore`` written here),
trains, and serves ``student/{name}/{ws}/act`` through a fake ``embed/{ws}/lmd``
(``tests.fakes.FakeLmd``) that reads the place and phi from each local map's corner pixel (red =
place, green = m, blue = 14 + j: ``phi = 30*m + j`` degrees, j in -14..14), so that no torch model
is needed.

The data set: ``PLACES`` places, each with its own descriptor (5 non-zero entries, as the embedding's
top-5), canonical safe mask and best canonical action; its samples' targets are peaked on the best
action over the safe ones. The student is started with ``python -I`` from the test's folder, so that
nothing of the project is importable to it.

One process serves the module (its start costs seconds); the SIGTERM test, last in the file, ends it.
"""

from __future__ import annotations

import ast
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from protocol import keys
from protocol.actions import canonical_to_robot_actions, robot_to_canonical_actions
from protocol.codec import decode_error, encode
from protocol.common import ErrorCode, Image, NDArray, Pose
from protocol.mesh import HealthReply, HealthRequest
from protocol.sim import EpisodeState, Observations
from protocol.student import StudentActReply, StudentActRequest
from services.distill.service import Datasets, serve_datasets
from services.distill.store import KdStore, store_path
from services.evaluate.episodes import StudentPlanner
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import RemoteError, Service, alive, ask
from tests.child import stop, wait_live
from tests.conftest import free_port
from tests.fakes import FakeLmd, corner_maps, raw

WS = "apartment"
NAME = "numpy_softmax"
STUDENT = Path(__file__).resolve().parents[2] / "examples" / "foreign_student" / "student.py"
PLACES = 10

_rng = np.random.default_rng(5)
DESC = np.zeros((PLACES, 50), np.float32)
for _p in range(PLACES):
    _w = 1.0 / np.arange(1, 6)
    DESC[_p, _rng.choice(50, 5, replace=False)] = _w / _w.sum()
SAFE = _rng.random((PLACES, 13)) < 0.6
BEST = _rng.integers(0, 13, PLACES)
SAFE[np.arange(PLACES), BEST] = True
"""canonical frame: each place's safe mask and best action"""


def write_store(data_dir: Path, per_place: int = 6) -> KdStore:
    rng = np.random.default_rng(6)
    st = KdStore(workspace=WS, meta={"rounds": 1})
    for i in range(PLACES * per_place):
        p = i % PLACES
        t = np.where(SAFE[p], 0.02, 0.0)
        t[BEST[p]] = 1.0
        st.add(f"kd-0-{i // 4}", i % 4, DESC[p], float(rng.uniform(-180.0, 540.0)), (t / t.sum()).astype(np.float32), SAFE[p])
    st.save(store_path(data_dir, WS))
    return st


class Mesh:
    def __init__(self, cfg: MeshConfig, session, proc: subprocess.Popen, err: Path):
        self.cfg, self.session, self.proc, self.err = cfg, session, proc, err

    @property
    def prefix(self) -> str:
        return self.cfg.prefix

    def stderr(self) -> str:
        return self.err.read_text()

    def act(self, local_maps: Image, safe: np.ndarray, temperature: float | None = 0.0, draws=None) -> StudentActReply:
        """Its reply; greedy (temperature 0) unless told otherwise."""
        req = StudentActRequest(local_maps=local_maps, safe=NDArray.of(safe), temperature=temperature,
                                draws=None if draws is None else NDArray.of(np.asarray(draws)))
        return ask(self.session, keys.STUDENT_ACT, req, timeout=20.0, prefix=self.prefix, name=NAME, workspace=WS)

    def live(self) -> bool:
        return ("student", NAME) in alive(self.session, self.prefix, "student", timeout=1.0)


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    """Router, the real distill Datasets, the fake embedding and the foreign student process."""
    folder = tmp_path_factory.mktemp("foreign")
    write_store(folder)
    cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{free_port()}"], prefix="foreign")
    router = open_session(MeshConfig(listen=cfg.connect, prefix=cfg.prefix), mode="router")
    distill = Service(open_session(cfg), "distill", prefix=cfg.prefix)
    serve_datasets(distill, Datasets(folder))
    emb = Service(open_session(cfg), "embedding", prefix=cfg.prefix)
    emb.serve(keys.EMBED_LMD, FakeLmd(DESC))
    emb.ready()
    session = open_session(cfg)
    err = folder / "student.err"
    with open(err, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-I", str(STUDENT), "--name", NAME, "--workspace", WS, "--connect",
                                 cfg.connect[0], "--prefix", cfg.prefix, "--iters", "100", "--max-seconds", "60", "--wait", "30"],
                                cwd=folder, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT)
    m = Mesh(cfg, session, proc, err)
    try:
        wait_live(proc, m.live, f"token alive/student/{NAME}", m.stderr)
        yield m
    finally:
        stop(proc)
        session.close()
        emb.close()
        distill.close()
        router.close()


def _rows(seed: int, n: int = 20):
    rng = np.random.default_rng(seed)
    return rng.integers(0, PLACES, n), rng.integers(0, 12, n), rng.integers(-14, 15, n), rng.random((n, 13)) < 0.6


# -- the file --------------------------------------------------------------------------------------

def test_the_foreign_student_imports_only_the_standard_library_zenoh_msgpack_and_numpy():
    names = set()
    for path in (STUDENT, STUDENT.with_name("wire.py")):  # wire.py: its reader of protocol/schema/*.json
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, "a relative import"
                names.add(node.module.split(".")[0])
    assert {"zenoh", "msgpack", "numpy", "wire"} <= names
    assert names - {"zenoh", "msgpack", "numpy", "wire"} <= set(sys.stdlib_module_names), names - set(sys.stdlib_module_names)


# -- answers ---------------------------------------------------------------------------------------

def test_replies_decode_as_student_act_replies_with_safe_actions_and_masked_probabilities(mesh):
    places, m, jitter, safe = _rows(1)
    safe[0] = False
    reply = mesh.act(raw(corner_maps(places, m, jitter)), safe)
    assert isinstance(reply, StudentActReply) and len(reply.actions) == len(places)
    p = reply.probs.to_numpy()
    assert p.dtype == np.float32 and p.shape == (len(places), 13)
    assert reply.actions[0] == 0 and (p[0] == 0).all()
    assert all(safe[i, a] for i, a in enumerate(reply.actions) if safe[i].any())
    assert (p[~safe] == 0).all()
    np.testing.assert_allclose(p[1:].sum(axis=1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(reply.actions[1:], np.argmax(p[1:], axis=1))


def test_rows_carried_back_to_the_canonical_frame_are_the_same_at_every_phi(mesh):
    m = np.arange(12)
    jitter = np.array([0, 14, -14, 7, -7, 3, -3, 10, -10, 1, -1, 5])
    phi = 30.0 * m + jitter
    for place in range(PLACES):
        canon_safe = SAFE[place][None].repeat(12, axis=0)
        robot_safe = canonical_to_robot_actions(canon_safe, phi)
        reply = mesh.act(raw(corner_maps(np.full(12, place), m, jitter)), robot_safe)
        back = robot_to_canonical_actions(reply.probs.to_numpy(), phi)
        np.testing.assert_allclose(back, back[:1].repeat(12, axis=0), rtol=1e-6, atol=1e-8, err_msg=f"place {place}")
        one_hot = np.zeros((12, 13))
        one_hot[np.arange(12), reply.actions] = 1
        canon_actions = np.argmax(robot_to_canonical_actions(one_hot, phi), axis=1)
        assert (canon_actions == canon_actions[0]).all(), f"place {place}: {canon_actions}"


def test_the_answer_is_the_data_sets_best_action_carried_into_the_robot_frame(mesh):
    places = np.repeat(np.arange(PLACES), 12)
    m = np.tile(np.arange(12), PLACES)
    phi = 30.0 * m
    reply = mesh.act(raw(corner_maps(places, m)), canonical_to_robot_actions(SAFE[places], phi))
    best = BEST[places]
    assert reply.actions == np.where(best == 0, 0, 1 + (best - 1 + m) % 12).tolist()


def test_the_student_planner_scores_the_foreign_student_by_its_name(mesh):
    places, m, jitter, safe = _rows(2, 5)
    states = [EpisodeState(episode=f"eval-0-{i}", step=0, pose=Pose(x=0.0, y=0.0, psi=0.0), safe=s.tolist(), collided=False,
                           done=False, success=False, path_length_m=0.0, collisions=0) for i, s in enumerate(safe)]
    obs = Observations(workspace=WS, states=states, local_map=raw(corner_maps(places, m, jitter)))
    planner = StudentPlanner(mesh.session, WS, student=NAME, prefix=mesh.prefix, temperature=0.0)
    assert planner.act(states, obs, list(range(5))) == mesh.act(obs.local_map, safe).actions


def test_at_a_temperature_the_foreign_student_draws_by_the_requests_draws_as_the_schema_says(mesh):
    places, m, jitter, safe = _rows(3, 40)
    draws = np.random.default_rng(3).random(len(places))
    reply = mesh.act(raw(corner_maps(places, m, jitter)), safe, temperature=0.5, draws=draws)
    p = reply.probs.to_numpy().astype(np.float64)
    for a, row, s, u in zip(reply.actions, p, safe, draws):
        if not s.any():
            assert a == 0
            continue
        w = np.where(s, row, 0.0) ** 2  # p^(1/T), T = 0.5
        cum = np.cumsum(w)
        assert a == int(np.flatnonzero(cum > u * cum[-1])[0]), (a, row, u)


@pytest.mark.parametrize("field,value", [("temperature", -1.0), ("temperature", True), ("draws", "x")])
def test_a_bad_temperature_or_draws_is_bad_request_on_its_field(mesh, field, value):
    places, m, jitter, safe = _rows(4, 2)
    req = StudentActRequest(local_maps=raw(corner_maps(places, m, jitter)), safe=NDArray.of(safe))
    wire = msgpack.unpackb(encode(req), raw=False)
    wire[field] = value
    err = _raw_query(mesh, msgpack.packb(wire, use_bin_type=True))
    assert (err.code, err.field) == (ErrorCode.bad_request, field), err.message


# -- errors and health -----------------------------------------------------------------------------

def _raw_query(mesh, payload: bytes):
    """The ErrorReply of a query whose payload is not a valid request."""
    key = keys.STUDENT_ACT.key(mesh.prefix, name=NAME, workspace=WS)
    replies = list(mesh.session.get(key, payload=payload, timeout=10.0))
    assert len(replies) == 1 and replies[0].err is not None
    return decode_error(replies[0].err.payload.to_bytes())


def test_a_safe_mask_of_the_wrong_shape_is_bad_request_on_safe_then_a_good_request_is_answered(mesh):
    with pytest.raises(RemoteError) as info:
        mesh.act(raw(corner_maps([0, 1], [0, 0])), np.ones((2, 12), bool))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "safe")
    assert len(mesh.act(raw(corner_maps([0, 1], [0, 0])), np.ones((2, 13), bool)).actions) == 2


def test_a_payload_without_schema_version_is_bad_request_on_schema_version_then_a_good_request_is_answered(mesh):
    err = _raw_query(mesh, msgpack.packb({"local_maps": None, "safe": None}))
    assert (err.code, err.field) == (ErrorCode.bad_request, "schema_version")
    assert len(mesh.act(raw(corner_maps([3], [4])), np.ones((1, 13), bool)).actions) == 1


def test_a_payload_that_is_not_msgpack_is_bad_request_then_a_good_request_is_answered(mesh):
    err = _raw_query(mesh, b"\xc1 not msgpack")
    assert err.code == ErrorCode.bad_request
    assert len(mesh.act(raw(corner_maps([3], [4])), np.ones((1, 13), bool)).actions) == 1


def test_local_maps_the_embedding_refuses_are_bad_request_on_local_maps(mesh):
    bad = corner_maps([0], [0])
    bad[0, 0, 0, 0] = PLACES  # a place the fake does not know
    with pytest.raises(RemoteError) as info:
        mesh.act(raw(bad), np.ones((1, 13), bool))
    assert info.value.code == ErrorCode.bad_request and info.value.field.startswith("local_maps")


def test_health_answers_a_health_reply_that_counts_requests(mesh):
    ask_health = lambda: ask(mesh.session, keys.HEALTH, HealthRequest(), timeout=10.0, prefix=mesh.prefix,  # noqa: E731
                             service="student", instance=NAME)
    before = ask_health()
    assert isinstance(before, HealthReply)
    assert (before.service, before.instance, before.workspaces) == ("student", NAME, [WS])
    mesh.act(raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    after = ask_health()
    assert after.requests >= before.requests + 2  # the act and this health query
    assert after.uptime_s > before.uptime_s


def test_the_foreign_student_finds_the_data_sets_shifts_consistent_with_their_phis(mesh):
    text = mesh.stderr()
    assert "downloaded 10 samples" in text and "they stand for 60 raw samples" in text  # the merged set: one per place
    assert "the frame convention differs" not in text and "unusable samples" not in text


# -- last: the end of the process ------------------------------------------------------------------

def test_sigterm_ends_the_student_with_exit_0_and_its_token_disappears(mesh):
    assert mesh.live()
    mesh.proc.send_signal(signal.SIGTERM)
    assert mesh.proc.wait(15) == 0, mesh.stderr()[-3000:]
    deadline = time.monotonic() + 10.0
    while mesh.live():
        assert time.monotonic() < deadline, "the token alive/student/NAME is still there 10 s after exit"
        time.sleep(0.05)
    assert "Traceback" not in mesh.stderr()
