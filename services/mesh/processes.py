"""`make up` / `make down`: the mesh as background processes with logs and pid files.

Processes are started in their own process sessions (so that a terminal's Ctrl-C does not
reach them), logs go to ``run/logs/<name>.log``, pids to ``run/<name>.pid``. ``up`` returns
once every service is live on the mesh, or fails within its timeout naming the service and
its log. ``down`` stops exactly the pids it wrote (SIGTERM, then SIGKILL after a grace period).

A pid file is matched to its instance on the mesh by the pid in the instance's health reply
(``HealthReply.pid``), not by the instance's name: a student's instance is its name
(``alive/student/{name}``), a simulator's ``{host}-{pid}``. One run folder holds one
mesh: ``{run_dir}/mesh`` records its router's endpoints and prefix, so that two meshes run from
one checkout with two run folders and two ports, and neither is mistaken for the other.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocol import keys
from protocol.mesh import HealthRequest
from services.mesh import table
from services.mesh.config import MeshConfig, MeshUnreachable, open_session
from services.mesh.runtime import NoReply, RemoteError, alive, ask, host_name
from services.sim.workspaces import is_file, load_workspace

RUN_DIR = Path("run")


class Conflict(Exception):
    """``up`` refused: the run folder, or the router's port, is another mesh's."""


def _spawn(name: str, argv: list[str], run_dir: Path) -> int:
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    log = open(logs / f"{name}.log", "ab")
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    (run_dir / f"{name}.pid").write_text(f"{proc.pid}\n")
    return proc.pid


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie of ours still answers kill(0)
        return os.waitpid(pid, os.WNOHANG) == (0, 0)
    except ChildProcessError:
        return True


def default_services(workspaces: list[str], data_dir: str | None = None,
                     sim_replicas: int = 1) -> list[tuple[str, str, list[str]]]:
    """(process name, service name on the mesh, lmdpgn arguments) of every service ``up`` starts,
    from the service table (services/mesh/table.py), in its order; with ``data_dir``, each serves
    that folder (``--data-dir``; the simulator and the oracle ignore it). ``sim_replicas`` > 1 adds
    simulators ``sim-2`` .. ``sim-N`` of the same workspaces (services/mesh/replicas.py)."""
    extra = ["--data-dir", data_dir] if data_dir else []
    out = []
    for r in table.SERVICES:
        if r.in_up:
            args = ["serve", r.name, *r.up_args(list(workspaces)), *extra]
            out.append((r.name, r.name, args))
            if r.name == "sim":
                out += [(f"sim-{k}", "sim", args) for k in range(2, sim_replicas + 1)]
    return out


def up(cfg: MeshConfig, workspaces: list[str], timeout: float = 30.0, run_dir: Path = RUN_DIR,
       services: list[tuple[str, str, list[str]]] | None = None) -> list[str]:
    """Start the router and the services; return the names started. Raise on failure: Conflict
    when ``run_dir`` or the router's port is another mesh's (``_claim``, ``_refuse_anothers_mesh``)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    _claim(run_dir, cfg)
    exe = [sys.executable, "-m", "services.cli"]
    started: list[str] = []
    deadline = time.monotonic() + timeout
    mesh_args = (["--connect", ",".join(cfg.connect)] if cfg.connect else []) + (["--prefix", cfg.prefix] if cfg.prefix else []) \
        + (["--zenoh-config", cfg.config_file] if cfg.config_file else []) + (["--secure", cfg.secure] if cfg.secure else [])
    router_args = ["router", "--listen", ",".join(cfg.listen or cfg.connect)] if (cfg.listen or cfg.connect) else ["router"]
    if cfg.prefix:
        router_args += ["--prefix", cfg.prefix]
    if cfg.secure:  # each service presents its own credentials (services/mesh/secure.py)
        router_args += ["--secure", cfg.secure]
    plan = [("router", "router", router_args)] + [(n, s, a + mesh_args) for n, s, a in
                                                  (services if services is not None else default_services(workspaces))]
    session = None
    try:
        for name, svc, args in plan:
            pid = pid_of(run_dir, name)
            if pid is not None and _running(pid):
                pid = None  # started before: any live instance of its service will do
            else:
                if name == "router" and _foreign_router(cfg):  # a router `up` did not start serves the port: join it
                    session = open_session(cfg)
                    _refuse_anothers_mesh(session, cfg, plan, run_dir)
                    continue
                pid = _spawn(name, exe + args, run_dir)
                started.append(name)
            while session is None:  # the router must accept connections before anything else starts
                try:
                    session = open_session(cfg)
                except MeshUnreachable:
                    _check_alive_or_raise(name, run_dir, deadline, timeout)
                    time.sleep(0.05)
            while not _is_live(session, cfg.prefix, svc, pid):
                _check_alive_or_raise(name, run_dir, deadline, timeout)
                time.sleep(0.05)
        if any(n == "sim" for n, _, _ in plan) and "sim" not in started:  # a running mesh: host what it does not yet
            started += _host_missing(session, cfg, workspaces, exe, mesh_args, run_dir, deadline, timeout)
    finally:
        if session is not None:
            session.close()
    return started


