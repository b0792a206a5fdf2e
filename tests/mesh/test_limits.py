"""Cost limits (issue 10, item 3): a request's size is checked against its budget before any
work, and a request over it is ``bad_request`` naming the field and the limit; sizes read from
a PNG header or an artefact file are checked before anything is decoded or allocated. The
limits live in protocol/limits.py; the JSON Schema states those it can.

Real services on a real router on loopback, wired as their ``main`` functions wire them; one
router serves the module, each test has its own key prefix.
"""

from __future__ import annotations

import io
import json
import shutil
import struct
import zipfile
import zlib

import numpy as np
import pytest
import torch

from protocol import keys, limits
from protocol.codec import DecodeError, decode, encode
from protocol.common import ErrorCode, Image, NDArray, Pose
from protocol.distill import DatasetRequest
from protocol.embedding import FpvEmbedRequest
from protocol.evaluate import ScoreRequest
from protocol.export import SCHEMA_DIR
from protocol.oracle import (
    BestActionRequest,
    DistanceRequest,
    RewardRequest,
    Transition,
)
from protocol.sim import ObserveSpec, RenderRequest, ResetRequest, StepRequest
from protocol.student import StudentActRequest
from protocol.teacher import RanksRequest
from services.distill.service import Datasets, serve_datasets
from services.distill.store import KdStore, StoreError, store_path
from services.embedding import service as embedding_service
from services.embedding.artefacts import artefact_path
from services.embedding.service import Embedder, serve_embedder
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, ask, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim import service as sim_service
from services.student.mlp import build_mlp
from services.student.service import Student, serve_student
from services.student.train import FORMAT as STUDENT_FORMAT
from services.student.train import (
    StudentError,
    load_student,
    save_student,
    student_path,
)
from services.teacher import service as teacher_service
from services.teacher.nnql import NNQL, NNQLError
from services.teacher.service import Teacher, serve_teacher
from services.teacher.train import teacher_path
from tests.mesh.conftest import one_router_per_module

WS = "apartment"
FREE = (2.0, 2.0)
"""a free point of the apartment, world frame, metres"""

mesh_cfg, router = one_router_per_module("limits")


def refused(session, prefix, endpoint, request, **params) -> RemoteError:
    with pytest.raises(RemoteError) as info:
        ask(session, endpoint, request, timeout=30.0, prefix=prefix, **params)
    assert info.value.code == ErrorCode.bad_request, info.value.error.message
    return info.value


def poses_array(n: int) -> np.ndarray:
    return np.tile(np.array([[FREE[0], FREE[1], 0.0]]), (n, 1))


@pytest.fixture
def on_sim(sim, client, mesh_cfg):
    wait_for(client, ["sim"], timeout=10.0, prefix=mesh_cfg.prefix)
    return sim


@pytest.fixture
def renders(monkeypatch):
    """Every rendering the simulator starts, counted (in process: the service runs in this one)."""
    calls = []
    real = sim_service.images
    monkeypatch.setattr(sim_service, "images", lambda kind, ws, poses, *a: calls.append(len(poses)) or real(kind, ws, poses, *a))
    return calls


# -- the simulator ---------------------------------------------------------------------------------

def test_a_render_whose_images_would_not_fit_a_reply_is_refused_before_anything_is_rendered(on_sim, client, mesh_cfg, renders):
    request = RenderRequest(poses=NDArray.of(poses_array(4096)), observe=ObserveSpec(fpv_size=224, local_map=False))
    err = refused(client, mesh_cfg.prefix, keys.SIM_RENDER, request, workspace=WS)
    assert err.field == "poses"
    assert str(limits.MAX_IMAGE_BATCH_BYTES) in err.error.message and "at most 445" in err.error.message
    assert renders == []


def test_a_reset_whose_images_would_not_fit_a_reply_starts_no_episode(on_sim, client, mesh_cfg, renders):
    before = len(on_sim.hosted[WS].table)
    request = ResetRequest(count=1024, seed=1, observe=ObserveSpec(local_map_size=255, fpv=False))
    err = refused(client, mesh_cfg.prefix, keys.SIM_RESET, request, workspace=WS)
    assert err.field == "count" and "local maps" in err.error.message
    assert len(on_sim.hosted[WS].table) == before and renders == []


def test_a_step_whose_images_would_not_fit_a_reply_moves_no_episode(on_sim, client, mesh_cfg):
    obs = ask(client, keys.SIM_RESET, ResetRequest(count=500, seed=2, observe=ObserveSpec(fpv=False, local_map=False)),
              timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS)
    ids = [s.episode for s in obs.states]
    request = StepRequest(episodes=ids, actions=[1] * len(ids), observe=ObserveSpec(fpv_size=224, local_map=False))
    err = refused(client, mesh_cfg.prefix, keys.SIM_STEP, request, workspace=WS)
    assert err.field == "episodes"
    assert all(on_sim.hosted[WS].table.get(i).steps == 0 for i in ids)


