"""The secure profile's access-control list, credentials and deploy files, as plain data: each
principal may do only its part, the subjects are disjoint, and the files in deploy/ are current."""

from __future__ import annotations

import itertools
import json
import stat
import subprocess
from pathlib import Path

import pytest
import yaml
import zenoh

from protocol import keys
from services.cli import build_parser
from services.cli.common import mesh_config
from services.mesh import secure, table
from services.mesh.config import MeshConfig, zenoh_config
from tests.secure.conftest import STUDENTS, make_certs

ROOT = Path(__file__).resolve().parents[2]
P = keys.DEFAULT_PREFIX
EVERYONE = secure.principals(STUDENTS)


def _intersect(a: str, b: str) -> bool:
    return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


def _declares(principal: str) -> list[str]:
    g = secure.grants(principal, P)
    return [*g.serve, *g.publish, *g.tokens]


def test_the_deploy_files_are_generated_from_the_table_and_the_keys():
    assert secure.check_deploy_files() == [], "run `python -m services.mesh.secure write`"


def test_every_service_of_the_table_is_a_principal():
    assert {r.name for r in table.SERVICES if r.name != "student"} | {"operator"} | {f"student-{s}" for s in STUDENTS} \
        == set(EVERYONE)


def test_no_two_principals_may_declare_on_intersecting_keys():
    for a, b in itertools.combinations(EVERYONE, 2):
        clashes = [(x, y) for x in _declares(a) for y in _declares(b) if _intersect(x, y)]
        assert not clashes, f"{a} and {b} may both declare {clashes}"


def test_every_endpoint_has_exactly_one_owner_and_a_service_owns_its_key_segment():
    for endpoint in keys.ENDPOINTS:
        if endpoint in (keys.ALIVE, keys.HEALTH):
            continue
        key = endpoint.key(P, **{p: "mlp" if p == "name" else "x" for p in endpoint.params})  # student mlp's own key
        owners = [n for n in EVERYONE if any(_intersect(key, k) for k in _declares(n))]
        assert len(owners) == 1, f"{endpoint.template} is declared by {owners}"


def test_the_subjects_are_disjoint_and_each_needs_both_a_password_and_a_certificate():
    subjects = secure.acl(EVERYONE, P)["subjects"]
    assert all(s["usernames"] == [s["id"]] and s["cert_common_names"] == [s["id"]] for s in subjects)
    assert len({s["id"] for s in subjects}) == len(subjects) == len(EVERYONE)


def test_access_is_denied_unless_a_rule_allows_it_and_no_rule_deletes_or_denies():
    acl = secure.acl(EVERYONE, P)
    assert (acl["enabled"], acl["default_permission"]) == (True, "deny")
    assert all(r["permission"] == "allow" and "delete" not in r["messages"] for r in acl["rules"])
    assert {r for p in acl["policies"] for r in p["rules"]} == {r["id"] for r in acl["rules"]}


def test_a_student_declares_only_under_its_name_asks_only_its_part_and_puts_nothing():
    g = secure.grants("student-mlp", P)
    assert all(k.startswith(f"{P}/student/mlp/") for k in g.serve) and g.tokens == (f"{P}/alive/student/mlp",)
    assert g.publish == ()
    allowed = [f"{P}/embed/**", f"{P}/teacher/*/ranks", f"{P}/eval/*/score", f"{P}/kd/*/dataset"]
    assert all(any(zenoh.KeyExpr(a).includes(zenoh.KeyExpr(k)) for a in allowed) for k in g.ask), g.ask
    assert not any(_intersect(k, f"{P}/sim/**") or _intersect(k, f"{P}/oracle/**") for k in g.ask)
    assert g.subscribe == (keys.KD_SAMPLES.pattern(P),)


def test_the_operator_asks_everything_and_declares_nothing():
    g = secure.grants("operator", P)
    assert (g.serve, g.publish, g.tokens) == ((), (), ())
    assert {e.pattern(P) for e in keys.ENDPOINTS if e.kind == "query"} == set(g.ask)


def test_what_a_service_asks_is_served_by_another():
    for name, endpoints in secure.ASKS.items():
        assert all(e.kind == "query" and e.template.split("/")[0] != table.by_name(name).segment for e in endpoints), name


def test_an_unknown_principal_is_named():
    with pytest.raises(secure.SecureConfigError, match="'intruder' is no principal"):
        secure.grants("intruder", P)


# -- credentials (deploy/certs/make_certs.sh) -------------------------------------------------

