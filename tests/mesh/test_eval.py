"""Evaluation through the mesh: ``evaluate`` with the oracle and random planners, and the real
``lmdpgn eval`` command as a subprocess, against in-process simulator and oracle services on a
real router on loopback (wired as their ``main`` functions wire them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.evaluate.episodes import OraclePlanner, RandomPlanner, evaluate
from services.mesh.config import open_session
from services.mesh.runtime import Service, wait_for
from services.oracle.service import Oracle, serve_oracle
from services.sim.service import Simulator, host, serve_simulator
from services.sim.workspaces import load_workspace

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]
SUMMARY_KEYS = {"workspace", "planner", "episodes", "success_rate", "success_ci95", "spl", "mean_final_distance_m",
                "collisions_per_episode", "seed"}


@pytest.fixture
def mesh(router, mesh_cfg, client):
    """Simulator ('apartment') and oracle on the mesh; yields a client that has seen both."""
    hosted = {WS: host(load_workspace(WS), cache_dir=None)}
    simulator = Simulator(hosted)
    oracle_session = open_session(mesh_cfg)
    oracle = Oracle(oracle_session, mesh_cfg.prefix, cache_dir=None)
    with Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix) as sim_svc, \
            Service(oracle_session, "oracle", prefix=mesh_cfg.prefix) as oracle_svc:
        serve_simulator(sim_svc, simulator)
        serve_oracle(oracle_svc, oracle)
        wait_for(client, ["sim", "oracle"], timeout=10.0, prefix=mesh_cfg.prefix)
        yield client


def test_oracle_planner_succeeds_on_apartment_and_reports_every_summary_key(mesh, mesh_cfg):
    planner = OraclePlanner(mesh, WS, mesh_cfg.prefix)
    summary, records = evaluate(mesh, WS, planner, episodes=20, seed=0, prefix=mesh_cfg.prefix)
    assert SUMMARY_KEYS <= set(summary)
    assert (summary["workspace"], summary["planner"], summary["episodes"], summary["seed"]) == (WS, "oracle", 20, 0)
    assert summary["success_rate"] >= 0.95, summary
    lo, hi = summary["success_ci95"]
    assert 0.0 <= lo <= summary["success_rate"] <= hi <= 1.0
    assert 0.0 < summary["spl"] <= 1.0
    json.dumps(summary)  # what `lmdpgn eval --json` prints
    assert len(records) == 20


def test_random_planner_succeeds_less_often_than_the_oracle_on_the_same_starts(mesh, mesh_cfg):
    oracle, o_records = evaluate(mesh, WS, OraclePlanner(mesh, WS, mesh_cfg.prefix), episodes=20, seed=0, prefix=mesh_cfg.prefix)
    random, r_records = evaluate(mesh, WS, RandomPlanner(seed=0), episodes=20, seed=0, prefix=mesh_cfg.prefix)
    assert [r["trajectory"][0] for r in r_records] == [r["trajectory"][0] for r in o_records]
    assert [r["shortest_path_m"] for r in r_records] == [r["shortest_path_m"] for r in o_records]
    assert random["success_rate"] < oracle["success_rate"], (random, oracle)


def test_the_eval_command_prints_one_json_line(mesh, mesh_cfg):
    cmd = [sys.executable, "-m", "services.cli", "eval", "--planner", "random", "--workspace", WS, "--episodes", "5",
           "--seed", "1", "--json", "--connect", mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, done.stdout
    summary = json.loads(lines[0])
    assert SUMMARY_KEYS <= set(summary)
    assert (summary["workspace"], summary["planner"], summary["episodes"], summary["seed"]) == (WS, "random", 5, 1)
