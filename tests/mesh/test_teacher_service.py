"""The teacher service (``teacher/{ws}/ranks`` and ``act``) through a real router on loopback, with
the real simulator (images and safe masks from ``sim/{ws}/render``) and the real embedding service
serving a tiny FPV classifier (trained once per module, copied into each test's data folder).

Teacher tables are written by hand (``NNQL.from_arrays`` + ``save`` at ``teacher_path``), so that
every expected answer is known: a table whose centres all hold one Q row answers that row for any
state (the kernel weights sum to 1).

One router serves the module (opening one takes ~0.5 s here, and this module has 20 tests); each
test still has its own key prefix, services and data folder.
"""

from __future__ import annotations

import os
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from protocol import keys
from protocol.actions import NUM_ACTIONS
from protocol.common import ErrorCode, Image, NDArray
from protocol.embedding import FpvEmbedRequest
from protocol.sim import ObserveSpec, RenderRequest
from protocol.teacher import ActRequest, RanksRequest
from services.embedding.artefacts import artefact_path
from services.embedding.service import Embedder, serve_embedder
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, ask, wait_for
from services.teacher.nnql import NNQL
from services.teacher.ranks import best_safe_action, rank_targets, safe_ranks
from services.teacher.service import Teacher, serve_teacher
from services.teacher.train import teacher_path
from tests.mesh.conftest import one_router_per_module

WS = "apartment"
DIM = 600
FPV_SIZE = 32
POSES = np.array([[2.0 + 0.5 * i, 2.0, 30.0 * i] for i in range(4)])
"""free poses of the apartment: x m, y m, psi deg, world frame"""


mesh_cfg, router = one_router_per_module("teacher")


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path, fpv_model):
    """sim, embedding and teacher services on the test's mesh; the teacher's data folder is tmp_path."""
    dst = artefact_path(tmp_path / "models", WS, "fpv")
    dst.parent.mkdir(parents=True)
    shutil.copy(fpv_model, dst)
    emb = Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix)
    serve_embedder(emb, Embedder(tmp_path))
    teacher_session = open_session(mesh_cfg)
    svc = Service(teacher_session, "teacher", prefix=mesh_cfg.prefix)
    serve_teacher(svc, Teacher(teacher_session, tmp_path, mesh_cfg.prefix))
    wait_for(client, ["sim", "embedding", "teacher"], timeout=30.0, prefix=mesh_cfg.prefix)
    yield SimpleNamespace(session=client, data_dir=tmp_path, prefix=mesh_cfg.prefix)
    svc.close()
    emb.close()


def teacher_ask(mesh, endpoint, request, workspace: str = WS):
    return ask(mesh.session, endpoint, request, timeout=30.0, prefix=mesh.prefix, workspace=workspace)


def rendered(mesh) -> tuple[np.ndarray, np.ndarray]:
    """First-person images (uint8 (4, 32, 32, 3)) and safe masks (bool (4, 13)) at POSES, from the simulator."""
    reply = teacher_ask(mesh, keys.SIM_RENDER, RenderRequest(poses=NDArray.of(POSES), observe=ObserveSpec(
        fpv=True, fpv_size=FPV_SIZE, local_map=False)))
    return np.array(reply.fpv.array.to_numpy()), np.array(reply.safe.to_numpy())


def embedded(mesh, images: np.ndarray) -> tuple[np.ndarray, str]:
    reply = teacher_ask(mesh, keys.EMBED_FPV, FpvEmbedRequest(images=raw(images)))
    return np.array(reply.rre.to_numpy()), reply.model


def raw(images: np.ndarray) -> Image:
    return Image(format="raw", array=NDArray.of(images))


def write_teacher(mesh, centres: np.ndarray, q: np.ndarray, embedding_model: str | None = None) -> NNQL:
    table = NNQL.from_arrays(centres, q)
    meta = {"workspace": WS, "episodes": 0}
    if embedding_model is not None:
        meta["embedding_model"] = embedding_model
    table.save(teacher_path(mesh.data_dir, WS), meta)
    return table


