"""Strict wire types (issue 10, item 2): what protocol/schema/ says is exactly what is accepted.

An integer field refuses ``true``, ``1.0`` and ``"1"``, a boolean field 0 and 1, a str field bin and
a bin field str, each with ``bad_request`` naming the field; a float field takes an integer (JSON
Schema's ``number`` admits one, and another language's encoder writes a whole float as an int).
The refused golden vectors (protocol/vectors/refused/, written by ``lmdpgn schema``) pin it for
every implementation; tests/conformance/check.mjs checks them from Node.js.
"""

from __future__ import annotations

import json

import msgpack
import pytest

from protocol import export
from protocol.codec import DecodeError, decode, encode, to_wire
from protocol.common import ErrorCode, ErrorReply
from protocol.examples import examples
from protocol.oracle import DistanceRequest
from protocol.sim import InfoReply

REFUSED = json.loads((export.VECTOR_DIR / "refused" / "index.json").read_text())["refused"]
MODELS = {m.__name__: m for m in export.message_models()}


def refusal(payload: dict | bytes, model) -> DecodeError:
    with pytest.raises(DecodeError) as info:
        decode(payload if isinstance(payload, bytes) else msgpack.packb(payload, use_bin_type=True), model)
    return info.value


def integer_fields() -> list[tuple[str, str]]:
    """(model, field) of every top-level field of every message whose schema says integer (or
    integer or null)."""
    out = []
    for name, model in MODELS.items():
        for field, node in model.model_json_schema()["properties"].items():
            kinds = {node.get("type")} | {a.get("type") for a in node.get("anyOf", [])}
            if "integer" in kinds:
                out.append((name, field))
    return out


@pytest.mark.parametrize("case", REFUSED, ids=lambda c: c["file"])
def test_every_refused_golden_vector_is_bad_request_naming_its_field(case):
    err = refusal((export.VECTOR_DIR / "refused" / case["file"]).read_bytes(), MODELS[case["model"]])
    assert (err.code.value, err.field) == (case["code"], case["field"]), err.message


@pytest.mark.parametrize("wrong", [True, 1.0, "1"], ids=["true", "1.0", "str 1"])
@pytest.mark.parametrize("model,field", integer_fields(), ids=lambda v: v if isinstance(v, str) else "")
def test_an_integer_field_refuses_true_a_float_and_a_string(model, field, wrong):
    wire = {**to_wire(examples()[model]), field: wrong}
    err = refusal(wire, MODELS[model])
    assert (err.code, err.field) == (ErrorCode.bad_request, field), err.message


@pytest.mark.parametrize("wrong", [0, 1, "true"])
def test_a_boolean_field_refuses_an_integer_and_a_string(wrong):
    err = refusal({**to_wire(examples()["DatasetRequest"]), "merged": wrong}, MODELS["DatasetRequest"])
    assert (err.code, err.field) == (ErrorCode.bad_request, "merged")


def test_a_str_field_refuses_bin_and_a_bin_field_refuses_str():
    err = refusal({**to_wire(examples()["ScoreRequest"]), "planner": b"oracle"}, MODELS["ScoreRequest"])
    assert (err.code, err.field) == (ErrorCode.bad_request, "planner")
    wire = to_wire(examples()["RenderRequest"])
    wire["poses"]["data"] = wire["poses"]["data"].decode("latin-1")
    err = refusal(wire, MODELS["RenderRequest"])
    assert (err.code, err.field) == (ErrorCode.bad_request, "poses.data")


def test_a_float_field_takes_an_integer_as_another_language_writes_a_whole_float():
    wire = {"schema_version": 1, "poses": [{"x": 2, "y": -1, "psi": 90}]}
    req = decode(msgpack.packb(wire), DistanceRequest)
    assert (req.poses[0].x, req.poses[0].y, req.poses[0].psi) == (2.0, -1.0, 90.0)
    assert all(type(v) is float for v in (req.poses[0].x, req.poses[0].y, req.poses[0].psi))


def test_a_float_field_refuses_a_boolean_and_a_string():
    for wrong in (True, "2.0"):
        err = refusal({"schema_version": 1, "poses": [{"x": wrong, "y": 0.0, "psi": 0.0}]}, DistanceRequest)
        assert (err.code, err.field) == (ErrorCode.bad_request, "poses.0.x")


def test_a_fixed_length_array_arrives_as_a_msgpack_array_and_keeps_its_length():
    wire = to_wire(examples()["InfoReply"])
    assert decode(encode(examples()["InfoReply"]), InfoReply) == examples()["InfoReply"]  # lists on the wire
    err = refusal({**wire, "origin": [0.0, 0.0, 0.0]}, InfoReply)
    assert (err.code, err.field) == (ErrorCode.bad_request, "origin")


def test_an_error_code_travels_as_its_value_and_nothing_else():
    wire = to_wire(ErrorReply(code=ErrorCode.not_found, message="m"))
    assert decode(msgpack.packb(wire), ErrorReply).code is ErrorCode.not_found
    for wrong in ("nope", 1, b"not_found"):
        err = refusal({**wire, "code": wrong}, ErrorReply)
        assert (err.code, err.field) == (ErrorCode.bad_request, "code")


def test_schema_version_of_a_wrong_type_is_bad_request_not_version_mismatch():
    for wrong in ("1", True, 1.0, None):
        err = refusal({"schema_version": wrong}, MODELS["HealthRequest"])
        assert (err.code, err.field) == (ErrorCode.bad_request, "schema_version")
    assert refusal({"schema_version": 2}, MODELS["HealthRequest"]).code == ErrorCode.version_mismatch
