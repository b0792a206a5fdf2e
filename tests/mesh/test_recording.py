"""MCAP recordings of scored episodes through a real router on loopback: the real simulator
('apartment') and oracle, the evaluator as its ``main`` wires it, and a student written here that
answers probabilities. Every file is read back with the ``mcap`` library and a protobuf decoder
that reads the schemas the file carries (tests/unit/record/mcap_read.py), never with the writer."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import decode, encode
from protocol.common import NDArray
from protocol.evaluate import ScoreRequest
from protocol.sim import InfoRequest, ObserveSpec, RenderReply, RenderRequest
from protocol.student import StudentActReply, StudentActRequest
from services.evaluate.episodes import OraclePlanner, StudentPlanner, evaluate, fit_robot
from services.mesh.config import open_session
from services.mesh.runtime import ask
from services.record import channels as ch
from services.record.recorder import EpisodeRecorder
from tests.mesh.conftest import scoring_services
from tests.unit.record.mcap_read import read

WS = "apartment"
ROOT = Path(__file__).resolve().parents[2]
EPISODES = 5
RECORDED = 3
STEP_LIMIT = 20

SCHEMAS = {
    ch.GRID_TOPIC: "foxglove.Grid", ch.GOAL_TOPIC: "foxglove.SceneUpdate", ch.TF_TOPIC: "foxglove.FrameTransform",
    ch.POSE_TOPIC: "foxglove.PoseInFrame", ch.PATH_TOPIC: "foxglove.PosesInFrame", ch.FPV_TOPIC: "foxglove.RawImage",
    ch.LOCAL_MAP_TOPIC: "foxglove.RawImage", ch.CHOICE_TOPIC: "foxglove.SceneUpdate", ch.DECISION_TOPIC: "lmdpgn.Choice",
    ch.EPISODE_TOPIC: "lmdpgn.Episode",
}


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """oracle and evaluator on the test's mesh (the simulator comes from conftest's ``sim``)."""
    with scoring_services(client, mesh_cfg, tmp_path / "data") as mesh:
        mesh.tmp = tmp_path
        yield mesh


class ProbStudent:
    """``student/{name}/apartment/act``: the most probable of probabilities that depend on the local
    map (its mean colour shifts them), renormalised over the safe actions, answered with them."""

    def __init__(self, cfg, name: str):
        self.session = open_session(cfg)
        self._queryable = self.session.declare_queryable(keys.STUDENT_ACT.key(cfg.prefix, name=name, workspace=WS),
                                                         zenoh.handlers.FifoChannel(64), complete=True)
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    @staticmethod
    def probs(maps: np.ndarray, safe: np.ndarray) -> np.ndarray:
        w = 1.0 + np.arange(13)[None, :] * (1.0 + maps.reshape(len(maps), -1).mean(axis=1, keepdims=True) / 255.0)
        w = np.where(safe, w, 0.0)
        total = w.sum(axis=1, keepdims=True)
        return np.divide(w, total, out=np.zeros_like(w), where=total > 0).astype(np.float32)

    def _work(self):
        for query in self._queryable:
            req = decode(query.payload.to_bytes(), StudentActRequest)
            safe = req.safe.to_numpy()
            p = self.probs(req.local_maps.array.to_numpy(), safe)
            actions = [int(np.argmax(row)) if s.any() else 0 for row, s in zip(p, safe)]
            query.reply(query.key_expr, encode(StudentActReply(actions=actions, probs=NDArray.of(p))))
            query.drop()

    def close(self):
        self._queryable.undeclare()
        self._thread.join(timeout=5.0)
        self.session.close()


@pytest.fixture
def student(mesh_cfg):
    s = ProbStudent(mesh_cfg, "probs")
    yield s
    s.close()


def info(mesh):
    return ask(mesh.session, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=10.0, prefix=mesh.prefix, workspace=WS)


def render(mesh, pose, observe: ObserveSpec, robot: str = "paper") -> RenderReply:
    poses = NDArray.of(np.array([[pose["x"], pose["y"], pose["psi"]]], dtype=np.float64))
    return ask(mesh.session, keys.SIM_RENDER, RenderRequest(poses=poses, observe=observe, robot=robot), timeout=30.0,
               prefix=mesh.prefix, workspace=WS)


def per_episode(messages: list, step_limit: int, episodes: int) -> list[list]:
    """The messages of each episode, by their log times (episode i starts at i x (limit + 2) periods)."""
    return [[m for t, m in messages if ch.episode_start_ns(i, step_limit) <= t < ch.episode_start_ns(i + 1, step_limit)]
            for i in range(episodes)]


def pose_of(message: dict) -> dict:
    """x, y, psi of a decoded PoseInFrame (protobuf 3 leaves zeros out)."""
    p, q = message["pose"].get("position", {}), message["pose"].get("orientation", {})
    psi = np.degrees(2 * np.arctan2(q.get("z", 0.0), q.get("w", 0.0))) % 360.0
    return {"x": p.get("x", 0.0), "y": p.get("y", 0.0), "psi": psi}


def image_of(message: dict) -> np.ndarray:
    return ch.raw_image_array(message["data"], message["width"], message["height"])


def check_recording(path: Path, records: list[dict], step_limit: int = STEP_LIMIT) -> dict:
    """What every recording holds: the channels and schema names, one message per step taken on
    every step topic, the episodes' outcomes and their paths; the read recording."""
    out = read(path)
    assert {t: s for t, (s, _, _) in out["topics"].items()} == SCHEMAS
    assert out["topics"][ch.DECISION_TOPIC][1:] == ("jsonschema", "json") and out["topics"][ch.TF_TOPIC][1:] == ("protobuf",) * 2
    assert len(out["messages"][ch.GRID_TOPIC]) == len(out["messages"][ch.GOAL_TOPIC]) == 1
    steps = [r["steps"] for r in records[:RECORDED]]
    assert all(s > 0 for s in steps)
    for topic in ch.STEP_TOPICS:
        assert [len(m) for m in per_episode(out["messages"][topic], step_limit, RECORDED)] == steps, topic
        assert len(out["messages"][topic]) == sum(steps), topic  # nothing of the episodes not recorded
    episodes = [m for _, m in out["messages"][ch.EPISODE_TOPIC]]
    assert [(e["id"], e["index"], e["steps"], e["success"]) for e in episodes] == \
        [(r["id"], k, r["steps"], r["success"]) for k, r in enumerate(records[:RECORDED])]
    for k, r in enumerate(records[:RECORDED]):
        last_path = per_episode(out["messages"][ch.PATH_TOPIC], step_limit, RECORDED)[k][-1]["poses"]
        xy = [(p.get("position", {}).get("x", 0.0), p.get("position", {}).get("y", 0.0)) for p in last_path]
        assert np.allclose(xy, [(x, y) for x, y, _ in r["trajectory"]])
    decisions = [m for _, m in out["messages"][ch.DECISION_TOPIC]]
    assert [d["step"] for d in decisions[:steps[0]]] == list(range(steps[0]))
    return out


