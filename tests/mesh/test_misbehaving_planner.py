"""A foreign student that misbehaves never makes the evaluator say ``internal`` (issue 18, item 5).

Through a real router on loopback, with the real simulator ('apartment'), oracle and evaluator
wired as their ``main`` functions wire them, and students written here as bare Zenoh queryables
(what a student in another language is to the evaluator): each breaks the act endpoint's contract
in one way (protocol/evaluate.py). The score ends with ``bad_planner`` in one sentence naming the
planner, its key, the step and what was wrong, or (two replies) counts the first reply.

Each test prints the evaluator's reply: docs/hardening.md quotes them (``pytest -s``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import decode, decode_error, encode, to_wire
from protocol.common import ErrorCode
from protocol.evaluate import ScoreRequest
from protocol.limits import MAX_SEED, PLANNER_CALL_TIMEOUT_S
from protocol.mesh import HealthRequest
from protocol.student import StudentActReply, StudentActRequest
from services.evaluate.service import Evaluator, serve_evaluator
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, ask, wait_for
from services.oracle.service import Oracle, serve_oracle

WS = "apartment"
DEADLINE_S = 0.5
"""the per-call deadline these tests ask for (``ScoreRequest.planner_timeout_s``)"""


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """oracle and an evaluator with the contract's default deadline (the simulator: conftest's ``sim``)."""
    oracle_svc = Service(open_session(mesh_cfg), "oracle", prefix=mesh_cfg.prefix)
    serve_oracle(oracle_svc, Oracle(oracle_svc.session, mesh_cfg.prefix, cache_dir=None))
    eval_svc = Service(open_session(mesh_cfg), "evaluate", prefix=mesh_cfg.prefix)
    serve_evaluator(eval_svc, Evaluator(eval_svc.session, mesh_cfg.prefix, tmp_path))
    wait_for(client, ["sim", "oracle", "evaluate"], timeout=10.0, prefix=mesh_cfg.prefix)
    yield SimpleNamespace(session=client, prefix=mesh_cfg.prefix, cfg=mesh_cfg, evaluator=eval_svc)
    eval_svc.close()
    oracle_svc.close()


Answer = Callable[[int, np.ndarray], list[list[int]]]
"""(query number from 1, safe mask (N, 13)) -> the action lists to reply, one reply each"""


class Student:
    """``student/{name}/{ws}/act`` on a bare queryable: replies what ``answer`` says, after ``delay_s``."""

    def __init__(self, cfg, name: str, answer: Answer, delay_s: float = 0.0):
        self.name, self.answer, self.delay_s = name, answer, delay_s
        self.asked = 0
        self.first = threading.Event()
        self.session = open_session(cfg)
        self._queryable = self.session.declare_queryable(keys.STUDENT_ACT.key(cfg.prefix, name=name, workspace=WS),
                                                         zenoh.handlers.FifoChannel(64), complete=True)
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    @property
    def planner(self) -> str:
        return f"student:{self.name}"

    @property
    def key(self) -> str:
        return f"student/{self.name}/{WS}/act"

    def _work(self):
        for query in self._queryable:
            self.asked += 1
            self.first.set()
            safe = decode(query.payload.to_bytes(), StudentActRequest).safe.to_numpy()
            time.sleep(self.delay_s)
            for actions in self.answer(self.asked, safe):
                query.reply(query.key_expr, encode(StudentActReply(actions=actions)))
            query.drop()

    def close(self):
        self._queryable.undeclare()
        self._thread.join(timeout=10.0)
        self.session.close()


@pytest.fixture
def student(mesh_cfg):
    made = []
    yield lambda *a, **kw: made.append(Student(mesh_cfg, *a, **kw)) or made[-1]
    for s in made:
        s.close()


def first_safe(safe: np.ndarray) -> list[int]:
    return [int(np.flatnonzero(s)[0]) if s.any() else 0 for s in safe]


def score(mesh, timeout: float = 60.0, **fields):
    return ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(**fields), timeout=timeout, prefix=mesh.prefix, workspace=WS)


def refusal(mesh, planner: str, **fields) -> RemoteError:
    """The evaluator's ErrorReply to scoring ``planner`` (4 episodes, 50 steps, the tests' deadline), printed."""
    with pytest.raises(RemoteError) as info:
        score(mesh, planner=planner, episodes=4, seed=0, step_limit=50, planner_timeout_s=DEADLINE_S, **fields)
    err = info.value.error
    print(f"\n{planner}: {err.code.value}: {err.message}")
    return info.value


# -- bad answers -----------------------------------------------------------------------------------

@pytest.mark.parametrize("name,answer,wrong", [
    ("fewer", lambda n, safe: [first_safe(safe)[:-1]], "it answered 3 actions for the 4 episodes it was asked about"),
    ("thirteen", lambda n, safe: [[13] * len(safe)], "it answered action 13 for episode "),
    ("negative", lambda n, safe: [[-1] * len(safe)], "it answered action -1 for episode "),
], ids=["fewer-actions", "action-13", "action-minus-1"])
def test_an_answer_other_than_one_action_in_0_to_12_per_map_is_bad_planner_naming_planner_key_and_step(
        mesh, student, name, answer, wrong):
    s = student(name, answer)
    exc = refusal(mesh, s.planner)
    assert exc.code == ErrorCode.bad_planner
    assert exc.error.message.startswith(f"planner {s.planner} on {s.key} at step 1 of 50: {wrong}")
    assert "ValidationError" not in exc.error.message and "\n" not in exc.error.message


def test_a_later_answer_of_the_same_student_is_bad_planner_at_its_step(mesh, student):
    s = student("late_mistake", lambda n, safe: [first_safe(safe) if n <= 3 else first_safe(safe) + [0]])
    exc = refusal(mesh, s.planner)
    assert exc.code == ErrorCode.bad_planner
    assert exc.error.message.startswith(f"planner {s.planner} on {s.key} at step 4 of 50: it answered 5 actions for the 4 ")


def test_a_reply_that_does_not_decode_is_bad_planner(mesh, mesh_cfg):
    session = open_session(mesh_cfg)
    key = keys.STUDENT_ACT.key(mesh.prefix, name="garbage", workspace=WS)

    def reply(query):
        wire = to_wire(StudentActReply(actions=[0]))
        wire["actions"] = ["left"]
        query.reply(query.key_expr, msgpack.packb(wire))
        query.drop()

    queryable = session.declare_queryable(key, reply, complete=True)
    try:
        exc = refusal(mesh, "student:garbage")
    finally:
        queryable.undeclare()
        session.close()
    assert exc.code == ErrorCode.bad_planner
    assert exc.error.message.startswith(f"planner student:garbage on student/garbage/{WS}/act at step 1 of 50: its reply ")


# -- two replies -----------------------------------------------------------------------------------

def test_of_two_replies_to_one_query_the_first_counts_and_the_later_one_is_ignored_and_counted(mesh, student, caplog):
    # the second reply is one Zenoh's default consolidation would have kept: 13 actions for 4 maps
    s = student("twice", lambda n, safe: [first_safe(safe), [13] * 13] if n == 1 else [first_safe(safe)])
    with caplog.at_level(logging.WARNING, logger="lmdpgn.evaluate"):
        reply = score(mesh, planner=s.planner, episodes=4, seed=0, step_limit=10, planner_timeout_s=DEADLINE_S)
    print(f"\n{s.planner}: scored, ignored_replies={reply.ignored_replies}")
    warned = [r.getMessage() for r in caplog.records if "more than once" in r.getMessage()]
    print("\n".join(warned))
    assert (reply.planner, reply.episodes, reply.ignored_replies) == (s.planner, 4, 1)
    assert warned == [(f"planner {s.planner} answered more than once to one query on {s.key} at step 1; the first reply "
                       "counts, later ones are ignored (counted in ScoreReply.ignored_replies)")]


def test_a_score_equals_the_same_score_of_a_student_that_answers_once(mesh, student):
    once = student("once", lambda n, safe: [first_safe(safe)])
    twice = student("every_time_twice", lambda n, safe: [first_safe(safe), [0] * len(safe)])
    a = score(mesh, planner=once.planner, episodes=4, seed=1, step_limit=10, trajectories=4)
    b = score(mesh, planner=twice.planner, episodes=4, seed=1, step_limit=10, trajectories=4)
    assert [t.to_numpy().tolist() for t in a.trajectories] == [t.to_numpy().tolist() for t in b.trajectories]
    assert a.ignored_replies == 0 and b.ignored_replies >= 1


# -- the deadline ----------------------------------------------------------------------------------

def test_a_student_past_the_requests_deadline_is_bad_planner_naming_the_deadline_and_the_score_stops_promptly(mesh, student):
    s = student("slow", lambda n, safe: [first_safe(safe)], delay_s=4.0)
    t0 = time.monotonic()
    exc = refusal(mesh, s.planner)
    waited = time.monotonic() - t0
    print(f"(the score answered after {waited:.2f} s)")
    assert exc.code == ErrorCode.bad_planner
    assert exc.error.message == (f"planner {s.planner} on {s.key} at step 1 of 50: it did not answer within its deadline "
                                 f"of {DEADLINE_S:g} s (ScoreRequest.planner_timeout_s, at most {PLANNER_CALL_TIMEOUT_S:g} s)")
    assert waited < DEADLINE_S + 3.0, waited  # one deadline, not 50 steps of 4 s
    assert s.asked == 1


def refusal_or_none(mesh, planner: str, deadline_s: float) -> RemoteError | None:
    """The evaluator's ErrorReply to a short score of ``planner``, or None if it is scored."""
    try:
        score(mesh, planner=planner, episodes=2, step_limit=5, planner_timeout_s=deadline_s)
    except RemoteError as exc:
        return exc
    return None


