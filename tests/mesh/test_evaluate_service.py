"""The evaluation service (``eval/{ws}/score``) through a real router on loopback, with the real
simulator ('apartment') and oracle, wired as their ``main`` functions wire them, and students
written here: a fake one that answers the first safe action, one that stops answering after a
few steps (it keeps the queries unanswered, as a frozen process does), and a slow one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import decode, encode
from protocol.common import ErrorCode, NDArray
from protocol.evaluate import ScoreRequest
from protocol.mesh import HealthRequest
from protocol.student import StudentActReply, StudentActRequest
from services.evaluate.episodes import JSON_FIELDS, STABLE_FIELDS, OraclePlanner, RandomPlanner, StudentPlanner, evaluate
from services.evaluate.service import MAX_EPISODE_STEPS, MAX_EPISODES
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, alive, ask
from tests.mesh.conftest import scoring_services

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]
PLANNER_TIMEOUT_S = 1.5
"""the evaluator's wait for each planner answer in these tests (60 s in the service)"""


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """oracle and evaluator on the test's mesh (the simulator comes from conftest's ``sim``)."""
    with scoring_services(client, mesh_cfg, tmp_path, planner_timeout_s=PLANNER_TIMEOUT_S) as mesh:
        yield mesh


def score(mesh, timeout: float = 120.0, workspace: str = WS, **fields):
    return ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(**fields), timeout=timeout, prefix=mesh.prefix, workspace=workspace)


def stable(summary: dict) -> dict:
    return {k: (list(summary[k]) if k == "success_ci95" else summary[k]) for k in STABLE_FIELDS}


class FakeStudent:
    """``student/{name}/{ws}/act`` on a raw queryable: the first safe action of every map for the
    first ``answers`` requests (all of them with None), after ``delay_s``; later requests are kept
    unanswered until ``close``, as a frozen student keeps them."""

    def __init__(self, cfg, name: str, answers: int | None = None, delay_s: float = 0.0, by_map: bool = False):
        self.session = open_session(cfg)
        self.answers, self.delay_s, self.by_map = answers, delay_s, by_map
        self.asked = 0
        self.first = threading.Event()
        self._held = []
        self._queryable = self.session.declare_queryable(keys.STUDENT_ACT.key(cfg.prefix, name=name, workspace=WS),
                                                         zenoh.handlers.FifoChannel(64), complete=True)
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def _work(self):
        for query in self._queryable:
            self.asked += 1
            self.first.set()
            if self.answers is not None and self.asked > self.answers:
                self._held.append(query)  # frozen: never answered
                continue
            req = decode(query.payload.to_bytes(), StudentActRequest)
            safe = req.safe.to_numpy()
            time.sleep(self.delay_s)
            if self.by_map:  # a safe action that depends on every pixel of the local map
                maps = req.local_maps.array.to_numpy().reshape(len(safe), -1).astype(np.int64)
                actions = [int(np.flatnonzero(s)[int(m @ np.arange(1, m.size + 1)) % s.sum()]) if s.any() else 0
                           for s, m in zip(safe, maps)]
            else:
                actions = [int(np.flatnonzero(s)[0]) if s.any() else 0 for s in safe]
            query.reply(query.key_expr, encode(StudentActReply(actions=actions, probs=NDArray.of(safe.astype(np.float32)))))
            query.drop()

    def close(self):
        self._queryable.undeclare()
        self._thread.join(timeout=5.0)
        for q in self._held:
            q.drop()
        self.session.close()


@pytest.fixture
def students(mesh_cfg):
    made = []
    yield lambda *a, **kw: made.append(FakeStudent(mesh_cfg, *a, **kw)) or made[-1]
    for s in made:
        s.close()


# -- scores ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("planner", ["random", "oracle"])
def test_a_score_through_the_service_equals_the_in_process_evaluate_with_the_same_seed(mesh, planner):
    reply = score(mesh, planner=planner, episodes=12, seed=3, trajectories=2)
    local = RandomPlanner(seed=3) if planner == "random" else OraclePlanner(mesh.session, WS, mesh.prefix)
    summary, records = evaluate(mesh.session, WS, local, episodes=12, seed=3, prefix=mesh.prefix)
    assert stable(reply.model_dump(mode="json", exclude={"trajectories"})) == stable(summary)
    assert [t.to_numpy().tolist() for t in reply.trajectories] == [[list(p) for p in r["trajectory"]] for r in records[:2]]


