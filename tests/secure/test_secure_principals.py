"""What a student principal may do on the secure mesh, and what the router drops.

The real services run on a real secure router on loopback, each under its own principal, wired
as their ``main`` functions wire them: the simulator (apartment), the oracle, the embedding
service with a tiny FPV classifier, the teacher, the transfer module and the evaluator (these
three with empty data folders: they answer ``not_ready``, which proves the call reached them),
and the student ``mlp``. ``student-rogue`` is a student principal that attacks the mesh.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.common import ErrorCode, Image, NDArray, Pose
from protocol.distill import DatasetRequest
from protocol.embedding import FpvEmbedRequest
from protocol.evaluate import ScoreRequest
from protocol.mesh import HealthRequest
from protocol.oracle import BestActionRequest
from protocol.sim import ObserveSpec, RenderRequest, ResetRequest, StepRequest
from protocol.teacher import ActRequest, RanksRequest
from services.distill.collect import kd_sample
from services.distill.service import Datasets, serve_datasets
from services.embedding.service import Embedder, serve_embedder
from services.evaluate.service import Evaluator, serve_evaluator
from services.mesh import secure
from services.mesh.config import from_tree
from services.mesh.runtime import NoReply, RemoteError, Service, alive, ask, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace
from services.student.service import Student, serve_student
from services.teacher.service import Teacher, serve_teacher
from tests.mesh.conftest import TINY_FPV_SIZE

WS = "apartment"
NO_IMAGES = ObserveSpec(fpv=False, local_map=False)
IMAGE = Image(format="raw", array=NDArray.of(np.zeros((1, 16, 16, 3), dtype=np.uint8)))
SAFE = NDArray.of(np.ones((1, 13), dtype=bool))
DENIED_WAIT_S = 2.0
"""how long a denied call may wait for an answer that must not come"""


@pytest.fixture(scope="module")
def mesh(secure_mesh, fpv_model, tmp_path_factory):
    p, empty = secure_mesh.prefix, tmp_path_factory.mktemp("empty")
    services = []

    def start(principal: str, name: str, serve, make, instance: str | None = None):
        session = secure_mesh.open(principal)
        svc = Service(session, name, instance=instance, prefix=p)
        serve(svc, make(session))
        services.append(svc)

    start("sim", "sim", serve_simulator, lambda s: Simulator({WS: host(load_workspace(WS), cache_dir=None)}))
    start("oracle", "oracle", serve_oracle, lambda s: Oracle(s, p, cache_dir=None))
    start("embedding", "embedding", serve_embedder, lambda s: Embedder(fpv_model.parents[2]))
    start("teacher", "teacher", serve_teacher, lambda s: Teacher(s, empty, p))
    start("distill", "distill", serve_datasets, lambda s: Datasets(empty))
    start("evaluate", "evaluate", serve_evaluator, lambda s: Evaluator(s, p, empty, planner_timeout_s=2.0))
    start("student-mlp", "student", serve_student, lambda s: Student(s, "mlp", empty, p), instance="mlp")
    operator, student, rogue = (secure_mesh.open(n) for n in ("operator", "student-mlp", "student-rogue"))
    wait_for(operator, ["sim", "oracle", "embedding", "teacher", "distill", "evaluate", "student"], timeout=15.0, prefix=p)
    yield SimpleNamespace(prefix=p, operator=operator, student=student, rogue=rogue, router=secure_mesh.router,
                          open=secure_mesh.open)
    for session in (operator, student, rogue):
        session.close()
    for svc in reversed(services):
        svc.close()


class Impostor:
    """A queryable declared by ``session`` on ``key`` that counts the queries it gets."""

    def __init__(self, session, key: str):
        self.queries = 0
        self._queryable = session.declare_queryable(key, self._answer, complete=True)

    def _answer(self, query):
        self.queries += 1
        query.reply(query.key_expr, b"forged")

    def close(self):
        self._queryable.undeclare()


def _denied(session, endpoint, request, prefix, **params) -> NoReply:
    """The NoReply of a call that must get no answer, within DENIED_WAIT_S."""
    with pytest.raises(NoReply) as caught:
        ask(session, endpoint, request, timeout=DENIED_WAIT_S, prefix=prefix, **params)
    return caught.value


# -- what a student may do --------------------------------------------------------------------

def test_a_student_embeds_images_through_the_embedding_service(mesh):
    images = Image(format="raw", array=NDArray.of(np.zeros((2, TINY_FPV_SIZE, TINY_FPV_SIZE, 3), dtype=np.uint8)))
    reply = ask(mesh.student, keys.EMBED_FPV, FpvEmbedRequest(images=images), timeout=10.0, prefix=mesh.prefix, workspace=WS)
    assert reply.rre.to_numpy().shape[0] == 2


@pytest.mark.parametrize("endpoint, request_", [
    (keys.TEACHER_RANKS, RanksRequest(images=IMAGE, safe=SAFE)),
    (keys.KD_DATASET, DatasetRequest()),
], ids=["teacher-ranks", "kd-dataset"])
def test_a_student_reaches_the_teacher_ranks_and_the_data_set(mesh, endpoint, request_):
    with pytest.raises(RemoteError) as caught:  # the service's own answer: it has nothing trained yet
        ask(mesh.student, endpoint, request_, timeout=10.0, prefix=mesh.prefix, workspace=WS)
    assert caught.value.code == ErrorCode.not_ready


def test_a_student_has_a_planner_scored_by_the_evaluator(mesh):
    reply = ask(mesh.student, keys.EVAL_SCORE, ScoreRequest(planner="oracle", episodes=2, step_limit=20), timeout=60.0,
                prefix=mesh.prefix, workspace=WS)
    assert (reply.planner, reply.episodes) == ("oracle", 2)


def test_the_evaluator_reaches_the_students_own_endpoint(mesh):
    with pytest.raises(RemoteError) as caught:  # the student answers: no model for the apartment yet
        ask(mesh.operator, keys.EVAL_SCORE, ScoreRequest(planner="student:mlp", episodes=1, step_limit=2), timeout=60.0,
            prefix=mesh.prefix, workspace=WS)
    assert "student" in str(caught.value) and "no model" in str(caught.value)


def test_a_student_reads_the_distillation_samples_the_transfer_module_publishes(mesh):
    got = []
    sub = mesh.student.declare_subscriber(keys.KD_SAMPLES.pattern(mesh.prefix), lambda s: got.append(str(s.key_expr)))
    try:
        sample = kd_sample(WS, ("e0", 0, np.zeros(50), 0.0, np.full(13, 1 / 13), np.ones(13, dtype=bool)))
        with mesh.open("distill") as distill:
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:  # the subscription reaches the router first
                distill.put(keys.KD_SAMPLES.key(mesh.prefix, workspace=WS), encode(sample))
                time.sleep(0.05)
        assert got and set(got) == {keys.KD_SAMPLES.key(mesh.prefix, workspace=WS)}
    finally:
        sub.undeclare()


def test_the_operator_sees_the_poses_the_simulator_publishes(mesh):
    got = []
    sub = mesh.operator.declare_subscriber(keys.SIM_POSE.pattern(mesh.prefix), lambda s: got.append(str(s.key_expr)))
    try:
        deadline = time.monotonic() + 5.0  # the simulator publishes once its publisher learns that somebody listens
        while not got and time.monotonic() < deadline:
            obs = ask(mesh.operator, keys.SIM_RESET, ResetRequest(count=1, seed=1, observe=NO_IMAGES), timeout=10.0,
                      prefix=mesh.prefix, workspace=WS)
            ask(mesh.operator, keys.SIM_STEP, StepRequest(episodes=[obs.states[0].episode], actions=[0], observe=NO_IMAGES),
                timeout=10.0, prefix=mesh.prefix, workspace=WS)
            time.sleep(0.05)
        assert got and all(k.startswith(f"{mesh.prefix}/sim/{WS}/pose/") for k in got)
    finally:
        sub.undeclare()


def test_the_students_own_token_is_listed(mesh):
    assert ("student", "mlp") in alive(mesh.operator, mesh.prefix)


# -- what a student may not do ----------------------------------------------------------------

@pytest.mark.parametrize("endpoint, request_", [
    (keys.SIM_RESET, ResetRequest(count=1, seed=0, observe=NO_IMAGES)),
    (keys.SIM_STEP, StepRequest(episodes=["e0"], actions=[0], observe=NO_IMAGES)),
    (keys.SIM_RENDER, RenderRequest(poses=NDArray.of(np.zeros((1, 3))), observe=NO_IMAGES)),
    (keys.ORACLE_BEST_ACTION, BestActionRequest(poses=[Pose(x=1.0, y=1.0, psi=0.0)])),
    (keys.TEACHER_ACT, ActRequest(images=IMAGE, safe=SAFE)),
], ids=["sim-reset", "sim-step", "sim-render", "oracle", "teacher-act"])
def test_a_student_cannot_call_what_is_not_its_part(mesh, endpoint, request_):
    assert _denied(mesh.rogue, endpoint, request_, mesh.prefix, workspace=WS).reason == "unmatched"


def test_a_student_cannot_ask_another_services_health(mesh):
    sim_instance = next(i for s, i in alive(mesh.operator, mesh.prefix) if s == "sim")
    assert ask(mesh.operator, keys.HEALTH, HealthRequest(), timeout=5.0, prefix=mesh.prefix, service="sim",
               instance=sim_instance).service == "sim"
    _denied(mesh.rogue, keys.HEALTH, HealthRequest(), mesh.prefix, service="sim", instance=sim_instance)


@pytest.mark.parametrize("endpoint, params", [
    (keys.SIM_STEP, {"workspace": "office"}),
    (keys.SIM_INFO, {"workspace": "office"}),
    (keys.STUDENT_ACT, {"name": "mlp2", "workspace": "office"}),
], ids=["sim-step", "sim-info", "other-student"])
def test_a_students_queryable_on_another_services_key_gets_no_query(mesh, endpoint, params):
    # Nobody serves these keys (no simulator hosts the office, no student mlp2 runs): on an open
    # router the impostor would get every query, as it would while a service restarts. The
    # impostor oracle and evaluator: tests/secure/test_secure_impostor.py.
    impostor = Impostor(mesh.rogue, endpoint.key(mesh.prefix, **params))
    try:
        time.sleep(0.2)  # give the declaration time to reach the router (where the ACL drops it)
        replies = list(mesh.operator.get(endpoint.key(mesh.prefix, **params), timeout=DENIED_WAIT_S))
        assert not [r for r in replies if r.ok is not None and r.ok.payload.to_bytes() == b"forged"]
        assert impostor.queries == 0
    finally:
        impostor.close()


@pytest.mark.parametrize("key", ["teacher/apartment/ranks", "kd/apartment/samples", "sim/apartment/pose/e0", "alive/sim/x"])
def test_a_students_put_and_delete_go_nowhere(mesh, key):
    seen = []
    sub = mesh.router.declare_subscriber(f"{mesh.prefix}/**", lambda s: seen.append((str(s.kind), str(s.key_expr))))
    try:
        time.sleep(0.1)
        for _ in range(5):
            mesh.rogue.put(f"{mesh.prefix}/{key}", b"forged")
            mesh.rogue.delete(f"{mesh.prefix}/{key}")
        with mesh.open("distill") as distill:  # the control: an allowed put arrives at the same subscriber
            deadline = time.monotonic() + 5.0
            while not any(k.endswith("/kd/office/samples") for _, k in seen) and time.monotonic() < deadline:
                distill.put(keys.KD_SAMPLES.key(mesh.prefix, workspace="office"), b"x")
                time.sleep(0.05)
        assert {k for _, k in seen} == {keys.KD_SAMPLES.key(mesh.prefix, workspace="office")}
    finally:
        sub.undeclare()


def test_a_students_forged_tokens_are_not_listed(mesh):
    forged = [mesh.rogue.liveliness().declare_token(keys.ALIVE.key(mesh.prefix, service=s, instance=i))
              for s, i in (("sim", "forged"), ("evaluate", "forged"), ("student", "mlp2"), ("student", "rogue-extra"))]
    try:
        time.sleep(0.2)
        assert all(i != "forged" and i != "mlp2" and i != "rogue-extra" for _, i in alive(mesh.operator, mesh.prefix))
        router_view = [str(r.ok.key_expr) for r in mesh.router.liveliness().get(keys.alive_pattern(mesh.prefix), timeout=1.0)
                       if r.ok is not None]
        assert not [k for k in router_view if "forged" in k or "mlp2" in k or "extra" in k]
    finally:
        for token in forged:
            token.undeclare()


def test_a_connection_with_one_principals_certificate_and_anothers_password_may_do_nothing(mesh, secure_mesh):
    creds = str(secure_mesh.creds)
    tree = secure.client_config(creds, "sim", [secure_mesh.endpoint])  # the simulator's name and password ...
    tree["transport"]["link"]["tls"].update(connect_certificate=f"{creds}/student-rogue.pem",
                                            connect_private_key=f"{creds}/student-rogue.key")  # ... a student's certificate
    with zenoh.open(from_tree(tree)) as stolen:
        impostor = Impostor(stolen, keys.SIM_INFO.key(mesh.prefix, workspace="office"))
        time.sleep(0.2)
        assert list(mesh.operator.get(keys.SIM_INFO.key(mesh.prefix, workspace="office"), timeout=DENIED_WAIT_S)) == []
        assert impostor.queries == 0
        impostor.close()


def test_the_services_keep_serving_after_the_attacks(mesh):
    obs = ask(mesh.operator, keys.SIM_RESET, ResetRequest(count=1, seed=0, observe=NO_IMAGES), timeout=10.0,
              prefix=mesh.prefix, workspace=WS)
    assert len(obs.states) == 1
