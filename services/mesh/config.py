"""Zenoh session configuration for every process of the mesh.

The embedded default: one router listening on ``tcp/127.0.0.1:7447`` (``lmdpgn router``) and
every service a ``client`` connected to it, multicast scouting off. Services are clients, not
peers, because peers connect directly to each other and bypass the router's access control
(docs/design.md §10). Overrides, strongest first: command-line flags, then the environment
(``LMDPGN_CONNECT``, ``LMDPGN_LISTEN`` as comma-separated endpoints, ``LMDPGN_ZENOH_CONFIG`` a
JSON5 file such as those in ``deploy/zenoh/``), then the default.

The secure profile (``LMDPGN_SECURE`` or ``--secure``: a credentials folder from ``make certs``,
``1`` for deploy/certs/out) adds TLS with mutual certificates, user/password and, on the router,
the access-control list of services/mesh/secure.py; its default endpoint is
``tls/127.0.0.1:7447``. A process presents its ``principal``'s credentials: a service its own
(``lmdpgn serve sim`` is ``sim``), a tool ``operator`` unless ``LMDPGN_PRINCIPAL`` says otherwise.
"""

from __future__ import annotations

import errno
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from services.mesh import secure as secure_mod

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
    secure: str | None = None
    """credentials folder of the secure profile (``make certs``); None: the plain profile"""
    principal: str | None = None
    """whose credentials to present in the secure profile (default ``operator``; the router's own)"""

    @classmethod
    def from_env(cls, connect: str | list[str] | None = None, listen: str | list[str] | None = None,
                 config_file: str | None = None, prefix: str | None = None, secure: str | None = None,
                 principal: str | None = None) -> MeshConfig:
        def as_list(v):
            return _split(v) if isinstance(v, str) or v is None else list(v)
        return cls(
            connect=as_list(connect) or _split(os.environ.get("LMDPGN_CONNECT")),
            listen=as_list(listen) or _split(os.environ.get("LMDPGN_LISTEN")),
            config_file=config_file or os.environ.get("LMDPGN_ZENOH_CONFIG") or None,
            prefix=prefix or os.environ.get("LMDPGN_PREFIX") or None,
            secure=secure_mod.credentials_dir(secure or os.environ.get("LMDPGN_SECURE")),
            principal=principal or os.environ.get("LMDPGN_PRINCIPAL") or None,
        )

    def default_endpoint(self) -> str:
        return secure_mod.TLS_DEFAULT_ENDPOINT if self.secure else DEFAULT_ENDPOINT

    def endpoint_hint(self) -> str:
        return ", ".join(self.connect or self.listen or [self.default_endpoint()])


def zenoh_config(cfg: MeshConfig, mode: str = "client") -> zenoh.Config:
    """A zenoh.Config for a ``client`` (services, tools) or the ``router``; raises
    ``secure.SecureConfigError`` when the secure profile's credentials or endpoints are wrong."""
    if cfg.secure:
        return _secure_config(cfg, mode)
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


def _secure_config(cfg: MeshConfig, mode: str) -> zenoh.Config:
    """The secure profile: a config file's other settings kept, TLS, credentials and ACL set."""
    if mode == "router":
        built = secure_mod.router_config(cfg.secure, cfg.listen or [secure_mod.TLS_DEFAULT_ENDPOINT], cfg.prefix)
        if cfg.connect:  # another router to join
            built["connect"] = {"endpoints": secure_mod.check_endpoints(cfg.connect, "connects to")}
    else:
        built = secure_mod.client_config(cfg.secure, cfg.principal or secure_mod.OPERATOR,
                                         cfg.connect or [secure_mod.TLS_DEFAULT_ENDPOINT])
    return from_tree(built, zenoh.Config.from_file(str(_existing(cfg.config_file))) if cfg.config_file else None)


def from_tree(tree: dict, base: zenoh.Config | None = None) -> zenoh.Config:
    """A zenoh.Config from a nested dict (services/mesh/secure.py builds them), inserted into
    ``base`` so that a config file's other settings stay."""
    conf = base if base is not None else zenoh.Config()
    for key, value in _leaves(tree):
        conf.insert_json5(key, json.dumps(value))
    return conf


def _existing(path: str) -> Path:
    if not Path(path).is_file():
        raise FileNotFoundError(f"Zenoh config file {path} does not exist")
    return Path(path)


def _leaves(tree: dict, at: str = "") -> list[tuple[str, object]]:
    """``(path, value)`` of a nested dict, down to its scalars and lists but for the sections set
    whole (``access_control``, ``usrpwd``), so that inserting them keeps a file's other settings."""
    out = []
    for k, v in tree.items():
        path = f"{at}/{k}" if at else k
        if isinstance(v, dict) and k not in ("access_control", "usrpwd"):
            out += _leaves(v, path)
        else:
            out.append((path, v))
    return out


class MeshUnreachable(RuntimeError):
    pass


def zenoh_reason(exc: Exception) -> str:
    """Zenoh's error message without the Rust source locations it carries (`` at /root/.cargo/...rs:447.``),
    which tell a person nothing."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc))
    text = re.sub(r"Single\(([^)]*)\)", r"\1", text)
    return " ".join(text.split()).rstrip(".!").replace("[", "").replace("]", "")


def tcp_ports_in_use(endpoints: list[str]) -> list[str]:
    """The ``tcp/HOST:PORT`` (or ``tls/``) endpoints among ``endpoints`` whose port another program
    listens on already, found by binding a socket there (at once, where Zenoh would try for ~10 s)."""
    import socket

    busy = []
    for ep in endpoints:
        m = re.fullmatch(r"(?:tcp|tls)/\[?([^\]]*?)\]?:(\d+)(?:#.*)?", ep.strip())
        if not m or int(m.group(2)) == 0:
            continue
        host, port = m.group(1), int(m.group(2))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh: a port in TIME_WAIT is free
            try:
                sock.bind((host, port))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    busy.append(ep)
    return busy


def open_session(cfg: MeshConfig, mode: str = "client") -> zenoh.Session:
    """Open a session, turning Zenoh's failure into a sentence that says what to start."""
    try:
        conf = zenoh_config(cfg, mode)
    except secure_mod.SecureConfigError as exc:
        raise MeshUnreachable(f"secure profile: {exc}") from None
    if mode == "router":
        busy = tcp_ports_in_use(cfg.listen or ([] if cfg.config_file else [cfg.default_endpoint()]))
        if busy:
            raise MeshUnreachable(f"cannot start a Zenoh router on {', '.join(busy)}: another program listens there already "
                                  "(a router of `lmdpgn up`? see `lmdpgn status`); stop it, or listen on another port with "
                                  "--listen tcp/127.0.0.1:PORT")
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        if mode == "router":
            raise MeshUnreachable(f"cannot start a Zenoh router listening on {cfg.endpoint_hint()}: {zenoh_reason(exc)}") from None
        if cfg.secure:  # a refused handshake looks like an absent router
            raise MeshUnreachable(
                f"cannot reach a Zenoh router at {cfg.endpoint_hint()} ({zenoh_reason(exc)}); is the secure router running "
                f"(`make up SECURE=1`), and does it accept the certificate and password of principal "
                f"{cfg.principal or secure_mod.OPERATOR!r} from {cfg.secure}?"
            ) from None
        raise MeshUnreachable(
            f"cannot reach a Zenoh router at {cfg.endpoint_hint()} ({zenoh_reason(exc)}); is `lmdpgn router` running (`make up`)?"
        ) from None