def random_table(mesh, seed: int = 0, n: int = 16, **kw) -> NNQL:
    rng = np.random.default_rng(seed)
    centres = rng.dirichlet(np.ones(DIM) * 0.05, n).astype(np.float32)  # L1-normalised, as RRE states
    return write_teacher(mesh, centres, rng.normal(0.0, 1.0, (n, NUM_ACTIONS)).astype(np.float32), **kw)


def one_row_table(mesh, row: np.ndarray, n: int = 8, **kw) -> NNQL:
    """Every centre holds Q row ``row``: the table answers ``row`` for any state."""
    centres = np.random.default_rng(1).dirichlet(np.ones(DIM) * 0.05, n).astype(np.float32)
    return write_teacher(mesh, centres, np.tile(np.asarray(row, np.float32), (n, 1)), **kw)


def states_request(states: np.ndarray, safe: np.ndarray, cls=RanksRequest, **fields):
    return cls(states=NDArray.of(states), safe=NDArray.of(safe), **fields)


def masks(n: int, seed: int = 2) -> np.ndarray:
    safe = np.random.default_rng(seed).random((n, NUM_ACTIONS)) < 0.6
    safe[0] = False  # a row with no safe action
    safe[1] = True
    safe[2, :] = False
    safe[2, 5] = True  # one safe action
    return safe


# -- answers ---------------------------------------------------------------------------------------

