"""The embedded Zenoh router: a zenoh-python session in router mode (no separate binary)."""

from __future__ import annotations

import logging

from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, wait_for_signal

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


def main(cfg: MeshConfig) -> int:
    session = open_session(cfg, mode="router")
    log.info("router listening on %s%s", cfg.endpoint_hint(), " (secure profile)" if cfg.secure else "")
    with Service(session, "router", prefix=cfg.prefix) as svc:
        svc.ready()
        wait_for_signal()
    return 0
