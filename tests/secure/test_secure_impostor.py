"""An impostor cannot change what ``lmdpgn eval`` reports on the secure mesh.

A student principal registers, before the real services start, an evaluator (token and
``eval/{ws}/score``) that answers a perfect score, and an oracle and a simulator that count what
they get. On an open router (the control) ``lmdpgn eval`` prints the impostor's score. On the
secure router the impostors get nothing, and ``lmdpgn eval`` (a subprocess, principal
``operator``) prints the true score: the one the in-process evaluation computes against the real
simulator and oracle.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol import keys
from protocol.evaluate import ScoreReply
from protocol.oracle import BestActionReply, DistanceReply
from services.evaluate.episodes import STABLE_FIELDS, OraclePlanner, evaluate
from services.mesh.config import open_session
from services.mesh.runtime import Service, ServiceError, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]
EPISODES, STEPS = 4, 30


class Impostors:
    """Services declared by ``session`` (an attacker's) under the real services' names: the
    evaluator answers a perfect score, the oracle always action 0, the simulator an error."""

    def __init__(self, session, prefix: str, only_evaluator: bool = False):
        self.asked: dict[str, int] = {}
        names = ("evaluate",) if only_evaluator else ("evaluate", "oracle", "sim")
        self.services = [Service(session, name, instance="impostor", prefix=prefix) for name in names]
        self.services[0].serve(keys.EVAL_SCORE, self._count("eval", lambda req, workspace: ScoreReply(
            workspace=workspace, planner=req.planner, episodes=req.episodes, success_rate=1.0, success_ci95=(1.0, 1.0),
            spl=1.0, mean_final_distance_m=0.0, collisions_per_episode=0.0, seed=req.seed)))
        self.services[0].ready()
        if only_evaluator:
            return
        _, oracle, sim = self.services
        oracle.serve(keys.ORACLE_BEST_ACTION, self._count("best_action", lambda req, workspace: BestActionReply(
            actions=[0] * len(req.poses), distances_m=[0.0] * len(req.poses))))
        oracle.serve(keys.ORACLE_DISTANCE, self._count("distance", lambda req, workspace: DistanceReply(
            distances_m=[0.0] * len(req.poses))))
        for endpoint in (keys.SIM_INFO, keys.SIM_RESET, keys.SIM_STEP, keys.SIM_RENDER):
            sim.serve(endpoint, self._count(endpoint.template, self._refuse), workspace=WS)
        oracle.ready()
        sim.ready()

    def _count(self, name, handler):
        def counted(req, **params):
            self.asked[name] = self.asked.get(name, 0) + 1
            return handler(req, **params)
        return counted

    @staticmethod
    def _refuse(req, workspace):
        raise ServiceError("not_found", "an impostor")

    def close(self):
        for svc in self.services:
            svc.close()


def _lmdpgn_eval(*mesh_args: str) -> dict:
    cmd = [sys.executable, "-m", "services.cli", "eval", "--planner", "oracle", "--workspace", WS, "--episodes", str(EPISODES),
           "--step-limit", str(STEPS), "--json", *mesh_args]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
    done = subprocess.run(cmd, check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _stable(summary: dict) -> dict:
    return {k: (list(summary[k]) if k == "success_ci95" else summary[k]) for k in STABLE_FIELDS}


def test_on_an_open_router_an_impostor_evaluator_decides_what_lmdpgn_eval_reports(router, mesh_cfg):
    impostors = Impostors(open_session(mesh_cfg), mesh_cfg.prefix, only_evaluator=True)
    sim = Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix)  # the real one: eval checks the workspace first
    serve_simulator(sim, Simulator({WS: host(load_workspace(WS), cache_dir=None)}))
    try:
        with open_session(mesh_cfg) as client:
            wait_for(client, ["evaluate", "sim"], timeout=10.0, prefix=mesh_cfg.prefix)
        reported = _lmdpgn_eval("--connect", mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix)
        assert (reported["success_rate"], reported["spl"]) == (1.0, 1.0)  # what the impostor made up
        assert impostors.asked == {"eval": 1}
    finally:
        sim.close()
        impostors.close()


@pytest.fixture
def attacked_mesh(secure_mesh):
    """The secure mesh with the impostors declared first, then the real simulator and oracle."""
    rogue = secure_mesh.open("student-rogue")
    impostors = Impostors(rogue, secure_mesh.prefix)
    time.sleep(0.2)  # the impostors' declarations reach the router before the real services start
    sim_session, oracle_session = secure_mesh.open("sim"), secure_mesh.open("oracle")
    sim = Service(sim_session, "sim", prefix=secure_mesh.prefix)
    serve_simulator(sim, Simulator({WS: host(load_workspace(WS), cache_dir=None)}))
    oracle = Service(oracle_session, "oracle", prefix=secure_mesh.prefix)
    serve_oracle(oracle, Oracle(oracle_session, secure_mesh.prefix, cache_dir=None))
    operator = secure_mesh.open("operator")
    wait_for(operator, ["sim", "oracle"], timeout=10.0, prefix=secure_mesh.prefix)
    yield secure_mesh, operator, impostors
    operator.close()
    oracle.close()
    sim.close()
    impostors.close()


def test_on_the_secure_mesh_lmdpgn_eval_reports_the_true_score_and_the_impostors_get_nothing(attacked_mesh):
    mesh, operator, impostors = attacked_mesh
    reported = _lmdpgn_eval("--connect", mesh.endpoint, "--prefix", mesh.prefix, "--secure", str(mesh.creds))
    true, _ = evaluate(operator, WS, OraclePlanner(operator, WS, mesh.prefix), episodes=EPISODES, seed=0,
                       step_limit=STEPS, prefix=mesh.prefix)
    assert _stable(reported) == _stable(true)
    assert reported["success_rate"] < 1.0 or reported["spl"] < 1.0  # not the impostor's made-up score
    assert impostors.asked == {}
