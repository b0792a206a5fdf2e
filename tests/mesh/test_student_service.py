"""The student service (``student/{name}/{ws}/act``, services/student/service.py) through a real
router on loopback, with a fake ``embed/{ws}/lmd`` so that no torch classifier is needed.

The fake embedding service (``tests.fakes.FakeLmd``) reads each local map's corner pixel: red =
the place (its descriptor is ``DESC[place]``), green = m and blue = 14 + j, so that
``phi = 30*m + j`` degrees with j in -14..14 (``round(phi / 30) = m``). The student's MLP (docs/design.md §7's D -> 2048 -> 1024 -> 13)
is given weights here (``with_best``) so that its best canonical action at place p is ``BEST[p]``,
and saved with ``save_student`` at ``student_path``. Expected replies are computed in this file
from the model's canonical probabilities with the shift written out.

One router serves the module; each test has its own key prefix, services and data folder.
"""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from protocol import keys
from protocol.common import ErrorCode, Image, NDArray, Pose
from protocol.mesh import HealthRequest
from protocol.sim import EpisodeState, Observations
from protocol.student import StudentActRequest
from services.evaluate.episodes import StudentPlanner
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, alive, ask, wait_for
from services.student.mlp import build_mlp
from services.student.service import Student, serve_student
from services.student.train import FORMAT, save_student, student_path
from tests.fakes import MAP_SIDE, FakeLmd, corner_maps, raw
from tests.mesh.conftest import one_router_per_module

WS = "apartment"
NAME = "mlp"
PLACES = 8

_rng = np.random.default_rng(0)
DESC = np.zeros((PLACES, 50), np.float32)
for _p in range(PLACES):
    DESC[_p, _rng.choice(50, 5, replace=False)] = (1.0 / np.arange(1, 6)) / (1.0 / np.arange(1, 6)).sum()
BEST = np.array([3, 1, 7, 12, 0, 5, 9, 2])
"""the model's best canonical action at each place"""


mesh_cfg, router = one_router_per_module("student")


def with_best(best: np.ndarray, seed: int) -> torch.nn.Module:
    """The MLP whose logits at place p are peaked at canonical action ``best[p]`` (the others small,
    distinct). Weights set, not fitted (instant): the first two layers pass the descriptor through
    (it is non-negative, so the ReLUs keep it), the last maps it to the logits by least squares."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0.0, 0.3, (PLACES, 13))
    logits[np.arange(PLACES), best] = 4.0
    lin = np.linalg.lstsq(DESC.astype(np.float64), logits, rcond=None)[0].T  # (13, 50): lin @ DESC[p] = logits[p]
    model = build_mlp()
    with torch.no_grad():
        for layer in model:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.zero_()
                layer.bias.zero_()
        model[0].weight[:50, :50] = torch.eye(50)
        model[2].weight[:50, :50] = torch.eye(50)
        model[4].weight[:, :50] = torch.as_tensor(lin, dtype=torch.float32)
    model.eval()
    return model


@pytest.fixture(scope="module")
def models():
    """Two students: best canonical action BEST, and BEST turned by 4 actions."""
    a = with_best(BEST, 0)
    b = with_best(np.where(BEST == 0, 0, 1 + (BEST - 1 + 4) % 12), 1)
    assert (canonical(a, np.arange(PLACES)).argmax(axis=1) == BEST).all()
    return a, b


def canonical(model, places) -> np.ndarray:
    with torch.no_grad():
        return torch.softmax(model(torch.as_tensor(DESC[places])), -1).numpy().astype(np.float64)


def save(data_dir, model) -> None:
    save_student(student_path(data_dir, WS, NAME), model, {"format": FORMAT, "workspace": WS, "name": NAME, "d_in": 50})


def expected(model, places, m, safe) -> tuple[np.ndarray, np.ndarray]:
    """(actions, probabilities) the student must answer: canonical -> robot (robot action k >= 1
    takes canonical 1 + ((k-1) - m) mod 12; 0 stays), masked, renormalised, first argmax."""
    c = canonical(model, places)
    robot = np.empty_like(c)
    robot[:, 0] = c[:, 0]
    for k in range(1, 13):
        robot[:, k] = c[np.arange(len(c)), 1 + ((k - 1) - np.asarray(m)) % 12]
    p = np.where(safe, robot, 0.0)
    tot = p.sum(axis=1, keepdims=True)
    p = np.divide(p, tot, out=np.zeros_like(p), where=tot > 0)
    actions = np.array([np.flatnonzero(s & (row == row[s].max()))[0] if s.any() else 0 for row, s in zip(p, safe)])
    return actions, p


@pytest.fixture
def mesh(router, client, mesh_cfg, tmp_path):
    """The fake embedding and the student service (data folder tmp_path) on the test's mesh."""
    emb = Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix)
    emb.serve(keys.EMBED_LMD, FakeLmd(DESC))
    emb.ready()
    session = open_session(mesh_cfg)
    svc = Service(session, "student", instance=NAME, prefix=mesh_cfg.prefix)
    serve_student(svc, Student(session, NAME, tmp_path, mesh_cfg.prefix))
    wait_for(client, ["embedding", "student"], timeout=30.0, prefix=mesh_cfg.prefix)
    yield SimpleNamespace(session=client, data_dir=tmp_path, prefix=mesh_cfg.prefix, emb=emb, svc=svc, cfg=mesh_cfg)
    svc.close()
    emb.close()


