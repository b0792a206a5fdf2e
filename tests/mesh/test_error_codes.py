"""The right error code for a client's mistake, never ``internal`` (issue 10, item 1), in every
service: all seven serve here in one process (tests/mesh/whole_mesh.py) on one router per module.

- a key parameter that is a wildcard or cannot go into a key is ``bad_request`` naming it, before
  anything else, and no file path is built from it;
- a query on ``{prefix}/**`` or ``{prefix}/*/apartment/*`` gets no ``internal`` and logs no traceback;
- an empty or undecodable PNG is ``bad_request``;
- a Zenoh timeout (an error reply ``Timeout``) is a ``NoReply``, and a ``NoReply`` says what happened.
"""

from __future__ import annotations

import logging
import os
import shutil
import time

import msgpack
import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import decode_error, encode, to_wire
from protocol.common import ErrorCode, Image, NDArray, Pose
from protocol.embedding import FpvEmbedRequest, LmdEmbedRequest
from protocol.examples import examples
from protocol.mesh import HealthReply, HealthRequest
from protocol.oracle import DistanceRequest
from protocol.student import StudentActRequest
from protocol.teacher import ActRequest
from services.embedding.artefacts import artefact_path
from services.mesh.config import MeshConfig
from services.mesh.runtime import NoReply, call
from tests.mesh.whole_mesh import STUDENT, WS, tiny_lmd_model, whole_mesh, write_models

BAD_PARAMS = ["*", "**", "..", ".", "a$*", "café", "a b", "x" * 65]
"""key parameters that are wildcards (``*``, ``**``, ``a$*``) or cannot go into a key or a path"""

QUERY_ENDPOINTS = [ep for ep in keys.ENDPOINTS if ep.kind == "query" and ep is not keys.HEALTH and not ep.planned]
SAFE = np.array([[True] * 13])