def test_a_recorded_oracle_scores_exactly_as_an_unrecorded_one_and_its_file_reads_back(mesh):
    planner = OraclePlanner(mesh.session, WS, mesh.prefix)
    plain, plain_records = evaluate(mesh.session, WS, planner, EPISODES, seed=2, step_limit=STEP_LIMIT, prefix=mesh.prefix)
    path = mesh.tmp / "oracle.mcap"
    with EpisodeRecorder(path, info(mesh), episodes=RECORDED) as recorder:
        summary, records = evaluate(mesh.session, WS, planner, EPISODES, seed=2, step_limit=STEP_LIMIT, prefix=mesh.prefix,
                                    recorder=recorder)
    assert records == plain_records and summary == plain
    out = check_recording(path, records)
    assert all(d["probs"] is None for _, d in out["messages"][ch.DECISION_TOPIC])  # the oracle gives none
    assert out["metadata"]["lmdpgn"]["planner"] == "oracle" and out["metadata"]["lmdpgn"]["radius_m"] == "0.18"
    # the oracle sees no images: both were rendered by sim/{ws}/render at the step's pose, as it renders them
    k, t = 1, 2
    pose = pose_of(per_episode(out["messages"][ch.POSE_TOPIC], STEP_LIMIT, RECORDED)[k][t])
    assert (pose["x"], pose["y"]) == pytest.approx(records[k]["trajectory"][t][:2])
    seen = render(mesh, {"x": records[k]["trajectory"][t][0], "y": records[k]["trajectory"][t][1],
                         "psi": records[k]["trajectory"][t][2]}, ObserveSpec())
    assert np.array_equal(image_of(per_episode(out["messages"][ch.FPV_TOPIC], STEP_LIMIT, RECORDED)[k][t]), seen.fpv.array.to_numpy()[0])
    assert np.array_equal(image_of(per_episode(out["messages"][ch.LOCAL_MAP_TOPIC], STEP_LIMIT, RECORDED)[k][t]),
                          seen.local_map.array.to_numpy()[0])
    grid = out["messages"][ch.GRID_TOPIC][0][1]
    assert np.array_equal(ch.grid_cells(grid["data"], grid["column_count"]), info(mesh).grid.to_numpy())


