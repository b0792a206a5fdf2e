"""No request starves the others (issue 10, item 4): while a maximal heavy request runs, a cheap
request on another endpoint of the same service answers within 50 ms of its usual latency,
measured in the same test (the median of its round trips before, against the median while the
heavy one is in its handler).

How each service keeps it (measured in ``benchmarks/timings/bench_load.py`` too):
- simulator: the episode table's lock is held for the table alone; rendering (numpy and OpenCV,
  which release the GIL) runs outside it, so a step never waits for a render or a reset's images;
- oracle: each workspace is learnt under a lock of its own, and each endpoint answers with
  several workers, so a simulator that does not describe one workspace holds up nothing else;
- teacher: the nearest-neighbour search is torch and numpy, which release the GIL.

Services run in this process on a real router (the strictest case: one GIL for the services and
the clients); one router serves the module.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from protocol import keys, limits
from protocol.common import NDArray, Pose
from protocol.oracle import BestActionRequest, DistanceRequest
from protocol.sim import (
    InfoRequest,
    ObserveSpec,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from protocol.teacher import ActRequest, RanksRequest
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, ServiceError, ask, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.teacher.nnql import NNQL
from services.teacher.service import Teacher, serve_teacher
from services.teacher.train import teacher_path
from tests.mesh.conftest import one_router_per_module

WS = "apartment"
SLACK_S = 0.050
"""how much slower the cheap request may be while the heavy one runs (issue 10)"""
SAMPLES = 15

mesh_cfg, router = one_router_per_module("starve")


def free_poses(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) poses inside the apartment's free box, world frame (x m, y m, psi deg)."""
    from services.sim.workspaces import load_workspace

    x0, y0, x1, y1 = load_workspace(WS).free_bbox()
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), rng.uniform(0, 360, n)], axis=1)


def latencies(cheap: Callable[[], object], n: int, while_alive: threading.Thread | None = None) -> list[float]:
    """Round trips of ``cheap``, seconds: ``n`` of them, or as many as fit while ``while_alive`` runs."""
    out = []
    while len(out) < n if while_alive is None else while_alive.is_alive():
        t0 = time.perf_counter()
        cheap()
        out.append(time.perf_counter() - t0)
    return out


def assert_not_starved(cheap: Callable[[], object], heavy: Callable[[], object], started: threading.Event) -> None:
    """``cheap``'s median round trip while ``heavy`` runs is within SLACK_S of its median before."""
    for _ in range(3):
        cheap()  # warm up: first-use caches and connections
    before = statistics.median(latencies(cheap, SAMPLES))
    failure: list[BaseException] = []

    def run() -> None:
        try:
            heavy()
        except BaseException as exc:  # noqa: BLE001 - reported by the test's thread below
            failure.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert started.wait(30.0), "the heavy request never reached its handler"
    during = latencies(cheap, 0, while_alive=thread)
    thread.join(120.0)
    assert not failure, failure
    assert len(during) >= 5, f"only {len(during)} cheap requests while the heavy one ran"
    median = statistics.median(during)
    assert median <= before + SLACK_S, (f"cheap request: median {1e3 * median:.1f} ms while the heavy one ran, "
                                        f"{1e3 * before:.1f} ms before ({len(during)} samples)")


def signalling(obj, name: str, started: threading.Event) -> None:
    """Wrap the handler ``obj.name`` so that ``started`` is set when it is entered."""
    real = getattr(obj, name)

    def wrapped(*args, **kwargs):
        started.set()
        return real(*args, **kwargs)
    setattr(obj, name, wrapped)


# -- the simulator ---------------------------------------------------------------------------------

def test_a_step_answers_while_the_largest_render_runs(router, mesh_cfg, client):
    from services.sim.service import Simulator, host, serve_simulator
    from services.sim.workspaces import load_workspace

    sim = Simulator({WS: host(load_workspace(WS), cache_dir=None)})
    started = threading.Event()
    signalling(sim, "render", started)  # before serving: the service keeps the bound method it is given
    with Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix) as svc:
        serve_simulator(svc, sim)
        wait_for(client, ["sim"], timeout=10.0, prefix=mesh_cfg.prefix)
        obs = ask(client, keys.SIM_RESET, ResetRequest(count=64, seed=1, step_limit=limits.MAX_STEP_LIMIT), timeout=10.0,
                  prefix=mesh_cfg.prefix, workspace=WS)
        pool = [s.episode for s in obs.states]

        def step():  # one episode, with images; the next one once it reaches the goal
            reply = ask(client, keys.SIM_STEP, StepRequest(episodes=[pool[0]], actions=[0]), timeout=10.0,
                        prefix=mesh_cfg.prefix, workspace=WS)
            if reply.states[0].done:
                pool.pop(0)
        # both kinds of image at their most for the default sizes: 4096 x 64 px and 4096 x 51 px
        heavy_request = RenderRequest(poses=NDArray.of(free_poses(limits.MAX_BATCH)), observe=ObserveSpec())
        heavy_session = open_session(mesh_cfg)
        try:
            assert_not_starved(
                step,
                lambda: ask(heavy_session, keys.SIM_RENDER, heavy_request, timeout=120.0, prefix=mesh_cfg.prefix, workspace=WS),
                started)
        finally:
            heavy_session.close()


# -- the oracle ------------------------------------------------------------------------------------

