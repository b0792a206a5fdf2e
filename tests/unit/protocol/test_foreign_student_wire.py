"""The foreign student's wire (examples/foreign_student/wire.py) against the schema files and the
project's own codec: what it builds the project's models decode, what it reads it checks as
``protocol/schema/*.json`` says, and it takes both from the files at run time (issue 19, item 3)."""

from __future__ import annotations

import copy
import json
import shutil
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from protocol import codec
from protocol.common import ErrorCode, ErrorReply
from protocol.distill import DatasetRequest
from protocol.embedding import LmdEmbedRequest
from protocol.examples import examples, refused
from protocol.mesh import HealthReply
from protocol.student import StudentActReply

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "examples" / "foreign_student"))
from wire import Wire, WireError, array, nd  # noqa: E402

SCHEMA = ROOT / "protocol" / "schema"
VECTORS = sorted((ROOT / "protocol" / "vectors").glob("*.msgpack"))
wire = Wire()


def pack(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def test_it_finds_the_schema_folder_beside_itself():
    assert wire.folder.resolve() == SCHEMA.resolve() and wire.version == 1


@pytest.mark.parametrize("path", VECTORS, ids=lambda p: p.stem)
def test_every_golden_vector_decodes_and_encodes_back_byte_for_byte(path):
    body = wire.decode(path.read_bytes(), path.stem)
    assert body.pop("schema_version") == 1
    assert wire.encode(path.stem, **body) == path.read_bytes()


def test_what_the_student_sends_decodes_as_the_projects_models_with_keys_in_schema_order():
    maps = {"format": "raw", "array": nd(np.zeros((2, 16, 16, 3), np.uint8))}
    probs = np.full((2, 13), 1 / 13, np.float32)
    sent = {
        "DatasetRequest": (DatasetRequest, {"offset": 1024, "limit": 1024, "merged": True}),
        "LmdEmbedRequest": (LmdEmbedRequest, {"maps": maps, "k": 5}),
        "StudentActReply": (StudentActReply, {"actions": np.array([0, 12]).tolist(), "probs": probs}),
        "HealthReply": (HealthReply, {"service": "student", "instance": "x", "version": "v", "uptime_s": 1.5,
                                      "workspaces": ["apartment"], "requests": 3, "errors": 1, "endpoints": ["a", "b"]}),
        "ErrorReply": (ErrorReply, {"code": "bad_planner", "message": "late", "field": None}),
    }
    for name, (model, fields) in sent.items():
        payload = wire.encode(name, **fields)
        assert list(msgpack.unpackb(payload, raw=False)) == list(json.loads((SCHEMA / f"{name}.json").read_text())["properties"])
        decoded = codec.decode(payload, model)
        assert decoded.schema_version == 1, name
    assert codec.decode(wire.encode("ErrorReply", code="bad_planner", message="m"), ErrorReply).code == ErrorCode.bad_planner
    health = codec.decode(wire.encode("HealthReply", **sent["HealthReply"][1]), HealthReply)
    assert (health.host, health.pid, health.requests) == (None, None, 3)  # optional: a foreign student says neither
    np.testing.assert_array_equal(codec.decode(wire.encode("StudentActReply", **sent["StudentActReply"][1]),
                                               StudentActReply).probs.to_numpy(), probs)


@pytest.mark.parametrize("model,fields", [
    ("DatasetRequest", {"limit": 4097}),  # the schema's maximum
    ("DatasetRequest", {"offset": -1}),
    ("LmdEmbedRequest", {"maps": {"format": "png", "png": b""}, "k": 51}),
    ("StudentActReply", {"actions": [1.0]}),
    ("ErrorReply", {"code": "no_such_code", "message": "m"}),
    ("ErrorReply", {"message": "m"}),  # code required
    ("HealthRequest", {"verbose": True}),  # no such field
    ("StudentActReply", {"actions": [1], "probs": np.zeros(2, np.float16)}),  # not a wire dtype
])
def test_it_refuses_to_send_what_would_break_the_schema(model, fields):
    with pytest.raises(ValueError):
        wire.encode(model, **fields)


@pytest.mark.parametrize("case", refused(), ids=lambda c: c["name"])
def test_it_refuses_what_the_project_refuses_with_the_same_code_and_field(case):
    with pytest.raises(WireError) as info:
        wire.decode(pack(case["wire"]), case["model"])
    assert (info.value.code, info.value.field) == ("bad_request", case["field"]), info.value.message


def _reply(name: str) -> dict:
    return codec.to_wire(examples()[name])


def _broken_replies():
    """(label, model, wire dict, code, field): replies the student reads, each broken in one place."""
    ds = _reply("DatasetReply")
    cases = []
    for label, path, value, code in [
        ("sample_of_another_version", ("samples", 0, "schema_version"), 2, "version_mismatch"),
        ("next_offset_a_string", ("next_offset",), "1024", "bad_request"),
        ("sample_shift_a_float", ("samples", 0, "shift"), 1.0, "bad_request"),
        ("sample_merged_zero", ("samples", 0, "merged"), 0, "bad_request"),
        ("sample_lmd_not_bin", ("samples", 0, "lmd", "data"), "text", "bad_request"),
    ]:
        d = copy.deepcopy(ds)
        node = d
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value
        cases.append((label, "DatasetReply", d, code, ".".join(map(str, path))))
    d = copy.deepcopy(ds)
    del d["samples"][0]["target"]
    cases.append(("sample_without_target", "DatasetReply", d, "bad_request", "samples.0.target"))
    d = copy.deepcopy(ds)
    d["samples"][0]["extra"] = 1
    cases.append(("sample_with_an_unknown_field", "DatasetReply", d, "bad_request", "samples.0.extra"))
    emb = _reply("LmdEmbedReply")
    cases.append(("phi_not_a_list", "LmdEmbedReply", {**emb, "phi_deg": 12.0}, "bad_request", "phi_deg"))
    cases.append(("rre_dtype_unknown", "LmdEmbedReply", {**emb, "rre": {**emb["rre"], "dtype": "float16"}}, "bad_request",
                  "rre.dtype"))
    cases.append(("no_schema_version", "LmdEmbedReply", {k: v for k, v in emb.items() if k != "schema_version"},
                  "bad_request", "schema_version"))
    cases.append(("another_version", "LmdEmbedReply", {**emb, "schema_version": 2}, "version_mismatch", "schema_version"))
    cases.append(("error_of_an_unknown_code", "ErrorReply", {**_reply("ErrorReply"), "code": "oops"}, "bad_request", "code"))
    return cases


@pytest.mark.parametrize("label,model,body,code,field", _broken_replies(), ids=lambda x: x if isinstance(x, str) else "")
def test_it_refuses_a_reply_that_breaks_the_schema_as_the_project_does(label, model, body, code, field):
    with pytest.raises(WireError) as info:
        wire.decode(pack(body), model)
    assert (info.value.code, info.value.field) == (code, field), info.value.message
    with pytest.raises(codec.DecodeError) as theirs:  # the project's own decoder agrees it is broken
        codec.decode(pack(body), type(examples()[model]))
    # a nested message of another version fails the project's field check (bad_request naming it),
    # the outer one its version check (version_mismatch)
    assert theirs.value.code.value == ("bad_request" if label == "sample_of_another_version" else code)


def test_it_refuses_a_payload_that_is_not_msgpack_or_not_a_map():
    for payload in (b"\xc1", pack([1, 2])):
        with pytest.raises(WireError) as info:
            wire.decode(payload, "StudentActRequest")
        assert info.value.code == "bad_request"


def test_arrays_are_checked_for_dtype_dimensions_and_length():
    a = nd(np.ones((2, 13), bool))
    np.testing.assert_array_equal(array(a, "safe", "bool", 2), np.ones((2, 13), bool))
    for bad, dtype, ndim, field in [(a, "float32", 2, "safe"), (a, "bool", 1, "safe"),
                                    ({**a, "data": a["data"][:-1]}, "bool", 2, "safe.data")]:
        with pytest.raises(WireError) as info:
            array(bad, "safe", dtype, ndim)
        assert info.value.field == field


def test_it_reads_the_contract_at_run_time_from_a_folder_given_to_it(tmp_path):
    folder = tmp_path / "schema"
    shutil.copytree(SCHEMA, folder)
    spec = json.loads((folder / "DatasetRequest.json").read_text())
    spec["properties"]["limit"]["maximum"] = 8
    spec["properties"]["shard"] = {"anyOf": [{"type": "integer"}, {"type": "null"}], "default": None}
    (folder / "DatasetRequest.json").write_text(json.dumps(spec))
    theirs = Wire(folder)
    with pytest.raises(ValueError):
        theirs.encode("DatasetRequest", limit=9)
    assert list(msgpack.unpackb(theirs.encode("DatasetRequest", limit=8), raw=False)) == \
        ["schema_version", "offset", "limit", "merged", "shard"]
    assert list(msgpack.unpackb(wire.encode("DatasetRequest", limit=9), raw=False)) == \
        ["schema_version", "offset", "limit", "merged"]


def test_keys_come_from_the_index_with_the_prefix_replaced():
    assert wire.key("student/{name}/{workspace}/act", "p/q", name="n", workspace="w") == "p/q/student/n/w/act"
    assert wire.key("alive/{service}/{instance}", "lmdpgn", service="student", instance="n") == "lmdpgn/alive/student/n"
    with pytest.raises(KeyError):
        wire.key("student/{name}/act", "lmdpgn", name="n")