def _mesh_line(cfg: MeshConfig) -> str:
    return f"{','.join(cfg.listen or cfg.connect or [cfg.default_endpoint()])} prefix {keys.prefix(cfg.prefix)}"


def _claim(run_dir: Path, cfg: MeshConfig) -> None:
    """Write this mesh into ``{run_dir}/mesh``; raise Conflict when a process of another mesh,
    started from this folder, still runs (its pid files would pass for this mesh's)."""
    mesh_file = run_dir / "mesh"
    here = _mesh_line(cfg)
    try:
        there = mesh_file.read_text().strip()
    except FileNotFoundError:
        there = here
    busy = running(run_dir, sorted(p.stem for p in run_dir.glob("*.pid")))
    if there != here and busy:
        raise Conflict(f"{run_dir}/ holds another mesh ({there}), whose {', '.join(busy)} still run: stop it with "
                       f"`lmdpgn down --run-dir {run_dir}`, or give this mesh ({here}) a run folder of its own with --run-dir")
    mesh_file.write_text(here + "\n")


def _refuse_anothers_mesh(session, cfg: MeshConfig, plan: list[tuple[str, str, list[str]]], run_dir: Path) -> None:
    """Raise Conflict when the router this ``up`` joined already carries services it would start:
    they are another mesh's (another run folder's), which a second copy would only duplicate."""
    live = {s for s, _ in alive(session, cfg.prefix, timeout=1.0)}
    clash = sorted({svc for name, svc, _ in plan if name != "router" and not running(run_dir, [name])} & live)
    if clash:
        raise Conflict(f"the router on {_mesh_line(cfg)} is not this run folder's ({run_dir}/) and already carries "
                       f"{', '.join(clash)}: that is another mesh; give this one its own port with --connect "
                       "tcp/127.0.0.1:PORT (or another --prefix), or use that mesh's --run-dir")


def is_process(row, pid: int) -> bool:
    """Whether ``row`` of ``health_of`` (a health reply, or ``(service, instance, reason)`` of an
    instance whose health did not answer) is process ``pid`` of this host: by the pid its health
    reply gives, else by an instance named ``{host}-{pid}`` (runtime ``instance_id``)."""
    own = f"{host_name()}-{pid}"
    if isinstance(row, tuple):
        return row[1] == own
    if row.pid is not None:
        return row.pid == pid and row.host == host_name()
    return row.instance == own


def _is_live(session, prefix: str | None, service: str, pid: int | None) -> bool:
    """Whether process ``pid`` is live on the mesh as an instance of ``service`` (with ``pid``
    None, whether any instance of it is)."""
    instances = [i for _, i in alive(session, prefix, service=service, timeout=1.0)]
    if pid is None or f"{host_name()}-{pid}" in instances:
        return bool(instances)
    for instance in instances:  # named instances (students) say their pid in their health only
        if _pid_named(instance):
            continue  # another process of this host, by its name
        try:
            reply = ask(session, keys.HEALTH, HealthRequest(), timeout=1.0, prefix=prefix, service=service,
                        instance=instance)
        except (NoReply, RemoteError):
            continue
        if is_process(reply, pid):
            return True
    return False


def _foreign_router(cfg: MeshConfig) -> bool:
    """True when a Zenoh router that ``up`` did not start answers on the port the router would
    listen on; MeshUnreachable when another program holds that port."""
    from services.mesh.config import tcp_ports_in_use

    busy = tcp_ports_in_use(cfg.listen or cfg.connect or [cfg.default_endpoint()])
    if not busy:
        return False
    import zenoh

    from services.mesh.config import zenoh_config

    conf = zenoh_config(cfg)
    conf.insert_json5("transport/unicast/open_timeout", "1500")  # a Zenoh router answers in ms; the default waits 10 s
    try:
        zenoh.open(conf).close()
    except zenoh.ZError:
        raise MeshUnreachable(f"cannot start the mesh's router on {', '.join(busy)}: another program, not a Zenoh router, "
                              "listens there; stop it, or give `lmdpgn up` another port with --connect tcp/127.0.0.1:PORT") from None
    return True


def hosted_workspaces(session, prefix: str | None) -> set[str]:
    """The workspaces the simulators on the mesh host (from their health)."""
    from services.mesh.runtime import health_of

    return {w for r in health_of(session, prefix, timeout=2.0) if not isinstance(r, tuple) and r.service == "sim"
            for w in r.workspaces}