def act(mesh, local_maps: Image, safe: np.ndarray, temperature: float | None = 0.0, draws: np.ndarray | None = None):
    """The student's reply; greedy (temperature 0) unless told otherwise."""
    req = StudentActRequest(local_maps=local_maps, safe=NDArray.of(safe), temperature=temperature,
                            draws=None if draws is None else NDArray.of(np.asarray(draws)))
    return ask(mesh.session, keys.STUDENT_ACT, req, timeout=30.0, prefix=mesh.prefix, name=NAME, workspace=WS)


def drawn(p: np.ndarray, safe: np.ndarray, temperature: float, draws: np.ndarray) -> list[int]:
    """The actions a drawing student must answer, written out: weights p^(1/T) on the safe actions,
    the first action (index order) whose running sum exceeds draw x total; 0 with nothing safe."""
    out = []
    for row, s, u in zip(p.astype(np.float64), safe, draws):
        w = [row[k] ** (1 / temperature) if s[k] and row[k] > 0 else 0.0 for k in range(13)]
        run, pick = 0.0, None
        for k in range(13):
            run += w[k]
            if pick is None and w[k] > 0 and run > u * sum(w):
                pick = k
        out.append(pick if pick is not None else (int(np.flatnonzero(s)[0]) if s.any() else 0))
    return out


def _cases(seed: int = 1, n: int = 24):
    rng = np.random.default_rng(seed)
    places = rng.integers(0, PLACES, n)
    m = rng.integers(0, 12, n)
    jitter = rng.integers(-14, 15, n)
    safe = rng.random((n, 13)) < 0.6
    safe[0] = False  # no safe action
    safe[1] = True
    return places, m, jitter, safe


# -- answers ---------------------------------------------------------------------------------------

