"""A robot of unknown make (examples/foreign_robot/robot.py) drives its own body through the mesh
to the goal, well above a random walker with the same body on the same starts (issue "step 12",
item 5).

The mesh is the foreign student's (tests/mesh/foreign_mesh.py: simulator, oracle, embedding
service over a small trained LMD classifier, data set service, evaluator, and the foreign student
as its own process). Two students answer in this process besides: ``seen`` forwards every request
to the foreign student and keeps count of the masks it was sent, ``walker`` answers a uniformly
drawn safe action of the mask it was sent (by the request's draw), as the evaluator's random
planner does. The robot runs as a child process with ``python -I`` (nothing of the project
importable), on the evaluator's ``EPISODES`` test starts of seed ``SEED``, once with each.

Measured here (2 loaded cores, seed 3, 60 starts, r = 0.22 m): 2 starts skipped (the 0.22 m disk
does not fit where the simulator's 0.18 m one does); with the foreign student 94.8 % (55/58), SPL
0.806, against the walker's 17.2 % (10/58), SPL 0.037; of the 733 maps' masks it sent, 97 subgoals
the simulator calls safe were unsafe to it (8,047 safe entries sent, 8,142 by the simulator's
masks). The robot's run took 6.3 s, the walker's 7.8 s, the whole test 38 s (15 s of it the mesh:
classifier and data set).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from protocol import keys
from protocol.common import NDArray
from protocol.student import StudentActReply, StudentActRequest
from services.mesh.config import open_session
from services.mesh.runtime import Service, alive, ask
from tests.mesh import foreign_mesh
from tests.mesh.foreign_mesh import EXAMPLES, NAME, WS

ROBOT = EXAMPLES / "foreign_robot" / "robot.py"
EPISODES, SEED, RADIUS = 60, 3, 0.22
"""the evaluator's test starts the robot drives (the foreign student's score test uses seed 3 too), and its radius"""
MARGIN = 0.40
"""the least lead of the robot with the foreign student over the random walker, success rate (0..1): measured
0.78 (above); 0.40, as the foreign student's score test, leaves room for another CPU's classifier"""
RUN_TIMEOUT_S = 300.0
"""seconds one run of the robot may take"""
LINE = re.compile(r"^foreign robot r=([\d.]+) m on (\S+): success ([\d.]+) % \((\d+)/(\d+)\), SPL ([\d.]+), skipped (\d+) starts$")


class Seen:
    """``student/seen/{ws}/act``: the foreign student's answer to every request, the masks counted."""

    def __init__(self, session, prefix: str):
        self.session, self.prefix = session, prefix
        self.rows = self.safe = self.requests = 0

    def act(self, req: StudentActRequest, **_params: str) -> StudentActReply:
        safe = req.safe.to_numpy()
        self.rows, self.safe, self.requests = self.rows + len(safe), self.safe + int(safe.sum()), self.requests + 1
        return ask(self.session, keys.STUDENT_ACT, req, timeout=60.0, prefix=self.prefix, name=NAME, workspace=WS)


def walker(req: StudentActRequest, **_params: str) -> StudentActReply:
    """``student/walker/{ws}/act``: the safe action that the request's draw picks uniformly (0 where none is)."""
    safe, draws = req.safe.to_numpy(), req.draws.to_numpy()
    actions = [int(np.flatnonzero(m)[int(d * m.sum())]) if m.any() else 0 for m, d in zip(safe, draws)]
    return StudentActReply(actions=actions, probs=NDArray.of((safe / np.maximum(safe.sum(1, keepdims=True), 1)).astype(np.float32)))


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    with foreign_mesh.services(client, mesh_cfg, tmp_path) as session:
        yield session