@pytest.fixture
def oracle(sim, router, mesh_cfg, client):
    session = open_session(mesh_cfg)
    orc = Oracle(session, mesh_cfg.prefix, cache_dir=None)
    with Service(session, "oracle", prefix=mesh_cfg.prefix) as svc:
        serve_oracle(svc, orc)
        wait_for(client, ["sim", "oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield orc


def one_distance(client, mesh_cfg):
    return ask(client, keys.ORACLE_DISTANCE, DistanceRequest(poses=[Pose(x=2.0, y=2.0, psi=0.0)]), timeout=10.0,
               prefix=mesh_cfg.prefix, workspace=WS)


def test_a_distance_answers_while_the_largest_best_action_runs(oracle, client, mesh_cfg, monkeypatch):
    from services.oracle import planner

    one_distance(client, mesh_cfg)  # the oracle learns the workspace first
    started = threading.Event()
    real = planner.best_actions

    def best_actions(*args, **kwargs):
        started.set()
        return real(*args, **kwargs)
    monkeypatch.setattr(planner, "best_actions", best_actions)
    heavy = BestActionRequest(poses=[Pose(x=float(p[0]), y=float(p[1]), psi=float(p[2]))
                                     for p in free_poses(limits.MAX_BEST_ACTION_POSES)])
    heavy_session = open_session(mesh_cfg)
    try:
        assert_not_starved(lambda: one_distance(client, mesh_cfg),
                           lambda: ask(heavy_session, keys.ORACLE_BEST_ACTION, heavy, timeout=120.0, prefix=mesh_cfg.prefix,
                                       workspace=WS),
                           started)
    finally:
        heavy_session.close()


def test_the_oracle_answers_a_learnt_workspace_while_the_simulator_does_not_describe_another(oracle, router, client, mesh_cfg):
    one_distance(client, mesh_cfg)
    started, release = threading.Event(), threading.Event()

    def frozen_info(_req: InfoRequest, workspace: str):
        started.set()
        release.wait(30.0)  # a simulator that takes the query and does not answer (stopped, or stuck)
        raise ServiceError("not_found", f"no workspace {workspace!r} here")

    with Service(open_session(mesh_cfg), "sim", instance="frozen", prefix=mesh_cfg.prefix) as frozen:
        frozen.serve(keys.SIM_INFO, frozen_info, workspace="frozen")
        frozen.ready()
        wait_for(client, ["sim"], timeout=10.0, prefix=mesh_cfg.prefix)
        stalled_session = open_session(mesh_cfg)

        def stalled():  # a distance on the same endpoint, for the workspace nobody describes
            try:
                ask(stalled_session, keys.ORACLE_DISTANCE, DistanceRequest(poses=[Pose(x=1.0, y=1.0, psi=0.0)]), timeout=60.0,
                    prefix=mesh_cfg.prefix, workspace="frozen")
            except RemoteError:
                pass  # not_found once released, or not_ready after the oracle's wait: either is an answer

        def heavy():
            threading.Timer(2.0, release.set).start()  # the stall lasts 2 s
            stalled()
        try:
            assert_not_starved(lambda: one_distance(client, mesh_cfg), heavy, started)
        finally:
            release.set()
            stalled_session.close()


# -- the teacher -----------------------------------------------------------------------------------

def rre_states(n: int, rng: np.random.Generator, k: int = 20) -> np.ndarray:
    """float32 (n, 600) states shaped as FPV embeddings: reciprocal ranks 1/r over k random
    classes, L1-normalised (random Dirichlet vectors would be full of subnormal floats, which
    make the search several times slower than any real embedding does)."""
    w = 1.0 / np.arange(1, k + 1)
    out = np.zeros((n, 600), np.float32)
    rows = np.repeat(np.arange(n), k)
    cols = np.argsort(rng.random((n, 600)), axis=1)[:, :k].ravel()
    out[rows, cols] = np.tile(w / w.sum(), n)
    return out

def test_a_teacher_act_answers_while_the_largest_ranks_runs(router, client, mesh_cfg, tmp_path):
    centres = limits.MAX_TEACHER_PAIRS // limits.MAX_BATCH  # the most centres a full batch may meet
    rng = np.random.default_rng(0)
    NNQL.from_arrays(rre_states(centres, rng), rng.normal(0, 1, (centres, 13)).astype(np.float32)).save(
        teacher_path(tmp_path, WS), {"workspace": WS})
    session = open_session(mesh_cfg)
    teacher = Teacher(session, tmp_path, mesh_cfg.prefix)
    started = threading.Event()
    real = teacher.ranks

    def ranks(req, workspace):
        started.set()
        return real(req, workspace)
    teacher.ranks = ranks  # before serving: the service keeps the callable it is given
    with Service(session, "teacher", prefix=mesh_cfg.prefix) as svc:
        serve_teacher(svc, teacher)
        wait_for(client, ["teacher"], timeout=10.0, prefix=mesh_cfg.prefix)
        states = rre_states(limits.MAX_BATCH, rng)
        safe = np.ones((limits.MAX_BATCH, 13), bool)
        heavy = RanksRequest(states=NDArray.of(states), safe=NDArray.of(safe))
        cheap = ActRequest(states=NDArray.of(states[:1]), safe=NDArray.of(safe[:1]))
        heavy_session = open_session(mesh_cfg)
        try:
            assert_not_starved(lambda: ask(client, keys.TEACHER_ACT, cheap, timeout=10.0, prefix=mesh_cfg.prefix, workspace=WS),
                               lambda: ask(heavy_session, keys.TEACHER_RANKS, heavy, timeout=120.0, prefix=mesh_cfg.prefix,
                                           workspace=WS),
                               started)
        finally:
            heavy_session.close()