def test_a_student_is_recorded_with_the_local_maps_it_saw_and_its_probabilities(mesh, student):
    planner = StudentPlanner(mesh.session, WS, "probs", mesh.prefix)
    plain = evaluate(mesh.session, WS, planner, EPISODES, seed=0, step_limit=STEP_LIMIT, prefix=mesh.prefix)
    path = mesh.tmp / "student.mcap"
    with EpisodeRecorder(path, info(mesh), episodes=RECORDED) as recorder:
        recorded = evaluate(mesh.session, WS, planner, EPISODES, seed=0, step_limit=STEP_LIMIT, prefix=mesh.prefix,
                            recorder=recorder)
    assert recorded == plain
    records = recorded[1]
    out = check_recording(path, records)
    k = 2
    t = min(3, records[k]["steps"] - 1)
    x, y, psi = records[k]["trajectory"][t]
    seen = render(mesh, {"x": x, "y": y, "psi": psi}, ObserveSpec())
    local_map = image_of(per_episode(out["messages"][ch.LOCAL_MAP_TOPIC], STEP_LIMIT, RECORDED)[k][t])
    assert np.array_equal(local_map, seen.local_map.array.to_numpy()[0])  # what the student saw is what render draws
    assert np.array_equal(image_of(per_episode(out["messages"][ch.FPV_TOPIC], STEP_LIMIT, RECORDED)[k][t]), seen.fpv.array.to_numpy()[0])
    decision = per_episode(out["messages"][ch.DECISION_TOPIC], STEP_LIMIT, RECORDED)[k][t]
    assert decision["safe"] == seen.safe.to_numpy()[0].tolist()
    want = ProbStudent.probs(local_map[None], np.array([decision["safe"]]))[0]
    assert np.allclose(decision["probs"], want, atol=1e-6) and decision["action"] == int(np.argmax(want))
    arrow = per_episode(out["messages"][ch.CHOICE_TOPIC], STEP_LIMIT, RECORDED)[k][t]["entities"][0]["arrows"][0]
    assert (arrow["pose"]["position"]["x"], arrow["pose"]["position"]["y"]) == pytest.approx((x, y))


def test_the_evaluator_records_beside_its_picture_and_the_robot_profile_with_its_radius(mesh):
    req = dict(planner="oracle", episodes=EPISODES, seed=1, step_limit=STEP_LIMIT)
    none = ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(**req), timeout=120.0, prefix=mesh.prefix, workspace=WS)
    assert none.recording is None and not list(mesh.data_dir.rglob("*.mcap"))
    paths = {}
    for robot in ("paper", "small_holonomic"):
        reply = ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(**req, robot=robot, record=RECORDED, trajectories=RECORDED),
                    timeout=120.0, prefix=mesh.prefix, workspace=WS)
        path = Path(reply.recording)
        assert path.is_file() and path.parent == Path(reply.picture).parent and path.stem == Path(reply.picture).stem
        records = [{"id": e["id"], "steps": e["steps"], "success": e["success"], "trajectory": t.to_numpy().tolist()}
                   for e, t in zip([m for _, m in read(path)["messages"][ch.EPISODE_TOPIC]], reply.trajectories)]
        out = check_recording(path, records)
        paths[robot] = out
    radius = {r.name: r.radius_m for r in info(mesh).robots}
    for robot, out in paths.items():
        assert {e["robot"] for _, e in out["messages"][ch.EPISODE_TOPIC]} == {robot}
        assert {e["radius_m"] for _, e in out["messages"][ch.EPISODE_TOPIC]} == {radius[robot]}
        assert out["metadata"]["lmdpgn"]["robot"] == robot and float(out["metadata"]["lmdpgn"]["radius_m"]) == radius[robot]
    assert radius["small_holonomic"] != radius["paper"]


def test_a_robot_with_its_own_sensor_is_recorded_with_the_maps_its_sensor_renders(mesh, student):
    """lidar_270's sensor renders 101 x 101 maps whatever the planner asks: the recording shows those."""
    planner = StudentPlanner(mesh.session, WS, "probs", mesh.prefix)
    fit_robot(planner, info(mesh), "lidar_270")
    path = mesh.tmp / "lidar.mcap"
    with EpisodeRecorder(path, info(mesh), episodes=1) as recorder:
        evaluate(mesh.session, WS, planner, 2, seed=0, step_limit=4, prefix=mesh.prefix, robot="lidar_270", recorder=recorder)
    out = read(path)
    first = out["messages"][ch.LOCAL_MAP_TOPIC][0][1]
    assert (first["width"], first["height"]) == (101, 101)
    assert out["messages"][ch.FPV_TOPIC][0][1]["width"] == 64


def _eval_cli(mesh, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "services.cli", "eval", "--planner", "oracle", "--workspace", WS, "--episodes", str(EPISODES),
           "--seed", "4", "--step-limit", str(STEP_LIMIT), "--json", "--connect", mesh.cfg.connect[0], "--prefix", mesh.prefix,
           *extra]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_eval_command_records_into_the_folder_through_the_evaluator_and_in_process_alike(mesh):
    remote = _eval_cli(mesh, "--record", str(mesh.tmp / "remote"), "--record-episodes", str(RECORDED))
    local = _eval_cli(mesh, "--record", str(mesh.tmp / "local"), "--record-episodes", str(RECORDED), "--in-process")
    assert remote["recording"] == str(mesh.tmp / "remote" / "apartment__oracle.mcap")
    assert local["recording"] == str(mesh.tmp / "local" / "apartment__oracle.mcap")
    a, b = read(remote["recording"]), read(local["recording"])

    def untagged(messages: dict) -> dict:  # episode ids carry the scoring process's id (episodes.py _tag)
        return {topic: [(t, {k: v for k, v in m.items() if k not in ("id", "episode")}) for t, m in ms]
                for topic, ms in messages.items()}

    assert untagged(a["messages"]) == untagged(b["messages"]) and a["topics"] == b["topics"]
    assert len(a["messages"][ch.EPISODE_TOPIC]) == RECORDED