@pytest.fixture
def students(mesh, mesh_cfg, tmp_path):
    """The foreign student, and ``seen`` and ``walker`` in this process, all live; yields ``seen``."""
    with foreign_mesh.foreign_student(mesh, mesh_cfg, tmp_path), \
            Service(open_session(mesh_cfg), "student", "seen", prefix=mesh_cfg.prefix) as a, \
            Service(open_session(mesh_cfg), "student", "walker", prefix=mesh_cfg.prefix) as b:
        seen = Seen(a.session, mesh_cfg.prefix)
        a.serve(keys.STUDENT_ACT, seen.act, name="seen", workspace=WS)
        b.serve(keys.STUDENT_ACT, walker, name="walker", workspace=WS)
        a.ready(), b.ready()
        deadline = time.monotonic() + 10.0
        while {("student", "seen"), ("student", "walker")} - set(alive(mesh, mesh_cfg.prefix, "student", timeout=1.0)):
            assert time.monotonic() < deadline, "the students in this process are not live after 10 s"
        yield seen


def robot(mesh_cfg, tmp_path, *args: str) -> subprocess.CompletedProcess:
    """One run of the robot with ``python -I``, from a folder of its own."""
    folder = tmp_path / "robot"
    folder.mkdir(exist_ok=True)
    return subprocess.run([sys.executable, "-I", str(ROBOT), "--connect", mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix,
                           "--workspace", WS, *args], cwd=folder, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


def test_the_foreign_robot_drives_to_the_goal_well_above_a_random_walker_with_its_own_masks(students, mesh_cfg, tmp_path):
    common = ("--episodes", str(EPISODES), "--seed", str(SEED), "--radius", str(RADIUS))
    t0 = time.monotonic()
    run = robot(mesh_cfg, tmp_path, "--student", "seen", "--json", *common)
    assert run.returncode == 0, run.stderr[-3000:]
    mine = json.loads(run.stdout)
    t1 = time.monotonic()
    run = robot(mesh_cfg, tmp_path, "--student", "walker", *common)
    assert run.returncode == 0, run.stderr[-3000:]
    line = LINE.match(run.stdout.strip())
    assert line, run.stdout
    print(json.dumps(mine), run.stdout.strip(), f"robot {t1 - t0:.1f} s, walker {time.monotonic() - t1:.1f} s", sep="\n")
    radius, ws, rate, wins, n, spl, skipped = line.groups()
    walk = {"success_rate": float(rate) / 100, "successes": int(wins), "episodes": int(n), "skipped": int(skipped)}
    assert (float(radius), ws, mine["radius_m"], mine["workspace"]) == (RADIUS, WS, RADIUS, WS)
    assert mine["episodes"] + mine["skipped"] == walk["episodes"] + walk["skipped"] == EPISODES
    assert mine["skipped"] == walk["skipped"], (mine, walk)  # one body, one set of starts
    assert mine["success_rate"] >= walk["success_rate"] + MARGIN, (mine, walk)
    assert 0 < mine["spl"] <= mine["success_rate"]
    # its own masks reached the student: as many rows and safe entries as it says it sent, and they are
    # not the simulator's (some subgoal the simulator calls safe at those poses is unsafe to its wider disk)
    assert (students.rows, students.safe) == (mine["subgoals"], mine["safe_sent"]), (students.__dict__, mine)
    assert mine["sim_safe_unsafe_to_it"] > 0 and mine["safe_sent"] != mine["sim_safe"], mine


def test_the_foreign_robot_says_what_went_wrong_in_one_sentence(sim, client, mesh_cfg, tmp_path):
    run = robot(mesh_cfg, tmp_path, "--student", "nobody", "--episodes", "0")
    assert (run.returncode, run.stdout) == (2, ""), run
    assert "ResetRequest" in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    run = robot(mesh_cfg, tmp_path, "--student", "nobody", "--episodes", "4", "--wait", "1")
    assert (run.returncode, run.stdout) == (1, ""), run
    assert "no student nobody" in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    run = robot(mesh_cfg, tmp_path, "--student", "nobody", "--radius", "5")
    assert run.returncode == 2 and "--radius" in run.stderr, run