def test_the_oracle_beats_random_on_the_same_starts(mesh):
    oracle = score(mesh, planner="oracle", episodes=12, seed=0, trajectories=12)
    random = score(mesh, planner="random", episodes=12, seed=0, trajectories=12)
    assert [t.to_numpy()[0].tolist() for t in oracle.trajectories] == [t.to_numpy()[0].tolist() for t in random.trajectories]
    assert oracle.success_rate > random.success_rate


@pytest.mark.parametrize("robot", ["wide_diff_drive", "small_holonomic"])
def test_the_oracle_plans_for_the_body_of_the_robot_it_is_scored_on(mesh, robot):
    reply = score(mesh, planner="oracle", episodes=12, seed=0, robot=robot)
    assert reply.robot == robot
    assert reply.success_rate >= 0.9 and reply.collisions_per_episode == 0.0


def test_starts_that_a_wider_body_does_not_fit_are_drawn_again_and_counted(mesh):
    wide = score(mesh, planner="random", episodes=40, seed=0, robot="wide_diff_drive", trajectories=1)
    paper = score(mesh, planner="random", episodes=40, seed=0, trajectories=1)
    assert wide.starts_redrawn > 0 and paper.starts_redrawn == 0


def test_a_robot_the_simulator_does_not_ship_is_bad_request_on_robot(mesh):
    with pytest.raises(RemoteError) as info:
        score(mesh, planner="random", episodes=2, robot="hexapod")
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "robot"), info.value.error.message
    assert "wide_diff_drive" in info.value.error.message


def test_episodes_score_alike_in_any_batch(mesh):
    a, ra = evaluate(mesh.session, WS, RandomPlanner(seed=1), episodes=10, seed=1, prefix=mesh.prefix, batch=3)
    b, rb = evaluate(mesh.session, WS, RandomPlanner(seed=1), episodes=10, seed=1, prefix=mesh.prefix)
    assert stable(a) == stable(b)
    assert [r["trajectory"] for r in ra] == [r["trajectory"] for r in rb]


def test_episodes_with_images_score_alike_in_any_batch(mesh, students):
    """Batched, the first images come from ``sim/{ws}/render`` instead of the reset: a student whose
    every action depends on every pixel of its local maps sees the same maps."""
    students("bymap", by_map=True)
    planner = lambda: StudentPlanner(mesh.session, WS, "bymap", mesh.prefix)  # noqa: E731
    a, ra = evaluate(mesh.session, WS, planner(), episodes=7, seed=2, step_limit=15, prefix=mesh.prefix, batch=3)
    b, rb = evaluate(mesh.session, WS, planner(), episodes=7, seed=2, step_limit=15, prefix=mesh.prefix)
    assert stable(a) == stable(b)
    assert [r["trajectory"] for r in ra] == [r["trajectory"] for r in rb]


def test_a_student_on_the_mesh_is_scored_and_its_picture_is_drawn(mesh, students):
    students("fake")
    reply = score(mesh, planner="student:fake", episodes=6, seed=0, step_limit=20, trajectories=1)
    assert (reply.workspace, reply.planner, reply.episodes, reply.seed) == (WS, "student:fake", 6, 0)
    assert len(reply.trajectories) == 1 and reply.trajectories[0].to_numpy().shape[1] == 3
    picture = Path(reply.picture)
    assert picture.is_file() and picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert picture.is_relative_to(mesh.data_dir / "eval" / WS)


# -- failures --------------------------------------------------------------------------------------

def test_a_planner_that_stops_answering_mid_run_is_bad_planner_naming_it_promptly(mesh, students):
    students("foo", answers=3)
    t0 = time.monotonic()
    with pytest.raises(RemoteError) as info:
        score(mesh, planner="student:foo", episodes=4, seed=0, step_limit=50)
    waited = time.monotonic() - t0
    assert info.value.code == ErrorCode.bad_planner
    assert ("planner student:foo on student/foo/apartment/act at step 4 of 50: it did not answer within its deadline "
            f"of {PLANNER_TIMEOUT_S:g} s") in info.value.error.message
    assert waited < PLANNER_TIMEOUT_S + 8.0, waited
    assert score(mesh, planner="random", episodes=2).episodes == 2  # and the evaluator serves the next