def test_the_evaluator_answers_health_and_the_next_score_while_a_student_runs_past_its_deadline(mesh, student):
    s = student("stalling", lambda n, safe: [first_safe(safe)], delay_s=6.0)
    done = {}
    worker = threading.Thread(target=lambda: done.update(exc=refusal_or_none(mesh, s.planner, 3.0)))
    worker.start()
    assert s.first.wait(20.0), "the evaluator never asked the student"
    t0 = time.monotonic()
    health = ask(mesh.session, keys.HEALTH, HealthRequest(), timeout=5.0, prefix=mesh.prefix, service="evaluate",
                 instance=mesh.evaluator.instance)
    latency = time.monotonic() - t0
    assert worker.is_alive(), "the score ended before the health question: the test proves nothing"
    assert health.service == "evaluate" and latency < 1.0, latency
    worker.join(timeout=30.0)
    assert done["exc"].code == ErrorCode.bad_planner
    assert score(mesh, planner="random", episodes=2, step_limit=5).episodes == 2


@pytest.mark.parametrize("value", [0.0, 0.05, PLANNER_CALL_TIMEOUT_S + 1])
def test_a_deadline_outside_its_bounds_is_bad_request_on_planner_timeout_s(mesh, value):
    request = ScoreRequest.model_construct(planner="random", episodes=2, planner_timeout_s=value)
    with pytest.raises(RemoteError) as info:
        ask(mesh.session, keys.EVAL_SCORE, request, timeout=10.0, prefix=mesh.prefix, workspace=WS)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "planner_timeout_s")


