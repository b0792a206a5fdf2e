"""The conversions of services/record/channels.py, each encoded by foxglove-sdk and decoded back by
the protobuf wire format from the schema foxglove-sdk ships with the message (mcap_read.py), and
the recorder fed by hand (without a mesh), read back with the ``mcap`` library."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from foxglove.messages import CompressedImage, FrameTransform, Grid, PoseInFrame, PosesInFrame, RawImage, SceneUpdate

from protocol.common import NDArray, Pose
from protocol.sim import RobotInfo
from services.record import channels as ch
from services.record.recorder import EpisodeRecorder, recording_name, robot_radius
from tests.unit.record.mcap_read import decode, descriptors, read


def back(message) -> dict:
    """``message`` encoded by foxglove-sdk, decoded here from its own schema."""
    schema = type(message).get_schema()
    return decode(message.encode(), schema.name, descriptors(schema.data))


def info(grid: np.ndarray | None = None) -> SimpleNamespace:
    """The fields of an InfoReply the recorder reads."""
    if grid is None:
        grid = np.zeros((4, 6), dtype=np.uint8)
        grid[0, :] = 1
        grid[3, 5] = 2
    robot = RobotInfo(name="wide_diff_drive", radius_m=0.3, motion="diff_drive", tick_m=0.0, rate_hz=10.0, max_v_mps=0.5,
                      max_omega_radps=1.5, camera_height_m=1.0, camera_hfov_deg=90.0, local_map_fov_deg=360.0,
                      local_map_range_m=2.5, local_map_resolution_m=None, local_map_size=None, slam_noise=False)
    return SimpleNamespace(workspace="toy", grid=NDArray.of(grid), origin=(-1.0, 2.0), resolution_m=0.1, goal=(0.2, 2.2),
                           goal_radius_m=0.25, robot_radius_m=0.18, robots=[robot])


def test_a_pose_is_a_transform_from_world_to_base_link_rotated_by_the_heading_about_z():
    tf, pose = ch.pose_messages(Pose(x=1.5, y=-2.0, psi=90.0), ns=3_000_000_007)
    t = back(tf)
    assert (t["parent_frame_id"], t["child_frame_id"]) == ("world", "base_link")
    assert t["timestamp"] == {"seconds": 3, "nanos": 7}
    assert t["translation"] == {"x": 1.5, "y": -2.0}  # z = 0 is not written (protobuf 3)
    assert t["rotation"]["z"] == pytest.approx(math.sqrt(0.5)) and t["rotation"]["w"] == pytest.approx(math.sqrt(0.5))
    p = back(pose)
    assert p["frame_id"] == "world" and p["pose"]["position"] == t["translation"] and p["pose"]["orientation"] == t["rotation"]
    assert isinstance(tf, FrameTransform) and isinstance(pose, PoseInFrame)


def test_a_path_holds_every_pose_start_first():
    path = ch.path_message([(0.0, 0.0, 0.0), Pose(x=0.5, y=0.0, psi=180.0), {"x": 0.5, "y": 0.5, "psi": 0.0}], ns=0)
    poses = back(path)["poses"]
    assert isinstance(path, PosesInFrame) and len(poses) == 3
    assert [p.get("position", {}).get("x", 0.0) for p in poses] == [0.0, 0.5, 0.5]
    assert poses[1]["orientation"]["z"] == pytest.approx(1.0)


def test_the_grid_sits_at_the_origin_with_the_resolution_and_packs_the_occupancy_and_its_colours():
    i = info()
    g = back(ch.grid_message(i))
    assert isinstance(ch.grid_message(i), Grid)
    assert g["frame_id"] == "world" and g["column_count"] == 6
    assert g["pose"]["position"] == {"x": -1.0, "y": 2.0}
    assert g["cell_size"] == {"x": pytest.approx(0.1), "y": pytest.approx(0.1)}
    assert (g["cell_stride"], g["row_stride"]) == (5, 30)
    assert [f["name"] for f in g["fields"]] == ["occupancy", "red", "green", "blue", "alpha"]
    cells = ch.grid_cells(g["data"], g["column_count"])
    assert np.array_equal(cells, i.grid.to_numpy())  # row 0 first: the lowest y, as the workspace's grid
    rgba = np.frombuffer(g["data"], dtype=np.uint8).reshape(4, 6, 5)[..., 1:]
    assert tuple(rgba[1, 1]) == ch.FREE_RGBA and tuple(rgba[0, 0]) == ch.OCCUPIED_RGBA and tuple(rgba[3, 5]) == ch.UNKNOWN_RGBA


def test_the_goal_is_a_disk_of_the_success_radius_at_the_goal():
    entity = back(ch.goal_message(info()))["entities"][0]
    disk = entity["cylinders"][0]
    assert entity["id"] == "goal" and entity["frame_id"] == "world"
    assert (disk["pose"]["position"]["x"], disk["pose"]["position"]["y"]) == pytest.approx((0.2, 2.2))
    assert (disk["size"]["x"], disk["size"]["y"]) == pytest.approx((0.5, 0.5))


def test_an_image_is_raw_rgb8_or_a_lossless_png_of_the_same_pixels():
    rgb = np.random.default_rng(0).integers(0, 256, (7, 5, 3), dtype=np.uint8)
    raw = ch.image_message(rgb, ns=10)
    r = back(raw)
    assert isinstance(raw, RawImage) and (r["width"], r["height"], r["encoding"], r["step"]) == (5, 7, "rgb8", 15)
    assert np.array_equal(ch.raw_image_array(r["data"], r["width"], r["height"]), rgb)
    png = ch.image_message(rgb, compress=True)
    p = back(png)
    assert isinstance(png, CompressedImage) and p["format"] == "png"
    assert np.array_equal(cv2.imdecode(np.frombuffer(p["data"], np.uint8), cv2.IMREAD_COLOR)[..., ::-1], rgb)
    batch = NDArray.of(rgb[None])  # a protocol Image of one raw image
    from protocol.common import Image

    assert back(ch.image_message(Image(format="raw", array=batch)))["data"] == rgb.tobytes()
    with pytest.raises(ValueError, match="H, W, 3"):
        ch.image_message(np.zeros((4, 4), np.uint8))


def test_the_choice_is_an_arrow_from_the_robot_to_its_subgoal_and_theta_o_points_where_the_step_went():
    # action 4 turns 90 degrees: at psi 90 the subgoal is 0.5 m towards -x
    update = ch.choice_message(Pose(x=1.0, y=1.0, psi=90.0), 4, ns=0, radius_m=0.3)
    assert isinstance(update, SceneUpdate)
    entities = {e["id"]: e for e in back(update)["entities"]}
    arrow = entities["choice"]["arrows"][0]
    assert (arrow["pose"]["position"]["x"], arrow["pose"]["position"]["y"]) == pytest.approx((1.0, 1.0))
    yaw = 2 * math.degrees(math.atan2(arrow["pose"]["orientation"]["z"], arrow["pose"]["orientation"]["w"]))
    assert yaw == pytest.approx(180.0)
    assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(0.5)
    assert entities["body"]["cylinders"][0]["size"]["x"] == pytest.approx(0.6)
    assert "arrows" not in back(ch.choice_message(Pose(x=0, y=0, psi=0), 0))["entities"][0]
    theta_o = back(ch.choice_message(Pose(x=0, y=0, psi=0), 0, next_pose=Pose(x=0.0, y=0.5, psi=90)))["entities"][0]["arrows"][0]
    assert theta_o["shaft_length"] + theta_o["head_length"] == pytest.approx(0.5)


def _check(schema: dict, value: dict) -> None:
    """The parts of JSON Schema these two schemas use: required keys, types, array lengths."""
    kinds = {"string": str, "integer": int, "number": (int, float), "boolean": bool, "array": list, "null": type(None)}
    assert set(schema["required"]) <= set(value) and set(value) <= set(schema["properties"])
    for key, v in value.items():
        prop = schema["properties"][key]
        types = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
        assert any(isinstance(v, kinds[t]) and not (t in ("integer", "number") and isinstance(v, bool)) for t in types), (key, v)
        if isinstance(v, list):
            assert prop.get("minItems", 0) <= len(v) <= prop.get("maxItems", len(v))


def test_the_json_channels_messages_follow_their_schemas_and_carry_no_nan():
    safe = [True] * 13
    turn = ch.choice_record("e-0-1", 3, 2, safe, probs=np.full(13, 1 / 13))
    assert (turn["subgoal_forward_m"], turn["subgoal_left_m"]) == pytest.approx((0.5 * math.cos(math.pi / 6), 0.25))
    theta_o = ch.choice_record("e-0-1", 4, 0, safe, probs=None, subgoal=(float("nan"), float("nan")))
    assert theta_o["subgoal_forward_m"] is None and theta_o["probs"] is None
    record = {"id": "e-0-1", "success": True, "shortest_path_m": 2.0, "path_length_m": 2.5, "final_distance_m": 0.1,
              "collisions": 0, "steps": 6}
    episode = ch.episode_record(record, 1, 7, "toy", "oracle", "wide_diff_drive", 0.3, spl=0.8)
    unreachable = ch.episode_record({**record, "shortest_path_m": float("inf")}, 1, 7, "toy", "oracle", "paper", 0.18, spl=0.0)
    for schema, value in ((ch.CHOICE_SCHEMA, turn), (ch.CHOICE_SCHEMA, theta_o), (ch.EPISODE_SCHEMA, episode),
                          (ch.EPISODE_SCHEMA, unreachable)):
        _check(schema, value)
        json.dumps(value, allow_nan=False)
    assert episode["radius_m"] == 0.3 and episode["robot"] == "wide_diff_drive" and unreachable["shortest_path_m"] is None
    with pytest.raises(ValueError, match="13"):
        ch.choice_record("e", 0, 1, [True] * 12)


def test_log_times_step_by_the_fixed_period_and_episodes_never_overlap():
    limit = 50
    assert ch.log_time_ns(0, 1, limit) - ch.log_time_ns(0, 0, limit) == int(ch.STEP_PERIOD_S * 1e9)
    for i in range(5):
        # the episode message, one period after a last step at the step limit, comes before the next episode
        assert ch.log_time_ns(i, limit, limit) < ch.episode_start_ns(i + 1, limit)
    assert ch.timestamp(ch.log_time_ns(2, 3, limit)).sec == (2 * (limit + 2) + 3) * ch.STEP_PERIOD_S


def test_the_live_topics_and_frames_name_the_workspace_and_the_episode():
    assert ch.pose_topic("apartment", "eval.oracle.1-0-3") == "/live/apartment/eval.oracle.1-0-3/pose"
    assert ch.pose_topic("a", "x/y") != ch.pose_topic("a", "x") and "/" not in ch.pose_topic("a", "x/y").split("/")[3]
    assert ch.path_topic("a", "e") != ch.pose_topic("a", "e")
    assert ch.base_frame() == "base_link" and ch.base_frame("e-1") == "base_link/e-1" and ch.world_frame("ws") == "world/ws"


def test_a_recording_is_named_by_workspace_planner_and_robot_and_knows_each_robots_radius():
    assert recording_name("apartment", "student:mlp") == "apartment__student_mlp.mcap"
    assert recording_name("apartment", "oracle", "wide_diff_drive") == "apartment__oracle__wide_diff_drive.mcap"
    assert robot_radius(info(), "wide_diff_drive") == 0.3
    assert robot_radius(SimpleNamespace(robots=[], robot_radius_m=0.18, workspace="w")) == 0.18
    with pytest.raises(ValueError, match="ships"):
        robot_radius(info(), "nope")


def test_the_recorder_fed_by_hand_writes_one_message_per_step_on_every_step_topic(tmp_path):
    rng = np.random.default_rng(1)
    steps = {0: 3, 1: 2}
    images = {}
    with EpisodeRecorder(tmp_path / "r.mcap", info(), episodes=2) as rec:
        assert rec.wants(1) and not rec.wants(2)
        rec.begin("student:x", 7, step_limit=4, robot="wide_diff_drive")
        for k, n in steps.items():
            for t in range(n):
                state = SimpleNamespace(episode=f"e-{k}", step=t, pose=Pose(x=0.1 * t, y=0.0, psi=0.0), safe=[True] * 13)
                fpv, lm = rng.integers(0, 256, (64, 64, 3), np.uint8), rng.integers(0, 256, (51, 51, 3), np.uint8)
                images[(k, t)] = (fpv, lm)
                rec.step(k, state, 1, Pose(x=0.1 * t + 0.5, y=0.0, psi=0.0), fpv, lm, probs=np.eye(13)[1])
            rec.end(k, {"id": f"e-{k}", "success": k == 0, "shortest_path_m": 1.0, "path_length_m": 1.5, "final_distance_m": 0.2,
                        "collisions": 0, "steps": n})
    out = read(tmp_path / "r.mcap")
    assert out["metadata"]["lmdpgn"]["radius_m"] == "0.3" and out["metadata"]["lmdpgn"]["step_period_s"] == "1"
    for topic in ch.STEP_TOPICS:
        assert len(out["messages"][topic]) == sum(steps.values()), topic
    assert len(out["messages"][ch.GRID_TOPIC]) == len(out["messages"][ch.GOAL_TOPIC]) == 1
    assert out["topics"][ch.FPV_TOPIC][0] == "foxglove.RawImage" and out["topics"][ch.DECISION_TOPIC][:2] == ("lmdpgn.Choice", "jsonschema")
    t_ns, fpv = out["messages"][ch.FPV_TOPIC][4]  # episode 1, step 1
    assert t_ns == ch.log_time_ns(1, 1, 4)
    assert np.array_equal(ch.raw_image_array(fpv["data"], fpv["width"], fpv["height"]), images[(1, 1)][0])
    episodes = [m for _, m in out["messages"][ch.EPISODE_TOPIC]]
    assert [(e["id"], e["steps"], e["radius_m"], e["spl"]) for e in episodes] == [("e-0", 3, 0.3, pytest.approx(1 / 1.5)),
                                                                                 ("e-1", 2, 0.3, 0.0)]
    assert [len(m["poses"]) for _, m in out["messages"][ch.PATH_TOPIC]] == [2, 3, 4, 2, 3]
    assert out["messages"][ch.DECISION_TOPIC][0][1]["probs"] == np.eye(13)[1].tolist()


def test_a_recording_that_cannot_be_written_is_logged_and_records_nothing(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    rec = EpisodeRecorder(blocker / "r.mcap", info(), episodes=3)
    rec.begin("random", 0, 50)
    assert rec.failed and not rec.wants(0) and not rec.written
    rec.close()


def test_images_the_planner_did_not_see_are_rendered_at_the_flush_at_each_steps_pose(tmp_path):
    asked = []

    def render(poses, observe):  # an image whose pixels say the pose's x, in one call for every waiting step
        asked.append((len(poses), observe.fpv, observe.local_map))
        return np.stack([np.full((64, 64, 3), int(10 * x), np.uint8) for x, _, _ in poses]), None

    own = np.full((51, 51, 3), 7, np.uint8)
    with EpisodeRecorder(tmp_path / "r.mcap", info(), episodes=1) as rec:
        rec.begin("student:x", 0, step_limit=10)
        for t in range(4):
            state = SimpleNamespace(episode="e-0", step=t, pose=Pose(x=float(t), y=0.0, psi=0.0), safe=[True] * 13)
            rec.step(0, state, 1, Pose(x=t + 1.0, y=0.0, psi=0.0), None, own)
        assert not rec.steps  # waiting for their first-person images
        rec.flush(render)
        assert asked == [(4, True, False)] and rec.steps == {0: 4}
        state = SimpleNamespace(episode="e-0", step=4, pose=Pose(x=4.0, y=0.0, psi=0.0), safe=[True] * 13)
        rec.step(0, state, 1, Pose(x=5.0, y=0.0, psi=0.0), None, own)
    out = read(tmp_path / "r.mcap")  # the last step, never flushed, is written at close without its image
    assert [image_values(m) for _, m in out["messages"][ch.FPV_TOPIC]] == [0, 10, 20, 30]
    assert len(out["messages"][ch.LOCAL_MAP_TOPIC]) == len(out["messages"][ch.TF_TOPIC]) == 5


def image_values(m: dict) -> int:
    return int(ch.raw_image_array(m["data"], m["width"], m["height"])[0, 0, 0])


def test_the_layout_in_docs_is_current_and_shows_the_recordings_topics():
    from services.record import layout

    assert layout.LAYOUT_PATH.read_text() == layout.layout_text(), "run python -m services.record.layout"
    text = layout.LAYOUT_PATH.read_text()
    for topic in (ch.GRID_TOPIC, ch.PATH_TOPIC, ch.POSE_TOPIC, ch.CHOICE_TOPIC, ch.FPV_TOPIC, ch.LOCAL_MAP_TOPIC, ch.EPISODE_TOPIC):
        assert f'"{topic}' in text, topic
    assert all(f'"{ch.DECISION_TOPIC}.probs[{k}]"' in text for k in range(13))
    panels = [p for p in json.loads(text)["content"]["items"][0]["content"]["items"]]
    assert panels[0]["content"]["panelType"] == "ThreeDee"
