"""What every timing script and experiment shares: a free loopback port, a mesh beside the
measuring process started and stopped robustly, timing loops, percentiles, and ratios against a
baseline measured in the same run.

Two ways to put a mesh beside this process, both on 127.0.0.1 with multicast scouting off
(services/mesh/config.py), each with a port and a key prefix of its own:

- ``router_in_child(setup, *args)``: one spawned child (its own GIL) holds a router and whatever
  ``setup(cfg, *args)`` opens there (runtime ``Service`` objects, raw queryables), for the
  benchmarks that time one service's handlers behind the router. The child says it is ready
  once ``setup`` has returned (its services declared, ``Service.ready()`` called); it closes what
  it holds in reverse order (services, then the router) when the ``with`` ends, or when this
  process is gone, or after ``hold_s``; what does not stop in time is terminated, then killed.
  ``serve_in_child(setup, *args)`` is the same without the router, for a child that opens its
  own routers (bench_tls: a plain and a secure one).
- ``mesh_processes(workspaces, names)``: ``services.mesh.processes.up`` and ``down`` as
  ``make up`` runs them (``lmdpgn serve NAME`` processes, pid files and logs in a run folder of
  their own), each service waited for by its liveliness token; stopped with SIGTERM, then SIGKILL.

A client then opens its session with ``Mesh.session(services)``, which returns once those
services are live (liveliness, never a sleep). Mesh code comes from services/mesh only; this
module imports it, numpy and multiprocessing lazily, so that a script may call
``one_thread()`` before numpy is first imported.

    from benchmarks import harness
    with harness.router_in_child(_serve, prefix="bench") as mesh:
        with mesh.session(["bench"]) as session:
            times = [...]
    print(harness.percentile(times, 90, harness.US))
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""the repository's root"""
MS = 1e3
"""seconds to milliseconds"""
US = 1e6
"""seconds to microseconds"""
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


class NotReady(RuntimeError):
    """A child process or a service did not come up in time, or died before it was ready."""


# -- the machine ---------------------------------------------------------------------------

def one_thread() -> None:
    """One BLAS/OpenMP thread in this process and the children it starts (they inherit the
    environment). It takes effect only where numpy is not imported yet: call it first."""
    for var in THREAD_VARIABLES:
        os.environ[var] = "1"


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the kernel's choice; another program could take it before
    the router binds it, as in tests/conftest.py)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback(scheme: str = "tcp") -> str:
    """A Zenoh endpoint on a free loopback port: ``tcp/127.0.0.1:PORT`` (or ``tls/``)."""
    return f"{scheme}/127.0.0.1:{free_port()}"


# -- a mesh in a child process ---------------------------------------------------------------

@dataclass(frozen=True)
class Mesh:
    """Where a client of a benchmark's mesh connects."""

    endpoint: str
    """the router's endpoint, ``tcp/127.0.0.1:PORT``"""
    prefix: str
    """the key prefix of every key of this mesh"""

    def config(self, **fields):
        """The client's MeshConfig (``fields``: further MeshConfig fields, e.g. ``config_file``)."""
        from services.mesh.config import MeshConfig

        return MeshConfig(connect=[self.endpoint], prefix=self.prefix, **fields)

    def session(self, services: Iterable[str] = (), timeout: float = 60.0, **fields):
        """An open client session, once every one of ``services`` is live on the mesh."""
        from services.mesh.config import open_session
        from services.mesh.runtime import wait_for

        session = open_session(self.config(**fields))
        if services:
            try:
                wait_for(session, services, timeout=timeout, prefix=self.prefix)
            except BaseException:
                session.close()
                raise
        return session


def open_router(endpoint: str, prefix: str | None = None, **fields):
    """A zenoh session in router mode listening on ``endpoint`` (``fields``: further MeshConfig
    fields: ``secure``, ``config_file``)."""
    from services.mesh.config import MeshConfig, open_session

    return open_session(MeshConfig(listen=[endpoint], prefix=prefix, **fields), mode="router")