def test_the_action_is_the_best_safe_action_of_the_canonical_probabilities_shifted_back_by_phi(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases()
    reply = act(mesh, raw(corner_maps(places, m, jitter)), safe)
    want_actions, want_p = expected(models[0], places, m, safe)
    assert reply.actions == want_actions.tolist()
    np.testing.assert_allclose(reply.probs.to_numpy(), want_p, rtol=1e-5, atol=1e-7)


def test_with_every_action_safe_the_answer_is_the_best_canonical_action_carried_into_the_robot_frame(mesh, models):
    save(mesh.data_dir, models[0])
    places = np.repeat(np.arange(PLACES), 12)
    m = np.tile(np.arange(12), PLACES)
    reply = act(mesh, raw(corner_maps(places, m)), np.ones((len(places), 13), bool))
    best = BEST[places]
    assert reply.actions == np.where(best == 0, 0, 1 + (best - 1 + m) % 12).tolist()


def test_probabilities_are_zero_on_unsafe_actions_and_sum_to_one(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(2)
    p = act(mesh, raw(corner_maps(places, m, jitter)), safe).probs.to_numpy()
    assert p.dtype == np.float32 and p.shape == (len(places), 13)
    assert (p[~safe] == 0).all()
    has = safe.any(axis=1)
    np.testing.assert_allclose(p[has].sum(axis=1), 1.0, rtol=1e-5)
    assert (p[~has] == 0).all()


def test_every_action_is_safe_and_a_row_with_no_safe_action_answers_0(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(3)
    actions = act(mesh, raw(corner_maps(places, m, jitter)), safe).actions
    assert actions[0] == 0 and not safe[0].any()
    assert all(safe[i, a] for i, a in enumerate(actions) if safe[i].any())


def test_one_local_map_of_shape_h_w_3_is_one_request_row(mesh, models):
    save(mesh.data_dir, models[0])
    one = corner_maps([2], [5])
    reply = act(mesh, raw(one[0]), np.ones((1, 13), bool))
    assert reply.actions == act(mesh, raw(one), np.ones((1, 13), bool)).actions


def test_the_student_planner_answers_the_students_actions(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(4, 6)
    states = [EpisodeState(episode=f"eval-0-{i}", step=0, pose=Pose(x=0.0, y=0.0, psi=0.0), safe=s.tolist(), collided=False,
                           done=False, success=False, path_length_m=0.0, collisions=0) for i, s in enumerate(safe)]
    obs = Observations(workspace=WS, states=states, local_map=raw(corner_maps(places, m, jitter)))
    planner = StudentPlanner(mesh.session, WS, student=NAME, prefix=mesh.prefix, temperature=0.0)
    assert planner.name == f"student:{NAME}" and planner.observe.local_map and not planner.observe.fpv
    assert planner.act(states, obs, list(range(len(states)))) == expected(models[0], places, m, safe)[0].tolist()


# -- drawing ---------------------------------------------------------------------------------------

def test_at_a_temperature_the_action_is_drawn_from_the_safe_probabilities_by_the_requests_draws(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(5, 40)
    draws = np.random.default_rng(5).random(len(places))
    _, p = expected(models[0], places, m, safe)
    for t in (0.2, 1.0, 3.0):
        reply = act(mesh, raw(corner_maps(places, m, jitter)), safe, temperature=t, draws=draws)
        assert reply.actions == drawn(p, safe, t, draws), t


def test_equal_draws_give_equal_actions_and_other_draws_other_actions(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, safe = np.zeros(64, int), np.zeros(64, int), np.ones((64, 13), bool)
    draws = np.linspace(0, 0.999, 64)
    a = act(mesh, raw(corner_maps(places, m)), safe, temperature=5.0, draws=draws).actions
    assert a == act(mesh, raw(corner_maps(places, m)), safe, temperature=5.0, draws=draws).actions
    assert len(set(a)) > 1  # a warm student at one place spreads its actions over its draws


def test_without_draws_the_student_draws_its_own_safe_actions_at_its_own_temperature(mesh, models):
    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(6, 200)
    actions = act(mesh, raw(corner_maps(places, m, jitter)), safe, temperature=None).actions
    assert actions[0] == 0 and all(safe[i, a] for i, a in enumerate(actions) if safe[i].any())


def test_a_student_served_at_temperature_0_answers_the_argmax_when_a_request_names_none(mesh, models):
    save_student(student_path(mesh.data_dir, WS, "greedy"), models[0], {"format": FORMAT, "workspace": WS, "name": "greedy", "d_in": 50})
    session = open_session(mesh.cfg)
    with Service(session, "student", instance="greedy", prefix=mesh.prefix) as svc:
        serve_student(svc, Student(session, "greedy", mesh.data_dir, mesh.prefix, temperature=0.0))
        for _ in range(300):  # at most ~30 s
            if ("student", "greedy") in alive(mesh.session, mesh.prefix, timeout=0.1):
                break
        places, m, jitter, safe = _cases(8)
        req = StudentActRequest(local_maps=raw(corner_maps(places, m, jitter)), safe=NDArray.of(safe),
                                draws=NDArray.of(np.full(len(places), 0.999)))
        reply = ask(mesh.session, keys.STUDENT_ACT, req, timeout=30.0, prefix=mesh.prefix, name="greedy", workspace=WS)
    assert reply.actions == expected(models[0], places, m, safe)[0].tolist()


def test_the_student_planner_hands_the_student_one_draw_per_episode_and_step(mesh, models):
    from services.core.draws import episode_draws
    from services.evaluate.episodes import STUDENT_SALT
    from services.student.mlp import ACT_TEMPERATURE

    save(mesh.data_dir, models[0])
    places, m, jitter, safe = _cases(7, 8)
    ids, steps = [f"eval.x.1-3-{i}" for i in range(8)], [i % 3 for i in range(8)]
    states = [EpisodeState(episode=e, step=t, pose=Pose(x=0.0, y=0.0, psi=0.0), safe=s.tolist(), collided=False,
                           done=False, success=False, path_length_m=0.0, collisions=0) for e, t, s in zip(ids, steps, safe)]
    obs = Observations(workspace=WS, states=states, local_map=raw(corner_maps(places, m, jitter)))
    got = StudentPlanner(mesh.session, WS, student=NAME, prefix=mesh.prefix).act(states, obs, list(range(8)))
    _, p = expected(models[0], places, m, safe)
    assert got == drawn(p, safe, ACT_TEMPERATURE, episode_draws(ids, steps, salt=STUDENT_SALT))


# -- models ----------------------------------------------------------------------------------------

def test_no_model_is_not_ready_naming_lmdpgn_train_student(mesh):
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn train student --workspace {WS}" in info.value.error.message


def test_a_corrupt_model_is_not_ready(mesh):
    path = student_path(mesh.data_dir, WS, NAME)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a student")
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    assert info.value.code == ErrorCode.not_ready


def test_a_model_replaced_while_the_service_runs_is_served(mesh, models):
    places = np.arange(PLACES)
    m = np.zeros(PLACES, int)
    safe = np.ones((PLACES, 13), bool)
    save(mesh.data_dir, models[0])
    assert act(mesh, raw(corner_maps(places, m)), safe).actions == expected(models[0], places, m, safe)[0].tolist()
    path = student_path(mesh.data_dir, WS, NAME)
    before = path.stat()
    save(mesh.data_dir, models[1])
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))  # even within one file-time tick
    want = expected(models[1], places, m, safe)[0].tolist()
    assert want != expected(models[0], places, m, safe)[0].tolist()
    assert act(mesh, raw(corner_maps(places, m)), safe).actions == want


def test_the_student_lists_its_workspace_in_its_health_once_it_has_a_model(mesh, models):
    health = lambda: ask(mesh.session, keys.HEALTH, HealthRequest(), timeout=10.0, prefix=mesh.prefix,  # noqa: E731
                         service="student", instance=NAME)
    assert health().workspaces == []
    save(mesh.data_dir, models[0])
    act(mesh, raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    save(mesh.data_dir, models[1])
    act(mesh, raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    assert health().workspaces == [WS]


# -- bad requests ----------------------------------------------------------------------------------

BAD_SAFE = {
    "not-bool": lambda: np.ones((2, 13), np.uint8),
    "12-actions": lambda: np.ones((2, 12), bool),
    "1d": lambda: np.ones(13, bool),
    "3d": lambda: np.ones((2, 13, 1), bool),
    "no-rows": lambda: np.ones((0, 13), bool),
}


@pytest.mark.parametrize("case", list(BAD_SAFE), ids=list(BAD_SAFE))
def test_a_bad_safe_mask_is_bad_request_on_safe_and_the_next_request_is_answered(mesh, models, case):
    save(mesh.data_dir, models[0])
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0, 1], [0, 0])), BAD_SAFE[case]())
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "safe"), info.value.error.message
    assert len(act(mesh, raw(corner_maps([0, 1], [0, 0])), np.ones((2, 13), bool)).actions) == 2


@pytest.mark.parametrize("n_maps,n_safe", [(3, 2), (2, 3)])
def test_as_many_safe_masks_as_local_maps_or_bad_request_on_local_maps(mesh, models, n_maps, n_safe):
    save(mesh.data_dir, models[0])
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps(np.zeros(n_maps, int), np.zeros(n_maps, int))), np.ones((n_safe, 13), bool))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "local_maps")


