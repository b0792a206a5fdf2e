"""The ``lmdpgn`` command: run the router and services, inspect the mesh, train, evaluate."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from services.mesh.config import MeshConfig, MeshUnreachable

DEFAULT_WORKSPACES = ["apartment", "office", "house"]


def _mesh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mesh")
    g.add_argument("--connect", help="Zenoh endpoints to connect to, comma-separated (env LMDPGN_CONNECT; default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", help="Zenoh endpoints to listen on, comma-separated (env LMDPGN_LISTEN)")
    g.add_argument("--zenoh-config", help="a Zenoh JSON5 config file, e.g. deploy/zenoh/router.json5 (env LMDPGN_ZENOH_CONFIG)")
    g.add_argument("--prefix", help="key prefix (env LMDPGN_PREFIX; default lmdpgn)")


def _cfg(a: argparse.Namespace) -> MeshConfig:
    return MeshConfig.from_env(connect=a.connect, listen=a.listen, config_file=a.zenoh_config, prefix=a.prefix)


def _cmd_router(a):
    from services.mesh import router

    return router.main(_cfg(a))


def _cmd_serve(a):
    if a.service == "sim":
        from services.sim import service
        return service.main(_cfg(a), a.workspace or DEFAULT_WORKSPACES)
    if a.service == "oracle":
        from services.oracle import service
        return service.main(_cfg(a))
    if a.service == "embedding":
        from services.embedding import service
        return service.main(_cfg(a), data_dir=a.data_dir)
    raise SystemExit(f"unknown service {a.service}")


def _cmd_status(a):
    from services.mesh.config import open_session
    from services.mesh.runtime import health_of

    session = open_session(_cfg(a))
    try:
        rows = health_of(session, _cfg(a).prefix, timeout=a.timeout)
    finally:
        session.close()
    if a.json:
        print(json.dumps([r.model_dump(mode="json") if hasattr(r, "model_dump") else {"service": r[0], "instance": r[1], "error": r[2]} for r in rows], indent=2))
        return 0
    if not rows:
        print("no service is live on the mesh")
        return 1
    print(f"{'service':<10} {'instance':<28} {'uptime_s':>9} {'requests':>9} {'errors':>7}  workspaces")
    for r in rows:
        if isinstance(r, tuple):
            print(f"{r[0]:<10} {r[1]:<28} {'-':>9} {'-':>9} {'-':>7}  NOT ANSWERING: {r[2]}")
        else:
            print(f"{r.service:<10} {r.instance:<28} {r.uptime_s:>9.1f} {r.requests:>9} {r.errors:>7}  {','.join(r.workspaces)}")
    return 0


def _cmd_schema(a):
    from protocol import export

    if a.check:
        problems = export.check()
        if problems:
            print("protocol files differ from the models (run `lmdpgn schema`):\n  " + "\n  ".join(problems), file=sys.stderr)
            return 1
        print(f"protocol/schema and protocol/vectors are current ({len(export.expected_files())} files)")
        return 0
    files = export.write()
    print(f"wrote {len(files)} files under protocol/")
    return 0


def _cmd_up(a):
    from services.mesh import processes

    started = processes.up(_cfg(a), a.workspace or DEFAULT_WORKSPACES, timeout=a.timeout)
    print(f"mesh up (started: {', '.join(started) or 'nothing new'}); logs in run/logs/")
    return _cmd_status(argparse.Namespace(**{**vars(a), "json": False, "timeout": 2.0}))


def _cmd_down(a):
    from services.mesh import processes

    stopped = processes.down()
    print(f"stopped: {', '.join(stopped) or 'nothing was running'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lmdpgn", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("router", help="run the embedded Zenoh router")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_router)

    s = sub.add_parser("serve", help="run one service")
    s.add_argument("service", choices=["sim", "oracle", "embedding"])
    s.add_argument("--workspace", nargs="+", help="sim: workspaces to host (names or workspace YAML files)")
    s.add_argument("--data-dir", default="data", help="embedding: where the trained artefacts are")
    _mesh_args(s)
    s.set_defaults(fn=_cmd_serve)

    s = sub.add_parser("status", help="list live services and their health")
    s.add_argument("--json", action="store_true")
    s.add_argument("--timeout", type=float, default=2.0)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_status)

    s = sub.add_parser("schema", help="write protocol/schema and protocol/vectors (or --check them)")
    s.add_argument("--check", action="store_true")
    s.set_defaults(fn=_cmd_schema)

    s = sub.add_parser("up", help="start the router and services in the background (run/)")
    s.add_argument("--workspace", nargs="+")
    s.add_argument("--timeout", type=float, default=30.0)
    _mesh_args(s)
    s.set_defaults(fn=_cmd_up)

    s = sub.add_parser("down", help="stop what `up` started")
    s.set_defaults(fn=_cmd_down)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.fn(args) or 0)
    except MeshUnreachable as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
