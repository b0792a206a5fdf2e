"""A mesh client that imports nothing of lmd-pgn: only zenoh, msgpack and numpy.

It is written from protocol/schema/*.json and docs/protocol.md alone, to show what a client in any
language does: build a msgpack map, send it as a Zenoh query, read either a reply or an error
reply (an ``ErrorReply`` map), decode arrays from ``{dtype, shape, data}``.

    python examples/raw_client/raw_client.py --connect tcp/127.0.0.1:7447 --workspace apartment
"""

from __future__ import annotations

import argparse
import json

import msgpack
import numpy as np
import zenoh

SCHEMA_VERSION = 1


def query(session, key: str, request: dict, timeout: float = 10.0) -> dict:
    payload = msgpack.packb({"schema_version": SCHEMA_VERSION, **request}, use_bin_type=True)
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return {"ok": msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)}
        return {"error": msgpack.unpackb(reply.err.payload.to_bytes(), raw=False)}
    return {"error": {"code": "no_reply", "message": f"nothing answered on {key}"}}


def array(a: dict) -> np.ndarray:
    return np.frombuffer(a["data"], dtype=np.dtype(a["dtype"]).newbyteorder("<")).reshape(a["shape"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--prefix", default="lmdpgn")
    ap.add_argument("--workspace", default="apartment")
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    try:
        live = sorted(str(r.ok.key_expr) for r in session.liveliness().get(f"{a.prefix}/alive/*/*", timeout=2.0) if r.ok)
        info = query(session, f"{a.prefix}/sim/{a.workspace}/info", {"include_grid": True})["ok"]
        grid = array(info["grid"])
        obs = query(session, f"{a.prefix}/sim/{a.workspace}/reset",
                    {"count": 2, "seed": 5, "observe": {"fpv": True, "fpv_size": 32, "local_map": True}})["ok"]
        images = array(obs["fpv"]["array"])
        bad = query(session, f"{a.prefix}/sim/{a.workspace}/step",
                    {"episodes": [obs["states"][0]["episode"]], "actions": [13]})
        print(json.dumps({
            "alive": live,
            "grid_shape": list(grid.shape),
            "goal": info["goal"],
            "episodes": [s["episode"] for s in obs["states"]],
            "fpv_shape": list(images.shape),
            "bad_step": bad["error"],
        }))
    finally:
        session.close()


if __name__ == "__main__":
    main()