def test_every_principal_has_a_certificate_of_the_mesh_ca_a_private_key_and_a_password(creds):
    for name in EVERYONE:
        done = subprocess.run(["openssl", "verify", "-CAfile", str(creds / "ca.pem"), str(creds / f"{name}.pem")],
                              check=False, capture_output=True, text=True)
        assert done.returncode == 0, done.stdout + done.stderr
        assert stat.S_IMODE((creds / f"{name}.key").stat().st_mode) == 0o600
        assert len(secure.password(str(creds), name)) >= 32
    assert sorted(secure.users(str(creds))) == sorted(EVERYONE)


def test_the_router_certificate_names_loopback_and_the_hosts_asked_for(tmp_path):
    out = make_certs(tmp_path / "out", "operator", hosts="10.23.0.1 lab-router")
    text = subprocess.run(["openssl", "x509", "-in", str(out / "router.pem"), "-noout", "-ext", "subjectAltName"],
                          capture_output=True, text=True, check=True).stdout
    assert all(n in text for n in ("IP Address:127.0.0.1", "DNS:localhost", "IP Address:10.23.0.1", "DNS:lab-router"))


def test_making_the_certificates_again_keeps_the_ca_and_the_passwords(tmp_path):
    out = make_certs(tmp_path / "out", "operator")
    before = (out / "ca.pem").read_text(), secure.password(str(out), "operator")
    make_certs(out, "operator", "sim", hosts="lab-router")
    assert ((out / "ca.pem").read_text(), secure.password(str(out), "operator")) == before
    assert sorted(secure.users(str(out))) == ["operator", "sim"]


# -- how processes get their credentials ------------------------------------------------------

def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_a_secure_client_presents_its_principals_certificate_and_password(creds):
    conf = zenoh_config(MeshConfig(secure=str(creds), principal="teacher"), "client")
    assert _get(conf, "connect/endpoints") == [secure.TLS_DEFAULT_ENDPOINT]
    assert _get(conf, "transport/link/tls/connect_certificate") == str(creds / "teacher.pem")
    assert _get(conf, "transport/link/tls/enable_mtls") is True
    assert _get(conf, "transport/auth/usrpwd/user") == "teacher"
    assert _get(conf, "scouting/multicast/enabled") is False


def test_the_secure_router_checks_the_dictionarys_principals(creds):
    conf = zenoh_config(MeshConfig(secure=str(creds), prefix="p"), "router")
    assert _get(conf, "listen/endpoints") == [secure.TLS_DEFAULT_ENDPOINT]
    assert {s["id"] for s in _get(conf, "access_control/subjects")} == set(EVERYONE)


def test_LMDPGN_SECURE_1_is_the_repositorys_credentials_folder(monkeypatch):
    monkeypatch.setenv("LMDPGN_SECURE", "1")
    monkeypatch.delenv("LMDPGN_PRINCIPAL", raising=False)
    assert MeshConfig.from_env().secure == str(ROOT / "deploy" / "certs" / "out")


def test_the_plain_profile_is_the_default(monkeypatch):
    monkeypatch.delenv("LMDPGN_SECURE", raising=False)
    assert MeshConfig.from_env().secure is None


@pytest.mark.parametrize("argv, principal", [
    (["serve", "sim"], "sim"),
    (["serve", "student", "--name", "fast"], "student-fast"),
    (["train", "teacher", "--workspace", "apartment"], "teacher"),
    (["train", "student", "--workspace", "apartment", "--name", "fast"], "student-fast"),
    (["distill", "--workspace", "apartment"], "distill"),
    (["status"], None),  # the operator
    (["eval", "--planner", "oracle", "--workspace", "apartment", "--principal", "student-mlp"], "student-mlp"),
])
def test_each_command_presents_its_own_principal(argv, principal, monkeypatch):
    monkeypatch.delenv("LMDPGN_PRINCIPAL", raising=False)
    assert mesh_config(build_parser().parse_args(argv)).principal == principal


def test_a_service_presents_its_own_credentials_whatever_LMDPGN_PRINCIPAL_says(monkeypatch):
    monkeypatch.setenv("LMDPGN_PRINCIPAL", "student-mlp")
    assert mesh_config(build_parser().parse_args(["serve", "oracle"])).principal == "oracle"


# -- deploy/compose.yaml ----------------------------------------------------------------------

def test_the_compose_file_runs_every_service_of_the_table_on_the_secure_mesh():
    compose = yaml.safe_load((ROOT / "deploy" / "compose.yaml").read_text())
    services = compose["services"]
    commands = {name: " ".join(s["command"]) if isinstance(s["command"], list) else s["command"] for name, s in services.items()}
    for row in table.SERVICES:
        assert any(f"serve {row.name}" in c for c in commands.values()), row.name
    assert "router" in services
    for svc in services.values():
        assert svc["environment"]["LMDPGN_SECURE"] == "/certs"
        assert "tls/" in json.dumps(svc)
