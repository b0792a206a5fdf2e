"""Zenoh configuration: defaults, overrides, and the shipped deploy files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.mesh.config import DEFAULT_ENDPOINT, MeshConfig, zenoh_config

DEPLOY = Path(__file__).resolve().parents[3] / "deploy" / "zenoh"


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_default_client_connects_to_the_embedded_router():
    conf = zenoh_config(MeshConfig(), "client")
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert _get(conf, "scouting/multicast/enabled") is False


def test_router_listens_on_loopback_by_default():
    conf = zenoh_config(MeshConfig(), "router")
    assert _get(conf, "listen/endpoints") == [DEFAULT_ENDPOINT]


def test_environment_overrides_the_default(monkeypatch):
    monkeypatch.setenv("LMDPGN_CONNECT", "tcp/127.0.0.1:9000, tcp/127.0.0.1:9001")
    cfg = MeshConfig.from_env()
    assert cfg.connect == ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001"]


def test_flag_overrides_the_environment(monkeypatch):
    monkeypatch.setenv("LMDPGN_CONNECT", "tcp/127.0.0.1:9000")
    assert MeshConfig.from_env(connect="tcp/127.0.0.1:9100").connect == ["tcp/127.0.0.1:9100"]


def test_a_client_never_listens_even_with_LMDPGN_LISTEN_set():
    conf = zenoh_config(MeshConfig(listen=["tcp/127.0.0.1:9200"]), "client")
    assert _get(conf, "listen/endpoints") != ["tcp/127.0.0.1:9200"]


@pytest.mark.parametrize("name", sorted(p.name for p in DEPLOY.glob("*.json5")))
def test_shipped_deploy_files_load(name):
    conf = zenoh_config(MeshConfig(config_file=str(DEPLOY / name)), "router" if name.startswith("router") else "client")
    assert _get(conf, "scouting/multicast/enabled") is False


def test_missing_config_file_is_named():
    with pytest.raises(FileNotFoundError, match="nope.json5"):
        zenoh_config(MeshConfig(config_file="nope.json5"), "client")
