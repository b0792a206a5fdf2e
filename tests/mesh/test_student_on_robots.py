"""One student artefact drives other robots without being retrained (issue "step 12", item 3).

The mesh is the foreign student's (tests/mesh/foreign_mesh.py: simulator 'apartment', oracle,
embedding over a small LMD classifier trained here, the data set service and the evaluator). The
project's own student (services/student, ``lmdpgn train student``'s job) is trained once on that
data set (a few epochs) and served; the evaluator then scores it on the same seeded starts with
the paper's robot and with two others whose body, motion and camera differ. Measured here (60
episodes, seed 5, two loaded cores): paper 90.0 %, small_holonomic 91.7 %, wide_diff_drive
96.7 %, random 10-17 %; every artefact file under models/ has the same bytes after.
"""

from __future__ import annotations

import hashlib

import pytest

from protocol import keys
from protocol.evaluate import ScoreRequest
from services.mesh.config import open_session
from services.mesh.runtime import Service, ask, wait_for
from services.student import jobs, train
from services.student.service import Student, serve_student
from tests.mesh import foreign_mesh
from tests.mesh.foreign_mesh import WS

EPISODES, SEED = 60, 5
ROBOTS = ("paper", "small_holonomic", "wide_diff_drive")
MARGIN = 0.35
"""the least lead over random on every robot, success rate (0..1): measured 0.73-0.82"""


def _hashes(folder) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.blake2b(p.read_bytes(), digest_size=16).hexdigest()
            for p in sorted((folder / "models").rglob("*")) if p.is_file()}


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    with foreign_mesh.services(client, mesh_cfg, tmp_path) as session:
        config = train.Config(workspace=WS, name="mlp", seed=0, epochs=8, patience=0, data_dir=str(tmp_path))
        jobs.train_student(session, config, prefix=mesh_cfg.prefix)
        with Service(open_session(mesh_cfg), "student", "mlp", prefix=mesh_cfg.prefix) as svc:
            serve_student(svc, Student(svc.session, "mlp", tmp_path, mesh_cfg.prefix))
            wait_for(session, ["student"], timeout=30.0, prefix=mesh_cfg.prefix)
            yield session


def test_one_student_artefact_drives_robots_of_other_bodies_and_cameras_unchanged(mesh, mesh_cfg, tmp_path):
    before = _hashes(tmp_path)
    assert any(k.endswith("student-mlp.pt") for k in before)

    def success(planner: str, robot: str) -> float:
        req = ScoreRequest(planner=planner, episodes=EPISODES, seed=SEED, robot=robot)
        reply = ask(mesh, keys.EVAL_SCORE, req, timeout=300.0, prefix=mesh_cfg.prefix, workspace=WS)
        assert reply.robot == robot
        return reply.success_rate

    scores = {robot: (success("student:mlp", robot), success("random", robot)) for robot in ROBOTS}
    for robot, (student, random) in scores.items():
        assert student - random >= MARGIN, (robot, scores)
    assert _hashes(tmp_path) == before