# -- seeds and workspaces --------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [MAX_SEED + 1, 2**64 - 1])
def test_a_seed_over_the_contracts_bound_is_bad_request_on_seed(mesh, seed):
    # built unchecked, as a client in another language may send it
    request = ScoreRequest.model_construct(planner="random", episodes=2, seed=seed)
    key = keys.EVAL_SCORE.key(mesh.prefix, workspace=WS)
    (r,) = list(mesh.session.get(key, payload=encode(request), timeout=10.0))
    err = decode_error(r.err.payload.to_bytes())
    print(f"\nseed {seed}: {err.code.value} (field {err.field}): {err.message}")
    assert (err.code, err.field) == (ErrorCode.bad_request, "seed")


def test_the_largest_seed_is_scored(mesh):
    assert score(mesh, planner="random", episodes=2, step_limit=5, seed=MAX_SEED).seed == MAX_SEED


def test_a_workspace_while_no_simulator_is_live_is_not_ready_naming_what_to_start(router, client, mesh_cfg, tmp_path):
    # no simulator at all: the evaluator cannot tell a workspace nobody hosts from a mesh not started yet
    with Service(open_session(mesh_cfg), "evaluate", prefix=mesh_cfg.prefix) as svc:
        serve_evaluator(svc, Evaluator(svc.session, mesh_cfg.prefix, tmp_path))
        wait_for(client, ["evaluate"], timeout=10.0, prefix=mesh_cfg.prefix)
        with pytest.raises(RemoteError) as info:
            ask(client, keys.EVAL_SCORE, ScoreRequest(planner="random", episodes=2), timeout=30.0, prefix=mesh_cfg.prefix,
                workspace="atlantis")
    print(f"\natlantis, no simulator: {info.value.code.value}: {info.value.error.message}")
    assert info.value.code == ErrorCode.not_ready
    assert "lmdpgn serve sim --workspace atlantis" in info.value.error.message
