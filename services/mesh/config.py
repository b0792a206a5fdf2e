"""Zenoh session configuration for every process of the mesh.

The embedded default: one router listening on ``tcp/127.0.0.1:7447`` (``lmdpgn router``) and
every service a ``client`` connected to it, multicast scouting off. Services are clients, not
peers, because peers connect directly to each other and bypass the router's access control
(DESIGN section 10). Overrides, strongest first: command-line flags, then the environment
(``LMDPGN_CONNECT``, ``LMDPGN_LISTEN`` as comma-separated endpoints, ``LMDPGN_ZENOH_CONFIG`` a
JSON5 file such as those in ``deploy/zenoh/``), then the default.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def _split(value: str | None) -> list[str]:
    return [v.strip() for v in (value or "").split(",") if v.strip()]


@dataclass
class MeshConfig:
    """Where a process meets the mesh."""

    connect: list[str] = field(default_factory=list)
    """endpoints to connect to (client) — default the embedded router"""
    listen: list[str] = field(default_factory=list)
    """endpoints to listen on (router) — default the embedded router's endpoint"""
    config_file: str | None = None
    """a Zenoh JSON5 configuration file; flags still override its endpoints"""
    prefix: str | None = None
    """key prefix (default ``lmdpgn``, or ``LMDPGN_PREFIX``)"""

    @classmethod
    def from_env(cls, connect: str | list[str] | None = None, listen: str | list[str] | None = None,
                 config_file: str | None = None, prefix: str | None = None) -> "MeshConfig":
        as_list = lambda v: _split(v) if isinstance(v, str) or v is None else list(v)  # noqa: E731
        return cls(
            connect=as_list(connect) or _split(os.environ.get("LMDPGN_CONNECT")),
            listen=as_list(listen) or _split(os.environ.get("LMDPGN_LISTEN")),
            config_file=config_file or os.environ.get("LMDPGN_ZENOH_CONFIG") or None,
            prefix=prefix or os.environ.get("LMDPGN_PREFIX") or None,
        )

    def endpoint_hint(self) -> str:
        return ", ".join(self.connect or self.listen or [DEFAULT_ENDPOINT])


def zenoh_config(cfg: MeshConfig, mode: str = "client") -> zenoh.Config:
    """A zenoh.Config for a ``client`` (services, tools) or the ``router``."""
    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise FileNotFoundError(f"Zenoh config file {path} does not exist")
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        listen = cfg.listen or ([] if cfg.config_file else [DEFAULT_ENDPOINT])
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if cfg.connect:
            conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    else:
        connect = cfg.connect or ([] if cfg.config_file else [DEFAULT_ENDPOINT])
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        # a client never listens: LMDPGN_LISTEN is the router's, even when both are exported
    return conf


class MeshUnreachable(RuntimeError):
    pass


def open_session(cfg: MeshConfig, mode: str = "client") -> zenoh.Session:
    """Open a session, turning Zenoh's failure into a sentence that says what to start."""
    try:
        return zenoh.open(zenoh_config(cfg, mode))
    except zenoh.ZError as exc:
        if mode == "router":
            raise MeshUnreachable(f"cannot start a Zenoh router listening on {cfg.endpoint_hint()}: {exc}") from None
        raise MeshUnreachable(
            f"cannot reach a Zenoh router at {cfg.endpoint_hint()} ({exc}); is `lmdpgn router` running (`make up`)?"
        ) from None
