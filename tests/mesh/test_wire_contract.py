"""What protocol/schema/ says about every message, held against real services through a real router
on loopback (issue 18): the schema's required fields are what a service needs, no more, no less;
a student declares the token the contract names.
"""

from __future__ import annotations

import json

import msgpack
import pytest

from protocol import export, keys
from protocol.codec import decode_error
from protocol.common import ErrorCode
from services.mesh.config import open_session
from services.mesh.runtime import Service, alive, wait_for

REQUESTS = ["HealthRequest", "InfoRequest", "ResetRequest"]
"""simulator requests whose required fields alone make a complete request"""


def schema(name: str) -> dict:
    return json.loads((export.SCHEMA_DIR / f"{name}.json").read_text())


def only_required(name: str) -> dict:
    # these requests require nothing but schema_version, whose value the schema fixes (const)
    s = schema(name)
    assert s["required"] == ["schema_version"], s["required"]
    return {"schema_version": s["properties"]["schema_version"]["const"]}


def key_of(name: str, mesh_cfg, instance: str) -> str:
    if name == "HealthRequest":
        return keys.HEALTH.key(mesh_cfg.prefix, service="sim", instance=instance)
    endpoint = {"InfoRequest": keys.SIM_INFO, "ResetRequest": keys.SIM_RESET}[name]
    return endpoint.key(mesh_cfg.prefix, workspace="apartment")


def first_reply(client, key: str, wire: dict):
    replies = list(client.get(key, payload=msgpack.packb(wire, use_bin_type=True), timeout=10.0))
    assert replies, f"nothing answered {key}"
    return replies[0]


@pytest.fixture
def sim_instance(sim, client, mesh_cfg) -> str:
    wait_for(client, ["sim"], timeout=10.0, prefix=mesh_cfg.prefix)
    return next(i for s, i in alive(client, mesh_cfg.prefix, "sim") if s == "sim")


@pytest.mark.parametrize("name", REQUESTS)
def test_a_request_of_its_schemas_required_fields_alone_is_answered(name, sim_instance, client, mesh_cfg):
    reply = first_reply(client, key_of(name, mesh_cfg, sim_instance), only_required(name))
    assert reply.ok is not None, decode_error(reply.err.payload.to_bytes()).message


@pytest.mark.parametrize("name", REQUESTS)
def test_a_request_without_schema_version_is_refused_naming_it_as_its_schema_requires_it(name, sim_instance, client,
                                                                                          mesh_cfg):
    reply = first_reply(client, key_of(name, mesh_cfg, sim_instance), {})
    assert reply.err is not None
    err = decode_error(reply.err.payload.to_bytes())
    assert (err.code, err.field) == (ErrorCode.bad_request, "schema_version")


def test_a_student_declares_the_liveliness_token_the_contract_names(router, client, mesh_cfg, tmp_path):
    from services.student.service import Student, serve_student

    assert "alive/student/{name}" in keys.STUDENT_ACT.doc
    session = open_session(mesh_cfg)
    with Service(session, "student", instance="contract", prefix=mesh_cfg.prefix) as svc:  # as main() wires it
        serve_student(svc, Student(session, "contract", tmp_path, mesh_cfg.prefix))
        wait_for(client, ["student"], timeout=10.0, prefix=mesh_cfg.prefix)
        assert ("student", "contract") in alive(client, mesh_cfg.prefix, "student")