def test_ranks_from_states_answer_the_tables_q_with_safe_ranks_and_rank_targets(mesh):
    table = random_table(mesh)
    rng = np.random.default_rng(3)
    states = (table.centres[rng.integers(0, table.n_centres, 6)] + rng.normal(0, 0.01, (6, DIM))).astype(np.float32)
    safe = masks(6)
    reply = teacher_ask(mesh, keys.TEACHER_RANKS, states_request(states, safe))
    q, ranks, targets = reply.q.to_numpy(), reply.ranks.to_numpy(), reply.targets.to_numpy()
    assert (q.shape, q.dtype, ranks.shape, ranks.dtype, targets.shape, targets.dtype) == (
        (6, 13), np.float32, (6, 13), np.int16, (6, 13), np.float32)
    np.testing.assert_allclose(q, table.q_values(states), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(ranks, safe_ranks(q, safe))
    np.testing.assert_array_equal(targets, rank_targets(ranks))
    has_safe = safe.any(axis=1)
    assert ((ranks == 0) == ~safe).all()  # 0 exactly where unsafe
    assert (ranks[has_safe].max(axis=1) == safe[has_safe].sum(axis=1)).all()  # ranks 1..#safe
    np.testing.assert_array_equal(np.argmax(ranks == 1, axis=1)[has_safe], best_safe_action(q, safe)[has_safe])
    np.testing.assert_allclose(targets.sum(axis=1), has_safe.astype(np.float32), rtol=0, atol=1e-6)
    assert (targets[~safe] == 0).all() and (targets[safe] > 0).all()


def test_ranks_from_images_equal_ranks_from_the_embedding_services_states(mesh):
    images, safe = rendered(mesh)
    states, model = embedded(mesh, images)
    random_table(mesh, embedding_model=model)
    by_states = teacher_ask(mesh, keys.TEACHER_RANKS, states_request(states, safe))
    by_images = teacher_ask(mesh, keys.TEACHER_RANKS, RanksRequest(images=raw(images), safe=NDArray.of(safe)))
    for f in ("q", "ranks", "targets"):
        np.testing.assert_array_equal(getattr(by_images, f).to_numpy(), getattr(by_states, f).to_numpy(), err_msg=f)


def test_act_answers_the_best_safe_action(mesh):
    row = np.arange(NUM_ACTIONS, dtype=np.float32) / 10  # Q rises with the index: 12 is best
    one_row_table(mesh, row)
    safe = np.ones((4, NUM_ACTIONS), bool)
    safe[1, 12] = False
    safe[2, 7:] = False
    safe[3] = False
    safe[3, [0, 3]] = True
    reply = teacher_ask(mesh, keys.TEACHER_ACT, states_request(np.full((4, DIM), 1 / DIM, np.float32), safe, ActRequest, temperature=0))
    assert reply.actions == [12, 11, 6, 3]


def test_act_from_images_answers_the_best_safe_action_at_each_pose(mesh):
    images, safe = rendered(mesh)
    _, model = embedded(mesh, images)
    row = np.arange(NUM_ACTIONS, dtype=np.float32)[::-1].copy() / 10  # Q falls with the index: 0 is best
    one_row_table(mesh, row, embedding_model=model)
    reply = teacher_ask(mesh, keys.TEACHER_ACT, ActRequest(images=raw(images), safe=NDArray.of(safe), temperature=0))
    assert reply.actions == [int(np.flatnonzero(s)[0]) if s.any() else 0 for s in safe]


def test_act_draws_from_the_rank_targets_by_the_students_rule_at_a_temperature(mesh):
    from services.core.draws import choose


    row = np.arange(NUM_ACTIONS, dtype=np.float32) / 10
    one_row_table(mesh, row)
    safe = masks(64, seed=5)
    draws = np.random.default_rng(6).random(64)
    x = np.full((64, DIM), 1 / DIM, np.float32)
    reply = teacher_ask(mesh, keys.TEACHER_ACT, states_request(x, safe, ActRequest, temperature=0.5, draws=NDArray.of(draws)))
    q = np.tile(row, (64, 1))
    want, _ = choose(rank_targets(safe_ranks(q, safe)), safe, 0.5, draws)
    assert reply.actions == want.tolist()
    assert reply.actions != best_safe_action(q, safe).tolist()  # it did draw


def test_act_without_a_temperature_draws_at_the_teachers_own(mesh):
    from protocol.teacher import TEACHER_ACT_TEMPERATURE
    from services.core.draws import choose


    row = np.arange(NUM_ACTIONS, dtype=np.float32) / 10
    one_row_table(mesh, row)
    safe, draws = np.ones((1, NUM_ACTIONS), bool), np.array([0.01])
    reply = teacher_ask(mesh, keys.TEACHER_ACT, states_request(np.full((1, DIM), 1 / DIM, np.float32), safe, ActRequest,
                                                               draws=NDArray.of(draws)))
    want, _ = choose(rank_targets(safe_ranks(row[None], safe)), safe, TEACHER_ACT_TEMPERATURE, draws)
    assert reply.actions == want.tolist() and reply.actions != [12]


@pytest.mark.parametrize("draws", [[1.0], [-0.1]], ids=["one", "negative"])
def test_act_with_draws_outside_0_1_is_bad_request_naming_draws(mesh, draws):
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32))
    request = states_request(np.full((1, DIM), 1 / DIM, np.float32), np.ones((1, NUM_ACTIONS), bool), ActRequest,
                             draws=NDArray.of(np.array(draws)))
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_ACT, request)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "draws")


# -- models ----------------------------------------------------------------------------------------

def test_a_workspace_without_a_model_is_not_ready_naming_the_train_command(mesh):
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, states_request(np.zeros((1, DIM), np.float32), np.ones((1, 13), bool)))
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn train teacher --workspace {WS}" in info.value.error.message


def test_a_corrupt_model_is_not_ready_naming_the_train_command(mesh):
    path = teacher_path(mesh.data_dir, WS)  # its folder holds the FPV model already
    path.write_bytes(b"not a table")
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_ACT, states_request(np.zeros((1, DIM), np.float32), np.ones((1, 13), bool), ActRequest))
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn train teacher --workspace {WS}" in info.value.error.message