def close_all(held: Sequence) -> None:
    """Close (sessions, Services) or undeclare (queryables) each of ``held``, last first; a failure
    is printed and the rest still closed."""
    for thing in reversed(held):
        try:
            (getattr(thing, "close", None) or thing.undeclare)()
        except Exception as exc:  # noqa: BLE001 - going down: say it, and close the others
            print(f"harness: closing {type(thing).__name__} failed: {exc}", file=sys.stderr)


def _hold(setup: Callable[..., Sequence | None], args: tuple, ready, stop, parent: int, hold_s: float) -> None:
    """The child: open what ``setup`` opens, say ready, hold it until told to stop (or this
    child's parent is gone, or ``hold_s`` passed), then close it in reverse order."""
    held = list(setup(*args) or [])
    ready.set()
    deadline = time.monotonic() + hold_s
    try:
        while not stop.wait(0.5):
            if os.getppid() != parent or time.monotonic() > deadline:
                break
    finally:
        close_all(held)


@contextmanager
def serve_in_child(setup: Callable[..., Sequence | None], *args, name: str = "bench server", ready_s: float = 120.0,
                   stop_s: float = 15.0, hold_s: float = 3600.0) -> Iterator[None]:
    """Run ``setup(*args)`` in a spawned child and hold what it returns (things with ``close`` or
    ``undeclare``) until the ``with`` ends. ``setup`` and ``args`` must pickle (a module-level
    function). Raises NotReady when the child dies or is not ready within ``ready_s``."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_hold, args=(setup, args, ready, stop, os.getpid(), hold_s), name=name, daemon=True)
    proc.start()
    try:
        deadline = time.monotonic() + ready_s
        while not ready.wait(0.2):
            if not proc.is_alive():
                raise NotReady(f"{name} exited with code {proc.exitcode} before it was ready (its traceback is above)")
            if time.monotonic() > deadline:
                raise NotReady(f"{name} not ready after {ready_s:g} s")
        yield
    finally:
        stop.set()
        proc.join(stop_s)
        for end in (proc.terminate, proc.kill):
            if not proc.is_alive():
                break
            end()
            proc.join(5.0)


def _router_and(endpoint: str, prefix: str, setup: Callable[..., Sequence | None] | None, args: tuple) -> list:
    """The child of ``router_in_child``: the router first, then what ``setup`` opens as a client."""
    held = [open_router(endpoint, prefix)]
    try:
        if setup is not None:
            held += list(setup(Mesh(endpoint, prefix).config(), *args) or [])
    except BaseException:
        close_all(held)
        raise
    return held


@contextmanager
def router_in_child(setup: Callable[..., Sequence | None] | None = None, *args, prefix: str = "bench",
                    name: str = "bench server", ready_s: float = 120.0, stop_s: float = 15.0) -> Iterator[Mesh]:
    """A router on a free loopback port and ``setup(cfg, *args)`` (cfg: the client MeshConfig of
    that router) in one spawned child, as ``serve_in_child``; yields where to connect."""
    endpoint = loopback()
    with serve_in_child(_router_and, endpoint, prefix, setup, args, name=name, ready_s=ready_s, stop_s=stop_s):
        yield Mesh(endpoint, prefix)


# -- a mesh of processes, as make up starts it -------------------------------------------------

@contextmanager
def mesh_processes(workspaces: list[str], names: Iterable[str], *, data_dir: str | None = None, sim_replicas: int = 1,
                   prefix: str | None = None, timeout: float = 120.0, run_dir: Path | None = None) -> Iterator[Mesh]:
    """A router and the services ``names`` (rows of services/mesh/table.py; ``sim_replicas`` > 1 adds
    simulators ``sim-2`` ..) as ``lmdpgn serve`` processes on a free loopback port, started by
    ``processes.up`` in ``run_dir`` (default a temporary folder, removed afterwards unless the run
    failed: its ``logs/`` say why). They run in ``run_dir``, so that the geodesic caches, relative
    to the working folder, go there. ``data_dir``: the folder the services serve."""
    from services.mesh import processes

    wanted = set(names)
    plan = [p for p in processes.default_services(list(workspaces), data_dir, sim_replicas) if p[1] in wanted]
    if {p[1] for p in plan} != wanted:
        raise ValueError(f"no such services in the table: {', '.join(sorted(wanted - {p[1] for p in plan}))}")
    mesh = Mesh(loopback(), prefix or f"bench{os.getpid()}")
    own = run_dir is None
    run_dir = Path(tempfile.mkdtemp(prefix="bench_mesh_")) if own else Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    failed = True
    try:
        here = os.getcwd()
        os.chdir(run_dir)
        try:
            processes.up(mesh.config(), list(workspaces), timeout=timeout, run_dir=run_dir, services=plan)
        finally:
            os.chdir(here)
        yield mesh
        failed = False
    finally:
        processes.down(run_dir, names=["router"] + [p[0] for p in plan])
        if own and not failed:
            shutil.rmtree(run_dir, ignore_errors=True)
        elif failed:
            print(f"harness: the mesh's logs are in {run_dir}/logs", file=sys.stderr)


# -- timing ----------------------------------------------------------------------------------

def best_of(fn: Callable[[], object], n: int) -> float:
    """The fastest of ``n`` calls of ``fn``, seconds."""
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def latencies(fn: Callable[[], object], calls: int, seconds: float, warmup: int = 5):
    """Seconds of each call of ``fn`` after ``warmup`` untimed calls: ``calls`` calls or
    ``seconds``, whichever ends first (at least one call). A float64 array."""
    import numpy as np

    for _ in range(warmup):
        fn()
    out: list[float] = []
    deadline = time.perf_counter() + seconds
    while len(out) < calls and (not out or time.perf_counter() < deadline):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.array(out)


def rate(fn: Callable[[], object], items_per_call: int, seconds: float, min_calls: int = 1) -> float:
    """Items per second of ``fn`` over ``seconds`` (and at least ``min_calls`` calls), after one
    untimed warm-up call."""
    fn()
    t0 = time.perf_counter()
    calls = 0
    while time.perf_counter() - t0 < seconds or calls < min_calls:
        fn()
        calls += 1
    return calls * items_per_call / (time.perf_counter() - t0)


def percentile(samples, q: float, scale: float = 1.0) -> float:
    """The ``q``-th percentile (0..100, linear interpolation, numpy's default: the 50th is the
    median) of ``samples`` times ``scale`` (``MS``, ``US``); NaN when there are none."""
    import numpy as np

    a = np.asarray(samples, dtype=float)
    return float(np.percentile(a, q)) * scale if a.size else float("nan")


def percentiles(samples, qs: Iterable[float] = (50, 99), scale: float = 1.0) -> dict[float, float]:
    """``{q: percentile(samples, q, scale)}`` for each of ``qs``."""
    return {q: percentile(samples, q, scale) for q in qs}


# -- ratios against a baseline of the same run -------------------------------------------------

def ratio(value: float, baseline: float) -> float:
    """``value / baseline``; NaN when the baseline is zero or NaN (no division error)."""
    return value / baseline if baseline and not math.isnan(baseline) else float("nan")


def print_against(rows: Sequence[tuple[str, float]], unit: str, baseline: int = 0, *, lower_is_better: bool = False,
                  digits: int = 1) -> list[float]:
    """Print one line per (label, value) with the value and how it compares with row ``baseline``,
    measured in the same run: ``value / baseline`` for rates (``lower_is_better`` False), or
    ``baseline / value`` for times, so that above 1 is better either way. Returns the ratios."""
    base = rows[baseline][1]
    width = max(len(label) for label, _ in rows) + len(" (baseline)")
    head = "x faster" if lower_is_better else "x baseline"
    print(f"{'':{width}} {unit:>10} {head:>10}")
    out = []
    for k, (label, value) in enumerate(rows):
        r = ratio(base, value) if lower_is_better else ratio(value, base)
        out.append(r)
        name = f"{label} (baseline)" if k == baseline else label
        shown = f"{value:10.{digits}f}" if abs(value) < 1000 else f"{value:10.0f}"
        print(f"{name:{width}} {shown} {r:10.2f}")
    return out