def _host_missing(session, cfg: MeshConfig, workspaces: list[str], exe: list[str], mesh_args: list[str], run_dir: Path,
                  deadline: float, timeout: float) -> list[str]:
    """Start one more simulator, ``sim-{names}``, for the workspaces no simulator hosts yet (a
    running simulator cannot take more); return its name, or nothing when all are hosted."""
    hosted = hosted_workspaces(session, cfg.prefix)
    missing = [w for w in workspaces if _ws_name(w) not in hosted]
    if not missing:
        return []
    name = "sim-" + re.sub(r"[^A-Za-z0-9_.-]", "_", "-".join(_ws_name(w) for w in missing))[:48]
    pid = pid_of(run_dir, name)
    if pid is None or not _running(pid):
        _spawn(name, exe + ["serve", "sim", "--workspace", *missing, *mesh_args], run_dir)
    while not {_ws_name(w) for w in missing} <= hosted_workspaces(session, cfg.prefix):
        _check_alive_or_raise(name, run_dir, deadline, timeout)
        time.sleep(0.1)
    return [name]


def _ws_name(workspace: str) -> str:
    """The name a simulator hosts a workspace under: its name, or a YAML file's ``name:`` or stem."""
    return load_workspace(workspace).name if is_file(workspace) else workspace


def missing(run_dir: Path, rows: list) -> list[tuple[str, str]]:
    """``(process name, why)`` of every process whose pid file is in ``run_dir`` and that no row
    of ``rows`` (``health_of``) is (``is_process``): it exited, or runs without a liveliness token
    that answers as it. Instances on the mesh that no pid file names are no concern of this: a
    foreign student, another person's simulator.

    A frozen process keeps its token for about 10 s, and a named one (a student) is then known
    only by its service: a running process whose service (its process name up to the first
    '-': ``sim-2`` is a ``sim``) has a row that does not answer is left to that row, not named twice.
    """
    silent = {r[0] for r in rows if isinstance(r, tuple) and not _pid_named(r[1])}
    out = []
    for pid_file in sorted(run_dir.glob("*.pid")):
        name, pid = pid_file.stem, pid_of(run_dir, pid_file.stem)
        if pid is None:
            continue
        if any(is_process(r, pid) for r in rows):
            continue
        alive_here = _running(pid)
        if alive_here and name.split("-")[0] in silent:
            continue
        log_path = run_dir / "logs" / f"{name}.log"
        why = "runs but is not on the mesh (frozen, or lost its router?)" if alive_here else "exited"
        out.append((name, f"pid {pid} {why}; see {log_path}"))
    return out


def _pid_named(instance: str) -> bool:
    """Whether ``instance`` is the ``{host}-{pid}`` of a process of this host (runtime ``instance_id``)."""
    return re.fullmatch(rf"{re.escape(host_name())}-\d+", instance) is not None


def _check_alive_or_raise(name: str, run_dir: Path, deadline: float, timeout: float) -> None:
    pid = int((run_dir / f"{name}.pid").read_text())
    log_path = run_dir / "logs" / f"{name}.log"
    if not _running(pid):
        tail = log_path.read_text(errors="replace").splitlines()[-15:]
        raise NoReply(f"{name} exited during start; see {log_path}:\n" + "\n".join(tail))
    if time.monotonic() > deadline:
        raise NoReply(f"{name} is not live after {timeout:g} s; see {log_path}")


def pid_of(run_dir: Path, name: str) -> int | None:
    """The pid in ``run_dir/{name}.pid``, or None without a readable one."""
    try:
        return int((run_dir / f"{name}.pid").read_text())
    except (FileNotFoundError, ValueError):
        return None


def running(run_dir: Path, names: list[str]) -> list[str]:
    """The names of ``names`` whose pid file in ``run_dir`` belongs to a live process."""
    return [n for n in names if (pid := pid_of(run_dir, n)) is not None and _running(pid)]


def down(run_dir: Path = RUN_DIR, grace_s: float = 10.0, names: list[str] | None = None) -> list[str]:
    """Stop every process whose pid file is in ``run_dir`` (only those of ``names``, if given:
    the demo stops what it started and nothing else); return their names."""
    stopped = []
    files = [run_dir / f"{n}.pid" for n in names] if names is not None else list(run_dir.glob("*.pid"))
    for pid_file in sorted(files, key=lambda p: p.stem == "router"):  # router last
        pid = pid_of(run_dir, pid_file.stem)
        if pid is None:
            pid_file.unlink(missing_ok=True)
            continue
        if _running(pid):
            os.kill(pid, signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            while _running(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if _running(pid):
                os.kill(pid, signal.SIGKILL)
            stopped.append(pid_file.stem)
        pid_file.unlink(missing_ok=True)
    if names is None:
        (run_dir / "mesh").unlink(missing_ok=True)
    return stopped
