"""The foreign student (examples/foreign_student/student.py) scores above random through the
evaluator, on real services (issue 19: "still scores above random by the same margin, through
the evaluator, in a test").

On a real router on loopback, in this process: the simulator ('apartment'), the oracle, the
embedding service over a small but real LMD classifier trained here (40 maps per cell, 3 epochs,
width 8: held-out top-1 about 0.6 in about 8 s on 2 cores), the transfer module's data set service
(``kd/{ws}/dataset``) and the evaluator. The data set is the transfer module's own collection
(``services/distill/rollouts.collect``: its episodes, epsilon, canonical frame and store) with
the oracle in the teacher's seat: the target of every visited state is the oracle's best action,
one-hot, as in the throwaway harness this test replaces (docs/decisions.md, "The foreign student,
first tested on a throwaway harness": 1,795 raw samples; 77.0 % against random 23.0 % on 100
episodes, seed 3, 50 steps). The student runs as its own process with ``python -I``, so that
nothing of the project is importable to it, and both planners are scored by ``eval/{ws}/score``
on the same 100 seeded test episodes. The setup lives in tests/mesh/foreign_mesh.py, which the
foreign robot's test (tests/mesh/test_foreign_robot.py) shares.
"""

from __future__ import annotations

import time

import pytest

from protocol import keys
from protocol.evaluate import ScoreReply, ScoreRequest
from services.mesh.runtime import ask
from tests.mesh import foreign_mesh
from tests.mesh.foreign_mesh import NAME, WS

EPISODES, SEED, STEP_LIMIT = 100, 3, 50
"""the test episodes of both scores: the old harness's"""
MARGIN = 0.40
"""the least lead of the foreign student over random, success rate (0..1): measured here 0.76
(92.0 % against 16.0 %, 631 raw samples, 420 merged; the whole test 26 s on 2 loaded cores), by
the old harness 0.54; 0.40 leaves room for another CPU's classifier and a shorter fit"""


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """Oracle, embedding, data set service and evaluator beside conftest's simulator, the LMD
    classifier trained and the data set collected into ``tmp_path`` (tests/mesh/foreign_mesh.py)."""
    with foreign_mesh.services(client, mesh_cfg, tmp_path) as session:
        yield session


@pytest.fixture
def foreign_student(mesh, mesh_cfg, tmp_path):
    """The foreign student as its own process (``python -I``), once its token is up; its log's path."""
    with foreign_mesh.foreign_student(mesh, mesh_cfg, tmp_path) as log:
        yield log


def score(session, prefix: str, planner: str) -> ScoreReply:
    return ask(session, keys.EVAL_SCORE, ScoreRequest(planner=planner, episodes=EPISODES, seed=SEED, step_limit=STEP_LIMIT),
               timeout=120.0, prefix=prefix, workspace=WS)


def test_the_foreign_student_scores_above_random_through_the_evaluator(mesh, foreign_student, mesh_cfg):
    t0 = time.monotonic()
    student = score(mesh, mesh_cfg.prefix, f"student:{NAME}")
    rand = score(mesh, mesh_cfg.prefix, "random")
    trained = [line for line in foreign_student.read_text().splitlines() if "trained" in line or "downloaded" in line]
    print(*trained, sep="\n")
    for r in (student, rand):
        print(f"{r.planner}: success {100 * r.success_rate:.1f} % [{100 * r.success_ci95[0]:.1f}, "
              f"{100 * r.success_ci95[1]:.1f}], SPL {r.spl:.3f} ({r.episodes} episodes, seed {r.seed})")
    print(f"scored in {time.monotonic() - t0:.1f} s")
    assert (student.episodes, rand.episodes, student.seed, rand.seed) == (EPISODES, EPISODES, SEED, SEED)
    assert student.success_rate >= rand.success_rate + MARGIN, (student, rand)