def test_a_render_pose_far_outside_the_workspace_is_refused_naming_it(on_sim, client, mesh_cfg, renders):
    poses = poses_array(5)
    poses[3, 0] = 1e300
    err = refused(client, mesh_cfg.prefix, keys.SIM_RENDER, RenderRequest(poses=NDArray.of(poses)), workspace=WS)
    assert err.field == "poses.3.x" and f"{limits.POSE_MARGIN_M:g} m" in err.error.message
    assert renders == []


def test_a_start_far_outside_the_workspace_is_refused_naming_it(on_sim, client, mesh_cfg):
    starts = [Pose(x=FREE[0], y=FREE[1], psi=0.0), Pose(x=FREE[0], y=-500.0, psi=0.0)]
    err = refused(client, mesh_cfg.prefix, keys.SIM_RESET, ResetRequest(count=2, starts=starts), workspace=WS)
    assert err.field == "starts.1.y"


def test_the_largest_render_the_budget_allows_is_answered(on_sim, client, mesh_cfg):
    n = limits.MAX_IMAGE_BATCH_BYTES // (128 * 128 * 3)
    reply = ask(client, keys.SIM_RENDER, RenderRequest(poses=NDArray.of(poses_array(n)), observe=ObserveSpec(
        fpv_size=128, local_map=False)), timeout=60.0, prefix=mesh_cfg.prefix, workspace=WS)
    assert reply.fpv.array.shape == [n, 128, 128, 3]


# -- the oracle ------------------------------------------------------------------------------------