@pytest.fixture(scope="module")
def mesh(module_router, fpv_model, tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("errors")
    write_models(data_dir, fpv_model, tiny_lmd_model(tmp_path_factory.mktemp("lmd")))
    cfg = MeshConfig(connect=module_router[0].connect, prefix=f"errors{os.getpid()}")
    with whole_mesh(cfg, data_dir) as m:
        yield m


def raw_key(mesh, ep: keys.Endpoint, **params: str) -> str:
    """The key with parameters put in unchecked (what a careless or hostile client can send); an
    ``instance`` is the simulator's (``sim/{ws}/at/{instance}/...``)."""
    fill = {"workspace": WS, "name": STUDENT, "instance": mesh.services["sim"].instance, **params}
    return f"{mesh.prefix}/" + ep.template.format(**{p: fill[p] for p in ep.params})


def replies(mesh, key: str, payload: bytes, timeout: float = 10.0) -> list[zenoh.Reply]:
    """Every reply (no consolidation: a wildcard key reaches many queryables)."""
    return list(mesh.session.get(key, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE))


def example_request(ep: keys.Endpoint) -> bytes:
    return encode(examples()[ep.request.__name__])


def served_by_star(ep: keys.Endpoint) -> bool:
    """The simulator declares one concrete key per workspace; the others one ``*`` for all."""
    return not ep.template.startswith("sim/")


@pytest.mark.parametrize("bad", BAD_PARAMS)
@pytest.mark.parametrize("ep", QUERY_ENDPOINTS, ids=lambda ep: ep.template)
def test_a_key_parameter_that_cannot_go_into_a_key_is_bad_request_naming_it(mesh, ep, bad):
    got = replies(mesh, raw_key(mesh, ep, workspace=bad), example_request(ep))
    reaches = served_by_star(ep) or bad in ("*", "**", "a$*")  # a wildcard reaches the concrete keys too
    assert len(got) >= 1 if reaches else got == []
    for r in got:
        assert r.err is not None, f"{ep.template} answered {bad!r}"
        err = decode_error(r.err.payload.to_bytes())
        # `**` spans chunks: it also reaches keys of another form (sim/{ws}/at/{instance}/info), named `key`
        assert err.code == ErrorCode.bad_request and err.field in (("workspace", "key") if bad == "**" else ("workspace",)), err


def test_a_dot_dot_workspace_builds_no_path_to_the_file_above_the_models(mesh):
    # the embedding service once read data/models/../fpv.pt: put a real classifier exactly there
    target = mesh.data_dir / "models" / ".." / "fpv.pt"
    shutil.copy(artefact_path(mesh.data_dir / "models", WS, "fpv"), target)
    try:
        (r,) = replies(mesh, raw_key(mesh, keys.EMBED_FPV, workspace=".."), example_request(keys.EMBED_FPV))
        assert r.err is not None and decode_error(r.err.payload.to_bytes()).field == "workspace"
    finally:
        target.unlink()
    with pytest.raises(ValueError, match="cannot go into a key"):
        artefact_path(mesh.data_dir / "models", "..", "fpv")


@pytest.mark.parametrize("ep", [e for e in QUERY_ENDPOINTS if served_by_star(e)], ids=lambda ep: ep.template)
def test_a_well_formed_unknown_workspace_is_not_found_or_not_ready_never_internal(mesh, ep):
    (r,) = replies(mesh, raw_key(mesh, ep, workspace="no_such_place"), example_request(ep), timeout=30.0)
    if r.ok is not None:  # the transfer module and the student answer from files alone: none here
        pytest.fail(f"{ep.template} answered a workspace it has no files for")
    assert decode_error(r.err.payload.to_bytes()).code in (ErrorCode.not_found, ErrorCode.not_ready)


@pytest.mark.parametrize("pattern", ["**", "*/apartment/*", "*/*/health", "sim/*/info"])
def test_a_wildcard_query_gets_no_internal_and_logs_no_traceback(mesh, pattern, caplog):
    caplog.set_level(logging.INFO)
    got = replies(mesh, f"{mesh.prefix}/{pattern}", encode(HealthRequest()))
    assert got, f"nothing answered {pattern}"
    for r in got:
        assert r.err is not None, f"a reply on {r.ok.key_expr} to a wildcard query"
        err = decode_error(r.err.payload.to_bytes())
        assert err.code == ErrorCode.bad_request and err.field in ("key", "workspace", "service"), err
    assert [rec for rec in caplog.records if rec.exc_info] == []
    # and every service still answers its health
    for name, svc in mesh.services.items():
        key = keys.HEALTH.key(mesh.prefix, service=name, instance=svc.instance)
        assert call(mesh.session, key, HealthRequest(), HealthReply).service == name


def _png_cases() -> dict[str, bytes]:
    return {"empty": b"", "not a png": b"GIF89a" + bytes(40), "png signature, garbage after": b"\x89PNG\r\n\x1a\n" + bytes(range(64))}


@pytest.mark.parametrize("case", list(_png_cases()))
@pytest.mark.parametrize("ep", [keys.EMBED_FPV, keys.EMBED_LMD, keys.TEACHER_ACT, keys.STUDENT_ACT], ids=lambda ep: ep.template)
def test_an_empty_or_undecodable_png_is_bad_request(mesh, ep, case):
    img = Image(format="png", png=_png_cases()[case])
    request = {keys.EMBED_FPV: lambda: FpvEmbedRequest(images=img), keys.EMBED_LMD: lambda: LmdEmbedRequest(maps=img),
               keys.TEACHER_ACT: lambda: ActRequest(images=img, safe=NDArray.of(SAFE)),
               keys.STUDENT_ACT: lambda: StudentActRequest(local_maps=img, safe=NDArray.of(SAFE))}[ep]()
    (r,) = replies(mesh, raw_key(mesh, ep), encode(request), timeout=30.0)
    assert r.err is not None
    err = decode_error(r.err.payload.to_bytes())
    top = {keys.EMBED_FPV: "images", keys.EMBED_LMD: "maps", keys.TEACHER_ACT: "images", keys.STUDENT_ACT: "local_maps"}[ep]
    assert err.code == ErrorCode.bad_request and err.field.split(".")[0] == top, err


def test_a_zenoh_timeout_is_a_no_reply_saying_the_time_ran_out(mesh):
    key = f"{mesh.prefix}/frozen/{os.getpid()}/health"
    # takes queries and never answers, as a frozen process does (declared on the client's own
    # session, so that it takes the very next query: no wait for the router to learn of it)
    frozen = mesh.session.declare_queryable(key, zenoh.handlers.FifoChannel(8), complete=True)
    try:
        # what Zenoh itself gives: an error reply whose payload is the bytes Timeout
        (r,) = replies(mesh, key, encode(HealthRequest()), timeout=0.3)
        assert r.err is not None and r.err.payload.to_bytes() == b"Timeout"
        t0 = time.monotonic()
        with pytest.raises(NoReply) as info:
            call(mesh.session, key, HealthRequest(), HealthReply, timeout=0.3)
        assert time.monotonic() - t0 >= 0.3
    finally:
        frozen.undeclare()
    assert info.value.reason == "timeout" and "time ran out" in str(info.value) and "within 0.3 s" in str(info.value)


def test_a_no_reply_for_a_key_nobody_serves_comes_at_once_saying_no_queryable_matched(mesh):
    key = keys.ORACLE_DISTANCE.key(f"{mesh.prefix}-nobody", workspace=WS)
    t0 = time.monotonic()
    with pytest.raises(NoReply) as info:
        call(mesh.session, key, DistanceRequest(poses=[Pose(x=2.0, y=2.0, psi=0.0)]), HealthReply, timeout=60.0)
    assert time.monotonic() - t0 < 5.0
    assert info.value.reason == "unmatched" and "no queryable matched" in str(info.value)
    assert "within" not in str(info.value) and "lmdpgn serve oracle" in str(info.value)



@pytest.mark.parametrize("wrong", [True, 1.0, "1"], ids=["true", "1.0", "str 1"])
def test_true_a_float_or_a_string_for_an_integer_field_is_bad_request_naming_it_on_the_wire(mesh, wrong):
    wire = {**to_wire(examples()["ResetRequest"]), "count": wrong, "starts": None}
    (r,) = replies(mesh, raw_key(mesh, keys.SIM_RESET), msgpack.packb(wire, use_bin_type=True))
    err = decode_error(r.err.payload.to_bytes())
    assert (err.code, err.field) == (ErrorCode.bad_request, "count"), err


def test_a_student_trained_on_another_descriptor_length_is_not_ready_naming_the_retrain_command(mesh):
    # artefacts of two trainings: the student's MLP takes a descriptor the embedding no longer gives
    from services.student.mlp import build_mlp, input_dim
    from services.student.train import FORMAT, load_student, save_student, student_path

    path = student_path(mesh.data_dir, WS, STUDENT)
    right, meta = load_student(path, WS)
    wrong = input_dim(right) + 1
    save_student(path, build_mlp(wrong), {**meta, "format": FORMAT, "d_in": wrong})
    try:
        request = StudentActRequest(local_maps=Image(format="raw", array=NDArray.of(np.zeros((1, 51, 51, 3), np.uint8))),
                                    safe=NDArray.of(SAFE))
        (r,) = replies(mesh, raw_key(mesh, keys.STUDENT_ACT), encode(request), timeout=30.0)
        err = decode_error(r.err.payload.to_bytes())
        assert err.code == ErrorCode.not_ready and f"lmdpgn train student --workspace {WS} --name {STUDENT}" in err.message
    finally:
        save_student(path, right, meta)
