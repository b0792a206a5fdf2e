"""``lmdpgn router``, ``serve``, ``up``, ``status``, ``down`` and ``schema``: the mesh itself."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from protocol.limits import MAX_TEMPERATURE
from protocol.student import ACT_TEMPERATURE
from services.cli.common import UsageError, add_json, float_range, int_range, mesh_args, mesh_config, mesh_session, name_process
from services.mesh.table import DEFAULT_WORKSPACES, SERVICES


def run_router(a):
    from services.mesh import router

    name_process("router")
    return router.main(mesh_config(a))


def run_serve(a):
    from services.mesh.table import by_name

    name_process(a.service)
    return by_name(a.service).run(mesh_config(a), a)


def run_status(a):
    """Every live instance and its health, and every process `lmdpgn up` started (``--run-dir``)
    that is not live; exit code 1 when one is missing or does not answer, or nothing is live."""

    from services.mesh import processes
    from services.mesh.runtime import health_of

    with mesh_session(a) as session:
        rows = health_of(session, mesh_config(a).prefix, timeout=a.timeout)
    missing = processes.missing(Path(a.run_dir), rows)
    silent = [r for r in rows if isinstance(r, tuple)]
    if a.json:
        print(json.dumps({"services": [r.model_dump(mode="json") if hasattr(r, "model_dump") else
                                       {"service": r[0], "instance": r[1], "error": r[2]} for r in rows],
                          "missing": [{"process": n, "reason": why} for n, why in missing]}, indent=2))
        return 1 if (missing or silent or not rows) else 0
    if not rows and not missing:
        print("no service is live on the mesh")
        return 1
    print(f"{'service':<10} {'instance':<28} {'uptime_s':>9} {'requests':>9} {'errors':>7}  workspaces")
    for r in rows:
        if isinstance(r, tuple):
            print(f"{r[0]:<10} {r[1]:<28} {'-':>9} {'-':>9} {'-':>7}  NOT ANSWERING: {r[2]}")
        else:
            print(f"{r.service:<10} {r.instance:<28} {r.uptime_s:>9.1f} {r.requests:>9} {r.errors:>7}  {','.join(r.workspaces)}")
    for name, why in missing:
        print(f"{name:<10} {'-':<28} {'-':>9} {'-':>9} {'-':>7}  MISSING: {why}")
    if missing or silent:
        what = [n for n, _ in missing] + [f"{r[0]} ({r[1]})" for r in silent]
        up = "lmdpgn up" + (f" --run-dir {a.run_dir}" if a.run_dir != "run" else "")
        print(f"lmdpgn: not every service is up: {', '.join(what)}; see `{up}` (starts what is missing) and "
              f"{a.run_dir}/logs/", file=sys.stderr)
        return 1
    return 0


def run_schema(a):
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


def run_up(a):

    from services.mesh import processes
    from services.sim.workspaces import check_name

    for w in a.workspace or []:
        check_name(w)  # a misspelt name is said now, not by a simulator that exits during start
    services = processes.default_services(a.workspace or DEFAULT_WORKSPACES, a.data_dir, sim_replicas=a.sim_replicas)
    try:
        started = processes.up(mesh_config(a), a.workspace or DEFAULT_WORKSPACES, timeout=a.timeout, run_dir=Path(a.run_dir),
                               services=services)
    except processes.Conflict as exc:
        raise UsageError(str(exc)) from None
    print(f"mesh up (started: {', '.join(started)})" if started else
          "mesh up: everything asked for was running already, and every workspace asked for is hosted")
    print(f"logs in {a.run_dir}/logs/")
    return run_status(argparse.Namespace(**{**vars(a), "json": False, "timeout": 2.0}))


def run_down(a):

    from services.mesh import processes

    stopped = processes.down(Path(a.run_dir))
    print(f"stopped: {', '.join(stopped) or f'nothing was running from {a.run_dir}/'}")
    return 0


def add(sub) -> None:
    s = sub.add_parser("router", help="run the embedded Zenoh router")
    mesh_args(s)
    s.set_defaults(fn=run_router)

    s = sub.add_parser("serve", help="run one service")
    s.add_argument("service", choices=[r.name for r in SERVICES], help="; ".join(f"{r.name}: {r.doc}" for r in SERVICES))
    s.add_argument("--workspace", nargs="+", help="sim: workspaces to host, names or workspace YAML files (default "
                   f"{' '.join(DEFAULT_WORKSPACES)})")
    s.add_argument("--data-dir", default="data", help="embedding, teacher, distill, student: the folder whose models/ or kd/ "
                   "they serve (default data)")
    s.add_argument("--name", default="mlp", help="student: its name on the mesh, student/{name}/{ws}/act (default mlp)")
    s.add_argument("--temperature", type=float_range(0, MAX_TEMPERATURE), default=None,
                   help="student: how it acts when a request names no temperature: draws with probability proportional "
                        f"to p^(1/T) over the safe actions, argmax at 0 (the paper's rule, docs/design.md §7) (default "
                        f"{ACT_TEMPERATURE:g}, 0..{MAX_TEMPERATURE:g})")
    mesh_args(s)
    s.set_defaults(fn=run_serve)

    s = sub.add_parser("status", help="list live services and their health; exit code 1 when a service `up` started is "
                       "missing or does not answer")
    add_json(s)
    s.add_argument("--timeout", type=float_range(0.1, 60), default=2.0, help="seconds to wait for each answer (default 2, 0.1..60)")
    s.add_argument("--run-dir", default="run", help="where `lmdpgn up` keeps its pid files, to know what it started (default run)")
    mesh_args(s)
    s.set_defaults(fn=run_status)

    s = sub.add_parser("schema", help="write protocol/schema and protocol/vectors (or --check them)")
    s.add_argument("--check", action="store_true", help="only check that they match the models (exit code 1 if not)")
    s.set_defaults(fn=run_schema)

    s = sub.add_parser("up", help="start the router and services in the background (run/)")
    s.add_argument("--workspace", nargs="+", help="workspaces for the simulator to host, names or workspace YAML files (default "
                   f"{' '.join(DEFAULT_WORKSPACES)}); on a running mesh a simulator is started for those not yet hosted")
    s.add_argument("--timeout", type=float_range(1, 600), default=30.0,
                   help="seconds to wait for every service to be live (default 30, 1..600)")
    s.add_argument("--sim-replicas", type=int_range(1, 8), default=1, metavar="N",
                   help="simulator processes serving the same workspaces (default 1, 1..8); clients spread episodes over them")
    s.add_argument("--data-dir", default="data", help="the folder whose models/ and kd/ the services serve (default data)")
    s.add_argument("--run-dir", default="run", help="pid files and logs/ of this mesh (default run); a second mesh from "
                   "one checkout takes its own, and its own port (--connect tcp/127.0.0.1:PORT)")
    mesh_args(s)
    s.set_defaults(fn=run_up)

    s = sub.add_parser("down", help="stop what `up` started")
    s.add_argument("--run-dir", default="run", help="the mesh to stop: the pid files `lmdpgn up --run-dir` wrote (default run)")
    s.set_defaults(fn=run_down)