@pytest.fixture
def oracle(on_sim, router, client, mesh_cfg):
    session = open_session(mesh_cfg)
    with Service(session, "oracle", prefix=mesh_cfg.prefix) as svc:
        serve_oracle(svc, Oracle(session, mesh_cfg.prefix, cache_dir=None))
        wait_for(client, ["oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield


def test_an_oracle_pose_far_outside_the_workspace_is_refused_naming_it(oracle, client, mesh_cfg):
    poses = [Pose(x=FREE[0], y=FREE[1], psi=0.0)] * 5
    poses[3] = Pose(x=5e5, y=FREE[1], psi=0.0)
    err = refused(client, mesh_cfg.prefix, keys.ORACLE_DISTANCE, DistanceRequest(poses=poses), workspace=WS)
    assert err.field == "poses.3.x"


def test_an_oracle_transition_far_outside_is_refused_naming_its_pose(oracle, client, mesh_cfg):
    near = Pose(x=FREE[0], y=FREE[1], psi=0.0)
    transitions = [Transition(before=near, after=near)] * 3
    transitions[2] = Transition(before=near, after=Pose(x=FREE[0], y=-50.0, psi=0.0))
    err = refused(client, mesh_cfg.prefix, keys.ORACLE_REWARD, RewardRequest(transitions=transitions), workspace=WS)
    assert err.field == "transitions.2.after.y"


def test_a_pose_just_off_the_map_is_answered_as_unreachable(oracle, client, mesh_cfg):
    reply = ask(client, keys.ORACLE_DISTANCE, DistanceRequest(poses=[Pose(x=-limits.POSE_MARGIN_M / 2, y=1.0, psi=0.0)]),
                timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS)
    assert reply.distances_m == [None]


# -- what the schema states is what decoding refuses -----------------------------------------------

_POSE = Pose(x=1.0, y=1.0, psi=0.0)
OVER = [
    (DistanceRequest, {"poses": [_POSE] * (limits.MAX_BATCH + 1)}, "poses"),
    (BestActionRequest, {"poses": [_POSE] * (limits.MAX_BEST_ACTION_POSES + 1)}, "poses"),
    (DistanceRequest, {"poses": [_POSE, _POSE, _POSE, Pose.model_construct(x=1e300, y=1.0, psi=0.0)]}, "poses.3.x"),
    (DistanceRequest, {"poses": [Pose.model_construct(x=1.0, y=1.0, psi=1e9)]}, "poses.0.psi"),
    (ResetRequest, {"count": limits.MAX_EPISODES + 1}, "count"),
    (ResetRequest, {"step_limit": limits.MAX_STEP_LIMIT + 1}, "step_limit"),
    (DatasetRequest, {"limit": limits.MAX_DATASET_PAGE + 1}, "limit"),
    (ScoreRequest, {"planner": "oracle", "episodes": limits.MAX_EPISODES + 1}, "episodes"),
    (ScoreRequest, {"planner": "oracle", "step_limit": limits.MAX_EVAL_STEP_LIMIT + 1}, "step_limit"),
]


@pytest.mark.parametrize("model,fields,field", OVER, ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_a_request_over_a_limit_the_schema_states_does_not_decode(model, fields, field):
    payload = encode(model.model_construct(**fields))
    with pytest.raises(DecodeError) as info:
        decode(payload, model)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, field)


@pytest.mark.parametrize("schema,path,word,value", [
    ("DistanceRequest", ("properties", "poses"), "maxItems", limits.MAX_BATCH),
    ("BestActionRequest", ("properties", "poses"), "maxItems", limits.MAX_BEST_ACTION_POSES),
    ("StepRequest", ("properties", "episodes"), "maxItems", limits.MAX_EPISODES),
    ("ResetRequest", ("properties", "count"), "maximum", limits.MAX_EPISODES),
    ("ScoreRequest", ("properties", "episodes"), "maximum", limits.MAX_EPISODES),
    ("DatasetRequest", ("properties", "limit"), "maximum", limits.MAX_DATASET_PAGE),
    ("DistanceRequest", ("$defs", "Pose", "properties", "x"), "maximum", limits.MAX_COORDINATE_M),
])
def test_the_json_schema_states_the_limit(schema, path, word, value):
    node = json.loads((SCHEMA_DIR / f"{schema}.json").read_text())
    for p in path:
        node = node[p]
    assert node[word] == value


# -- images and embeddings -------------------------------------------------------------------------

def png_claiming(width: int, height: int) -> bytes:
    """A small PNG file whose header claims ``width`` x ``height`` RGB pixels (its data is a few
    rows of zeros: a decoder would allocate the whole picture before finding out)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    rows = zlib.compress(b"\x00" * (1 + 3 * width) * 4)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", rows) + chunk(b"IEND", b"")


@pytest.fixture
def embedder(router, client, mesh_cfg, tmp_path, fpv_model):
    dst = artefact_path(tmp_path / "models", WS, "fpv")
    dst.parent.mkdir(parents=True)
    shutil.copy(fpv_model, dst)
    with Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix) as svc:
        serve_embedder(svc, Embedder(tmp_path))
        wait_for(client, ["embedding"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield dst


def test_a_png_whose_header_claims_16384_pixels_a_side_is_refused_before_decoding(embedder, client, mesh_cfg):
    png = png_claiming(16384, 16384)
    assert len(png) < 256 * 1024
    err = refused(client, mesh_cfg.prefix, keys.EMBED_FPV, FpvEmbedRequest(images=Image(format="png", png=png)), workspace=WS)
    assert err.field == "images.png" and "16384 x 16384" in err.error.message and str(limits.MAX_IMAGE_SIDE) in err.error.message


def test_embedding_images_over_the_input_pixel_budget_are_refused(embedder, client, mesh_cfg, monkeypatch):
    side = 32  # the tiny classifier's input (tests/mesh/conftest.py)
    monkeypatch.setattr(embedding_service, "MAX_FPV_EMBED_PIXELS", 4 * side * side)
    images = Image(format="raw", array=NDArray.of(np.zeros((5, side, side, 3), np.uint8)))
    err = refused(client, mesh_cfg.prefix, keys.EMBED_FPV, FpvEmbedRequest(images=images), workspace=WS)
    assert err.field == "images" and "at most 4" in err.error.message
    images = Image(format="raw", array=NDArray.of(np.zeros((4, side, side, 3), np.uint8)))
    assert ask(client, keys.EMBED_FPV, FpvEmbedRequest(images=images), timeout=30.0, prefix=mesh_cfg.prefix,
               workspace=WS).rre.shape == [4, 600]


def test_a_classifier_whose_metadata_claims_a_huge_input_is_not_ready_before_it_is_built(embedder, client, mesh_cfg):
    blob = torch.load(embedder, weights_only=True)
    blob["meta"]["input_size"] = 100_000
    torch.save(blob, embedder)
    images = Image(format="raw", array=NDArray.of(np.zeros((1, 32, 32, 3), np.uint8)))
    with pytest.raises(RemoteError) as info:
        ask(client, keys.EMBED_FPV, FpvEmbedRequest(images=images), timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS)
    assert info.value.code == ErrorCode.not_ready and "input_size 100000" in info.value.error.message


# -- teacher, student, data sets -------------------------------------------------------------------

def npz_claiming(path, **arrays) -> None:
    """An .npz whose members are headers alone: ``name=(shape, dtype)`` claims an array that
    the file does not hold (a compressed member can claim any size in a few bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as z:
        for name, (shape, dtype) in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array_header_2_0(buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                       "fortran_order": False, "shape": shape})
            z.writestr(f"{name}.npy", buf.getvalue())


@pytest.fixture
def teacher(router, client, mesh_cfg, tmp_path):
    session = open_session(mesh_cfg)
    with Service(session, "teacher", prefix=mesh_cfg.prefix) as svc:
        serve_teacher(svc, Teacher(session, tmp_path, mesh_cfg.prefix))
        wait_for(client, ["teacher"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield tmp_path


def test_teacher_states_times_centres_over_the_budget_are_refused(teacher, client, mesh_cfg, monkeypatch):
    rng = np.random.default_rng(0)
    NNQL.from_arrays(rng.random((16, 600), dtype=np.float32), rng.random((16, 13), dtype=np.float32)).save(
        teacher_path(teacher, WS), {"workspace": WS})
    monkeypatch.setattr(teacher_service, "MAX_TEACHER_PAIRS", 6 * 16)

    def ranks(n):
        return RanksRequest(states=NDArray.of(rng.random((n, 600), dtype=np.float32)), safe=NDArray.of(np.ones((n, 13), bool)))
    err = refused(client, mesh_cfg.prefix, keys.TEACHER_RANKS, ranks(7), workspace=WS)
    assert err.field == "safe" and "at most 6" in err.error.message
    assert ask(client, keys.TEACHER_RANKS, ranks(6), timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS).q.shape == [6, 13]


def test_a_teacher_file_claiming_ten_million_centres_is_not_ready_without_loading_it(teacher, client, mesh_cfg):
    npz_claiming(teacher_path(teacher, WS), format_version=((), "<U14"), centres=((10_000_000, 600), "float32"),
                 q=((10_000_000, 13), "float32"), counts=((10_000_000,), "int64"))
    request = RanksRequest(states=NDArray.of(np.zeros((1, 600), np.float32)), safe=NDArray.of(np.ones((1, 13), bool)))
    with pytest.raises(RemoteError) as info:
        ask(client, keys.TEACHER_RANKS, request, timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS)
    assert info.value.code == ErrorCode.not_ready
    with pytest.raises(NNQLError, match="claims 10000000 centres"):  # the headers refused it, not a failed read
        NNQL.load(teacher_path(teacher, WS))


def test_a_data_set_file_claiming_too_many_samples_is_not_ready_without_loading_it(router, client, mesh_cfg, tmp_path):
    n = limits.MAX_KD_SAMPLES + 1
    npz_claiming(store_path(tmp_path, WS), header=((), "<U10"), episode=((n,), "<U8"), step=((n,), "int64"),
                 lmd=((n, 50), "float32"), phi=((n,), "float64"), target=((n, 13), "float32"), safe=((n, 13), "bool"))
    with Service(open_session(mesh_cfg), "distill", prefix=mesh_cfg.prefix) as svc:
        serve_datasets(svc, Datasets(tmp_path))
        wait_for(client, ["distill"], timeout=10.0, prefix=mesh_cfg.prefix)
        with pytest.raises(RemoteError) as info:
            ask(client, keys.KD_DATASET, DatasetRequest(), timeout=30.0, prefix=mesh_cfg.prefix, workspace=WS)
    assert info.value.code == ErrorCode.not_ready
    with pytest.raises(StoreError, match=f"claims {n} samples"):
        KdStore.load(store_path(tmp_path, WS), WS)


def test_a_student_file_claiming_a_huge_input_is_not_ready_before_the_network_is_built(router, client, mesh_cfg, tmp_path):
    save_student(student_path(tmp_path, WS, "mlp"), build_mlp(), {"format": STUDENT_FORMAT, "workspace": WS, "name": "mlp",
                                                                  "d_in": 10**9})
    session = open_session(mesh_cfg)
    with Service(session, "student", instance="mlp", prefix=mesh_cfg.prefix) as svc:
        serve_student(svc, Student(session, "mlp", tmp_path, mesh_cfg.prefix))
        wait_for(client, ["student"], timeout=10.0, prefix=mesh_cfg.prefix)
        request = StudentActRequest(local_maps=Image(format="raw", array=NDArray.of(np.zeros((1, 51, 51, 3), np.uint8))),
                                    safe=NDArray.of(np.ones((1, 13), bool)))
        with pytest.raises(RemoteError) as info:
            ask(client, keys.STUDENT_ACT, request, timeout=30.0, prefix=mesh_cfg.prefix, name="mlp", workspace=WS)
    assert info.value.code == ErrorCode.not_ready
    with pytest.raises(StudentError, match="claims an input of 1000000000"):
        load_student(student_path(tmp_path, WS, "mlp"), WS)
