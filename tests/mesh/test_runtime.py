"""serve / call through a real router on loopback: replies, error replies, survival."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from protocol import keys
from protocol.codec import encode
from protocol.common import ErrorCode, NDArray
from protocol.mesh import HealthReply, HealthRequest
from protocol.oracle import DistanceReply, DistanceRequest
from protocol.sim import RenderReply, RenderRequest
from services.mesh.config import open_session
from services.mesh.runtime import (
    NoReply,
    RemoteError,
    Service,
    ServiceError,
    alive,
    ask,
    call,
    health_of,
    wait_for,
)


def _distance(req: DistanceRequest, workspace: str) -> DistanceReply:
    if workspace == "nowhere":
        raise ServiceError("not_found", f"no workspace {workspace}")
    if req.poses[0].x < -100:
        raise RuntimeError("handler bug")
    return DistanceReply(distances_m=[abs(p.x) + abs(p.y) for p in req.poses])


def _render(req: RenderRequest, workspace: str) -> RenderReply:
    n = req.poses.shape[0]
    return RenderReply(safe=NDArray.of(np.ones((n, 13), dtype=bool)))


@pytest.fixture
def service(router, mesh_cfg):
    svc = Service(open_session(mesh_cfg), "oracle", instance="test-1", prefix=mesh_cfg.prefix)
    svc.serve(keys.ORACLE_DISTANCE, _distance)
    svc.serve(keys.SIM_RENDER, _render)
    svc.ready()
    yield svc
    svc.close()


def _raw_get(session, key, payload: bytes):
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1
    return replies[0]


def _error_of(session, key, payload: bytes):
    from protocol.codec import decode_error

    reply = _raw_get(session, key, payload)
    assert reply.err is not None, "expected an error reply"
    return decode_error(reply.err.payload.to_bytes())


def _valid(x=1.0) -> DistanceRequest:
    return DistanceRequest(poses=[{"x": x, "y": -2.0, "psi": 0.0}])


def test_call_round_trips_through_serve(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    reply = call(client, key, _valid(), DistanceReply, timeout=5.0)
    assert reply.distances_m == [3.0]


def test_garbage_bytes_get_bad_request_and_service_keeps_serving(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    err = _error_of(client, key, b"\xc1\xff not msgpack")
    assert err.code == ErrorCode.bad_request
    assert call(client, key, _valid(), DistanceReply, timeout=5.0).distances_m == [3.0]


def test_missing_field_names_the_field(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    err = _error_of(client, key, msgpack.packb({"schema_version": 1, "poses": [{"x": 1.0, "psi": 0.0}]}))
    assert (err.code, err.field) == (ErrorCode.bad_request, "poses.0.y")
    assert "field required" in err.message
    assert call(client, key, _valid(), DistanceReply, timeout=5.0).distances_m == [3.0]


def test_unknown_field_names_the_field(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    err = _error_of(client, key, msgpack.packb({"schema_version": 1, "poses": [{"x": 1.0, "y": 0.0, "psi": 0.0}], "colour": "red"}))
    assert (err.code, err.field) == (ErrorCode.bad_request, "colour")
    assert call(client, key, _valid(), DistanceReply, timeout=5.0).distances_m == [3.0]


def test_wrong_version_gets_version_mismatch(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    err = _error_of(client, key, msgpack.packb({"schema_version": 99, "poses": [{"x": 1.0, "y": 0.0, "psi": 0.0}]}))
    assert (err.code, err.field) == (ErrorCode.version_mismatch, "schema_version")
    assert call(client, key, _valid(), DistanceReply, timeout=5.0).distances_m == [3.0]


def test_array_over_the_size_limit_is_refused_before_allocation(service, client, mesh_cfg):
    key = keys.SIM_RENDER.key(mesh_cfg.prefix, workspace="apartment")
    huge = {"dtype": "float64", "shape": [1 << 40, 3], "data": b"\x00" * 24}
    err = _error_of(client, key, msgpack.packb({"schema_version": 1, "poses": huge}, use_bin_type=True))
    assert (err.code, err.field) == (ErrorCode.bad_request, "poses")
    assert "over the limit" in err.message
    ok = call(client, key, RenderRequest(poses=NDArray.of(np.zeros((2, 3)))), RenderReply, timeout=5.0)
    assert ok.safe.to_numpy().shape == (2, 13)


def test_handler_exception_becomes_internal_and_service_survives(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    with pytest.raises(RemoteError) as info:
        call(client, key, _valid(x=-1000.0), DistanceReply, timeout=5.0)
    assert info.value.code == ErrorCode.internal and "handler bug" in str(info.value)
    assert call(client, key, _valid(), DistanceReply, timeout=5.0).distances_m == [3.0]


def test_service_error_carries_its_code(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="nowhere")
    with pytest.raises(RemoteError) as info:
        call(client, key, _valid(), DistanceReply, timeout=5.0)
    assert info.value.code == ErrorCode.not_found


def test_call_without_a_service_says_what_to_start(client, mesh_cfg):
    key = keys.SIM_STEP.key(mesh_cfg.prefix, workspace="apartment")
    with pytest.raises(NoReply, match=r"nothing serves .*/sim/apartment/step; is `lmdpgn serve sim --workspace NAME` running"):
        call(client, key, HealthRequest(), HealthReply, timeout=5.0)


def test_ask_takes_the_key_and_the_reply_model_from_the_endpoint(service, client, mesh_cfg):
    reply = ask(client, keys.ORACLE_DISTANCE, _valid(), timeout=5.0, prefix=mesh_cfg.prefix, workspace="apartment")
    assert isinstance(reply, DistanceReply) and reply.distances_m == [3.0]
    with pytest.raises(TypeError, match="takes DistanceRequest"):
        ask(client, keys.ORACLE_DISTANCE, HealthRequest(), prefix=mesh_cfg.prefix, workspace="apartment")


def test_health_counts_requests_and_errors(service, client, mesh_cfg):
    key = keys.ORACLE_DISTANCE.key(mesh_cfg.prefix, workspace="apartment")
    call(client, key, _valid(), DistanceReply, timeout=5.0)
    _error_of(client, key, b"junk")
    (h,) = [r for r in health_of(client, mesh_cfg.prefix) if r.service == "oracle"]
    assert (h.requests, h.errors) == (2, 1)
    assert key.replace("apartment", "*") in h.endpoints


def test_liveliness_lists_the_service_and_wait_for_returns(service, client, mesh_cfg):
    wait_for(client, ["oracle"], timeout=5.0, prefix=mesh_cfg.prefix)
    assert ("oracle", "test-1") in alive(client, mesh_cfg.prefix)


def test_wait_for_a_named_instance_waits_for_that_instance_not_its_service(service, client, mesh_cfg):
    wait_for(client, [("oracle", "test-1")], timeout=5.0, prefix=mesh_cfg.prefix)
    with pytest.raises(NoReply, match="oracle/test-2"):
        wait_for(client, [("oracle", "test-2")], timeout=0.5, prefix=mesh_cfg.prefix)


def test_a_service_is_not_live_before_ready(router, client, mesh_cfg):
    svc = Service(open_session(mesh_cfg), "teacher", instance="early", prefix=mesh_cfg.prefix)
    try:
        svc.serve(keys.ORACLE_DISTANCE, _distance)
        assert ("teacher", "early") not in alive(client, mesh_cfg.prefix)
        svc.ready()
        svc.ready()  # idempotent
        wait_for(client, ["teacher"], timeout=5.0, prefix=mesh_cfg.prefix)
    finally:
        svc.close()


def test_a_service_seen_live_answers_its_endpoints_at_once(router, client, mesh_cfg):
    # the CI race: a client that saw the token queried before the router knew the queryable
    for round_ in range(20):
        svc = Service(open_session(mesh_cfg), "oracle", instance=f"r{round_}", prefix=mesh_cfg.prefix)
        try:
            svc.serve(keys.ORACLE_DISTANCE, _distance)
            svc.ready()
            wait_for(client, ["oracle"], timeout=5.0, prefix=mesh_cfg.prefix)
            reply = ask(client, keys.ORACLE_DISTANCE, _valid(), timeout=5.0, prefix=mesh_cfg.prefix, workspace="w")
            assert reply.distances_m == [3.0]
        finally:
            svc.close()
        for _ in range(100):  # the closed instance's token is gone before the next round looks
            if not alive(client, mesh_cfg.prefix, "oracle", timeout=0.5):
                break


def test_closed_service_leaves_liveliness(router, client, mesh_cfg):
    svc = Service(open_session(mesh_cfg), "teacher", instance="gone", prefix=mesh_cfg.prefix)
    svc.ready()
    wait_for(client, ["teacher"], timeout=5.0, prefix=mesh_cfg.prefix)
    svc.close()
    assert ("teacher", "gone") not in alive(client, mesh_cfg.prefix)


def test_encode_of_a_valid_request_is_plain_msgpack(mesh_cfg):
    raw = msgpack.unpackb(encode(_valid()))
    assert raw == {"schema_version": 1, "poses": [{"x": 1.0, "y": -2.0, "psi": 0.0}], "robot": "paper"}
