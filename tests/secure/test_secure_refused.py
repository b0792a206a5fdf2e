"""Who the secure router lets in: a process with the mesh CA's certificate of its principal and
that principal's password, and nobody else (a real router with TLS, mutual certificates and
user/password on a free loopback port)."""

from __future__ import annotations

import pytest
import zenoh

from services.mesh import secure
from services.mesh.config import MeshUnreachable, from_tree
from services.mesh.runtime import alive


def _client(mesh, principal="operator", folder=None, **tls_or_auth):
    """A client config of ``principal`` with some TLS or user/password settings changed."""
    tree = secure.client_config(str(folder or mesh.creds), principal, [mesh.endpoint])
    for key, value in tls_or_auth.items():
        section = tree["transport"]["auth"]["usrpwd"] if key in ("user", "password") else tree["transport"]["link"]["tls"]
        if value is None:
            section.pop(key)
        else:
            section[key] = value
    return from_tree(tree)


def _refused(conf) -> bool:
    try:
        zenoh.open(conf).close()
    except zenoh.ZError:
        return True
    return False


def test_a_principal_with_its_certificate_and_password_is_let_in(secure_mesh):
    with secure_mesh.open("operator") as session:
        assert alive(session, secure_mesh.prefix, timeout=1.0) == []


def test_a_client_with_a_wrong_password_is_refused(secure_mesh):
    assert _refused(_client(secure_mesh, password="not-the-password"))


def test_a_client_with_another_principals_password_is_refused(secure_mesh):
    assert _refused(_client(secure_mesh, "student-rogue", password=secure.password(str(secure_mesh.creds), "sim")))


def test_a_client_without_a_password_is_refused(secure_mesh):
    tree = secure.client_config(str(secure_mesh.creds), "operator", [secure_mesh.endpoint])
    del tree["transport"]["auth"]
    assert _refused(from_tree(tree))


def test_a_client_without_the_mesh_ca_is_refused(secure_mesh, other_ca):
    # it cannot check the router's certificate, so it does not finish the handshake
    assert _refused(_client(secure_mesh, root_ca_certificate=str(other_ca / "ca.pem")))


def test_a_client_with_a_certificate_of_another_ca_is_refused(secure_mesh, other_ca):
    assert _refused(_client(secure_mesh, connect_certificate=str(other_ca / "operator.pem"),
                            connect_private_key=str(other_ca / "operator.key")))


def test_a_client_with_all_credentials_of_another_ca_is_refused(secure_mesh, other_ca):
    assert _refused(_client(secure_mesh, folder=other_ca, password=secure.password(str(secure_mesh.creds), "operator")))


def test_a_client_without_a_certificate_is_refused(secure_mesh):
    assert _refused(_client(secure_mesh, connect_certificate=None, connect_private_key=None, enable_mtls=False))


def test_a_plain_tcp_client_is_refused(secure_mesh):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{secure_mesh.endpoint.replace("tls/", "tcp/")}"]')
    assert _refused(conf)


def test_the_refusal_is_one_sentence_naming_the_principal_and_the_credentials(secure_mesh, other_ca):
    with pytest.raises(MeshUnreachable, match="principal 'sim'.*" + str(other_ca)):
        secure_mesh.open("sim", secure=str(other_ca))


def test_missing_credentials_are_named_before_connecting(secure_mesh, tmp_path):
    with pytest.raises(MeshUnreachable, match=r"ca\.pem is missing: run `make certs`"):
        secure_mesh.open("sim", secure=str(tmp_path))


def test_a_secure_client_will_not_connect_in_clear(secure_mesh):
    with pytest.raises(MeshUnreachable, match="tls/ endpoints only, not tcp/127.0.0.1:7447"):
        secure_mesh.open("operator", connect=["tcp/127.0.0.1:7447"])


def test_an_unknown_principal_has_no_credentials(secure_mesh):
    with pytest.raises(MeshUnreachable, match="intruder"):
        secure_mesh.open("intruder")