def test_a_model_written_while_the_service_runs_is_served_without_restart(mesh):
    request = states_request(np.full((1, DIM), 1 / DIM, np.float32), np.ones((1, 13), bool), ActRequest, temperature=0)
    one_row_table(mesh, np.eye(NUM_ACTIONS, dtype=np.float32)[4])
    assert teacher_ask(mesh, keys.TEACHER_ACT, request).actions == [4]
    path = teacher_path(mesh.data_dir, WS)
    before = path.stat()
    one_row_table(mesh, np.eye(NUM_ACTIONS, dtype=np.float32)[9])
    # File times tick coarsely (a kernel tick, or seconds on some file systems): set the new
    # file's one second later so that this test is about reloading, not the clock. The same-tick
    # case is test_a_model_replaced_within_one_file_time_tick_is_served below.
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns + 1_000_000_000))
    assert teacher_ask(mesh, keys.TEACHER_ACT, request).actions == [9]


def test_a_model_replaced_within_one_file_time_tick_is_served(mesh):
    request = states_request(np.full((1, DIM), 1 / DIM, np.float32), np.ones((1, 13), bool), ActRequest, temperature=0)
    one_row_table(mesh, np.eye(NUM_ACTIONS, dtype=np.float32)[4])
    assert teacher_ask(mesh, keys.TEACHER_ACT, request).actions == [4]
    path = teacher_path(mesh.data_dir, WS)
    before = path.stat()
    one_row_table(mesh, np.eye(NUM_ACTIONS, dtype=np.float32)[9], n=9)
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))  # both writes in the same tick
    assert teacher_ask(mesh, keys.TEACHER_ACT, request).actions == [9]


def test_images_embedded_by_another_embedding_model_than_the_teachers_are_not_ready(mesh):
    images, safe = rendered(mesh)
    _, model = embedded(mesh, images)
    random_table(mesh, embedding_model="apartment__fpv__0__1")
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, RanksRequest(images=raw(images), safe=NDArray.of(safe)))
    assert info.value.code == ErrorCode.not_ready
    message = info.value.error.message
    assert "apartment__fpv__0__1" in message and model in message
    assert f"lmdpgn train teacher --workspace {WS}" in message


# -- bad requests ----------------------------------------------------------------------------------

def _valid(n: int = 2) -> tuple[np.ndarray, np.ndarray]:
    return np.full((n, DIM), 1 / DIM, np.float32), np.ones((n, NUM_ACTIONS), bool)


def _nan_states() -> RanksRequest:
    x, safe = _valid()
    x[1, 3] = np.nan
    return states_request(x, safe)


BAD = {
    "states-of-another-dim": (lambda: states_request(np.zeros((2, DIM - 1), np.float32), _valid()[1]), "states"),
    "states-not-float": (lambda: states_request(np.zeros((2, DIM), np.int32), _valid()[1]), "states"),
    "states-not-finite": (_nan_states, "states"),
    "safe-not-bool": (lambda: states_request(_valid()[0], _valid()[1].astype(np.uint8)), "safe"),
    "safe-of-another-shape": (lambda: states_request(_valid()[0], np.ones((2, 12), bool)), "safe"),
    "safe-1d": (lambda: states_request(_valid()[0], np.ones(13, bool)), "safe"),
    "safe-empty": (lambda: states_request(np.zeros((0, DIM), np.float32), np.ones((0, 13), bool)), "safe"),
    "fewer-safe-than-states": (lambda: states_request(_valid(3)[0], _valid(2)[1]), "states"),
    "more-safe-than-states": (lambda: states_request(_valid(2)[0], _valid(3)[1]), "states"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_a_bad_request_is_bad_request_naming_its_field_and_the_service_answers_the_next(mesh, case):
    make, field = BAD[case]
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32))
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, make())
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, field), info.value.error.message
    x, safe = _valid()
    assert teacher_ask(mesh, keys.TEACHER_ACT, states_request(x, safe, ActRequest, temperature=0)).actions == [12, 12]