def test_one_map_with_as_many_safe_masks_as_its_height_is_bad_request_on_local_maps(mesh, models):
    save(mesh.data_dir, models[0])
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0], [0])[0]), np.ones((MAP_SIDE, 13), bool))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "local_maps")


BAD_DRAWS = {
    "float32": lambda n: np.full(n, 0.5, np.float32),
    "too-few": lambda n: np.full(n - 1, 0.5),
    "2d": lambda n: np.full((n, 1), 0.5),
    "one": lambda n: np.full(n, 1.0),
    "negative": lambda n: np.full(n, -0.1),
    "nan": lambda n: np.full(n, np.nan),
}


@pytest.mark.parametrize("case", list(BAD_DRAWS), ids=list(BAD_DRAWS))
def test_bad_draws_are_bad_request_on_draws_and_the_next_request_is_answered(mesh, models, case):
    save(mesh.data_dir, models[0])
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0, 1], [0, 0])), np.ones((2, 13), bool), temperature=0.5, draws=BAD_DRAWS[case](2))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "draws"), info.value.error.message
    assert len(act(mesh, raw(corner_maps([0, 1], [0, 0])), np.ones((2, 13), bool), temperature=0.5, draws=[0.1, 0.9]).actions) == 2


@pytest.mark.parametrize("t", [-0.1, 100.5, float("inf")])
def test_a_temperature_out_of_range_is_bad_request_on_temperature(mesh, models, t):
    save(mesh.data_dir, models[0])
    req = StudentActRequest.model_construct(local_maps=raw(corner_maps([0], [0])), safe=NDArray.of(np.ones((1, 13), bool)),
                                            temperature=t, draws=None)  # unchecked here: the service must refuse it
    with pytest.raises(RemoteError) as info:
        ask(mesh.session, keys.STUDENT_ACT, req, timeout=30.0, prefix=mesh.prefix, name=NAME, workspace=WS)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "temperature"), info.value.error.message


def test_local_maps_the_embedding_service_refuses_are_bad_request_on_local_maps(mesh, models):
    save(mesh.data_dir, models[0])
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(np.zeros((2, 4, 4, 3), np.uint8)), np.ones((2, 13), bool))
    assert info.value.code == ErrorCode.bad_request and info.value.field.startswith("local_maps")


def test_without_an_embedding_service_the_student_is_not_ready_naming_it(mesh, models):
    save(mesh.data_dir, models[0])
    mesh.emb.close()
    with pytest.raises(RemoteError) as info:
        act(mesh, raw(corner_maps([0], [0])), np.ones((1, 13), bool))
    assert info.value.code == ErrorCode.not_ready and "lmdpgn serve embedding" in info.value.error.message
