"""Zenoh for live.mjs, which has no Zenoh client of its own: bytes in, bytes out, nothing else.

No Node.js package speaks Zenoh's own protocol to a router: ``@eclipse-zenoh/zenoh-ts`` talks over a
websocket to zenohd's remote-api plugin, a Rust plugin that none of the registries this project
installs from provides, and this mesh's routers are zenoh-python sessions. So live.mjs builds every message and reads every reply
itself, and this pipe only carries them: it imports zenoh and the standard library, never
protocol/, so that nothing of the Python models can leak into what live.mjs checks.

Reads JSON lines from stdin and answers one JSON line each on stdout:
  {"alive": "<key expr>", "timeout": s}       -> {"alive": [keys]} once a token matches, or []
  {"get": "<key>", "payload": "<base64>", "timeout": s}
                                              -> {"ok": "<base64>"} | {"err": "<base64>"} | {"none": true}
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
import time

import zenoh


def session(connect: str, timeout: float = 30.0) -> zenoh.Session:
    """A client session on the router, which run.sh may have started a moment ago."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


def alive(s: zenoh.Session, key: str, timeout: float) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        found = [str(r.ok.key_expr) for r in s.liveliness().get(key, timeout=1.0) if r.ok is not None]
        if found or time.monotonic() >= deadline:
            return found
        time.sleep(0.1)


def get(s: zenoh.Session, key: str, payload: bytes, timeout: float) -> dict:
    for reply in s.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return {"ok": base64.b64encode(reply.ok.payload.to_bytes()).decode()}
        return {"err": base64.b64encode(reply.err.payload.to_bytes()).decode()}
    return {"none": True}


def main(connect: str) -> int:
    s = session(connect)
    try:
        for line in sys.stdin:
            ask = json.loads(line)
            if "alive" in ask:
                out = {"alive": alive(s, ask["alive"], float(ask.get("timeout", 30.0)))}
            else:
                out = get(s, ask["get"], base64.b64decode(ask["payload"]), float(ask.get("timeout", 10.0)))
            print(json.dumps(out), flush=True)
    finally:
        s.close()
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="the router's endpoint, e.g. tcp/127.0.0.1:7447")
    sys.exit(main(ap.parse_args().connect))