def test_images_fewer_than_safe_masks_are_bad_request_on_images(mesh):
    images, safe = rendered(mesh)
    _, model = embedded(mesh, images)
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32), embedding_model=model)
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, RanksRequest(images=raw(images[:3]), safe=NDArray.of(safe)))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "images")


def test_one_raw_image_with_as_many_safe_masks_as_its_height_is_bad_request_on_images(mesh):
    images, _ = rendered(mesh)
    _, model = embedded(mesh, images)
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32), embedding_model=model)
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, RanksRequest(images=raw(images[0]), safe=NDArray.of(np.ones((FPV_SIZE, 13), bool))))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "images")


def _too_small_images() -> RanksRequest:
    return RanksRequest(images=raw(np.zeros((2, 4, 4, 3), np.uint8)), safe=NDArray.of(np.ones((2, NUM_ACTIONS), bool)))


def test_images_the_embedding_service_refuses_are_bad_request_on_images(mesh):
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32))
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, _too_small_images())
    assert info.value.code == ErrorCode.bad_request and info.value.field.startswith("images")


def test_images_the_embedding_service_refuses_name_their_field_as_in_the_teachers_request(mesh):
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32))
    with pytest.raises(RemoteError) as info:
        teacher_ask(mesh, keys.TEACHER_RANKS, _too_small_images())
    assert info.value.field == "images.array.shape"


# -- lmdpgn ranks, the command a person types ------------------------------------------------------

def _ranks_cli(mesh, mesh_cfg, capsys, *args: str) -> tuple[int, str, str]:
    from services.cli import main

    code = main(["ranks", "--workspace", WS, "--connect", mesh_cfg.connect[0], "--prefix", mesh.prefix, *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_ranks_command_prints_the_teachers_ranks_at_a_pose_as_json(mesh, mesh_cfg, capsys):
    row = np.arange(NUM_ACTIONS, dtype=np.float32)  # Q grows with the action index
    one_row_table(mesh, row)
    code, out, _ = _ranks_cli(mesh, mesh_cfg, capsys, "--pose", "2.0,2.0,0", "--json")
    assert code == 0
    import json

    r = json.loads(out)
    assert r["workspace"] == WS and r["pose"] == [2.0, 2.0, 0.0]
    safe = np.array([a["safe"] for a in r["actions"]])
    _, expected_safe = rendered(mesh)
    np.testing.assert_array_equal(safe, expected_safe[0])  # the simulator's mask at that pose
    ranks = np.array([a["rank"] for a in r["actions"]])
    np.testing.assert_array_equal(ranks, safe_ranks(row[None], safe[None])[0])
    assert [a["turn_deg"] for a in r["actions"]][:3] == [None, 0.0, 30.0]


def test_ranks_command_without_a_pose_ranks_a_random_start_and_prints_a_table(mesh, mesh_cfg, capsys):
    one_row_table(mesh, np.arange(NUM_ACTIONS, dtype=np.float32))
    code, out, _ = _ranks_cli(mesh, mesh_cfg, capsys, "--seed", "3")
    assert code == 0
    lines = out.strip().splitlines()
    assert lines[0].startswith(f"teacher ranks on {WS}, pose x ") and len(lines) == 2 + NUM_ACTIONS


def test_ranks_command_for_a_workspace_without_a_teacher_says_how_to_train_one_with_exit_code_2(mesh, mesh_cfg, capsys):
    code, out, err = _ranks_cli(mesh, mesh_cfg, capsys, "--pose", "2.0,2.0,0")
    assert code == 2 and out == ""
    assert "lmdpgn train teacher --workspace apartment" in err and "Traceback" not in err


def test_ranks_command_with_a_malformed_pose_is_one_sentence_and_exit_code_2(mesh, mesh_cfg, capsys):
    code, _, err = _ranks_cli(mesh, mesh_cfg, capsys, "--pose", "2.0,north")
    assert code == 2 and err.strip() == "lmdpgn: --pose takes x,y,psi (metres, metres, degrees)"