def test_a_planner_nobody_serves_is_not_ready_at_once(mesh):
    t0 = time.monotonic()
    with pytest.raises(RemoteError) as info:
        score(mesh, planner="student:nobody", episodes=2)
    assert info.value.code == ErrorCode.not_ready
    assert "planner student:nobody stopped answering on student/nobody/apartment/act after 0 of 50 steps" in info.value.error.message
    assert time.monotonic() - t0 < PLANNER_TIMEOUT_S + 5.0


@pytest.mark.parametrize("planner", ["teacher2", "student:", "student:a/b", "student:*", "Random", ""])
def test_a_bad_planner_is_bad_request_on_planner(mesh, planner):
    with pytest.raises(RemoteError) as info:
        score(mesh, planner=planner, episodes=2)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "planner"), info.value.error.message


def _sim_requests(mesh) -> int:
    (instance,) = [i for _, i in alive(mesh.session, mesh.prefix, "sim")]
    return ask(mesh.session, keys.HEALTH, HealthRequest(), prefix=mesh.prefix, service="sim", instance=instance).requests


@pytest.mark.parametrize("episodes,step_limit,field", [(MAX_EPISODES + 1, 1, "episodes"),
                                                       (MAX_EPISODES, MAX_EPISODE_STEPS // MAX_EPISODES + 1, None),
                                                       (200, 1000, None)])
def test_a_request_over_the_cost_limit_is_bad_request_before_any_work(mesh, episodes, step_limit, field):
    before = _sim_requests(mesh)
    t0 = time.monotonic()
    # built unchecked, as a client in another language may send it: the service must refuse it
    request = ScoreRequest.model_construct(planner="oracle", episodes=episodes, step_limit=step_limit)
    with pytest.raises(RemoteError) as info:
        ask(mesh.session, keys.EVAL_SCORE, request, timeout=30.0, prefix=mesh.prefix, workspace=WS)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, field), info.value.error.message
    assert time.monotonic() - t0 < 2.0
    assert _sim_requests(mesh) == before + 1  # the health question just asked, no reset


def test_a_workspace_no_live_simulator_hosts_is_not_found_on_workspace_naming_what_to_start(mesh):
    with pytest.raises(RemoteError) as info:
        score(mesh, planner="random", episodes=2, workspace="atlantis")
    print(f"\natlantis: {info.value.code.value} (field {info.value.field}): {info.value.error.message}")
    assert (info.value.code, info.value.field) == (ErrorCode.not_found, "workspace")
    assert "lmdpgn up --workspace atlantis" in info.value.error.message


def test_health_answers_while_a_scoring_runs(mesh, students):
    slow = students("slow", delay_s=0.2)
    done = {}
    worker = threading.Thread(target=lambda: done.update(reply=score(mesh, planner="student:slow", episodes=2, step_limit=12)))
    worker.start()
    assert slow.first.wait(20.0), "the evaluator never asked the student"
    t0 = time.monotonic()
    health = ask(mesh.session, keys.HEALTH, HealthRequest(), timeout=5.0, prefix=mesh.prefix, service="evaluate",
                 instance=mesh.evaluator.instance)
    latency = time.monotonic() - t0
    assert worker.is_alive(), "the scoring ended before the health question: the test proves nothing"
    assert health.service == "evaluate" and latency < 1.0, latency
    worker.join(timeout=60.0)
    assert done["reply"].planner == "student:slow"


# -- the command -----------------------------------------------------------------------------------

def _eval_cli(mesh, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "services.cli", "eval", "--planner", "random", "--workspace", WS, "--episodes", "5",
           "--seed", "1", "--json", "--connect", mesh.cfg.connect[0], "--prefix", mesh.prefix, *extra]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, done.stdout
    return json.loads(lines[0])


def test_the_eval_command_asks_the_service_when_it_is_up_and_prints_the_same_fields_as_in_process(mesh):
    remote = _eval_cli(mesh)
    local = _eval_cli(mesh, "--in-process")
    assert list(remote) == list(local) == list(JSON_FIELDS)
    assert remote["picture"] and Path(remote["picture"]).is_file() and local["picture"] is None
    assert {k: remote[k] for k in STABLE_FIELDS} == {k: local[k] for k in STABLE_FIELDS}
