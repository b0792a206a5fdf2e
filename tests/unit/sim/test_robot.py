"""Robot profiles (services/sim/robot.py): every shipped profile loads, the paper's is today's
robot exactly, a profile may be a file anywhere, and whatever is wrong in a file is one sentence
naming the file and the field (``RobotError``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from services.core.body import PAPER, Body
from services.sim import render
from services.sim.localmap import LocalMapSensor
from services.sim.noise import LocalMapNoise
from services.sim.robot import DEFAULT_ROBOT, ROBOT_DIR, Camera, RobotError, load_robot, load_robot_file, robot_names

ROOT = Path(__file__).resolve().parents[3]
SHIPPED = ("paper", "wide_diff_drive", "small_holonomic", "lidar_270", "slam_noisy", "low_camera", "fov_270", "map_101px",
           "lidar_270_rolling")

PAPER_YAML = """\
description: a test robot
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: false
"""


def write(folder: Path, text: str, name: str = "mine") -> Path:
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


def refusal(path) -> str:
    with pytest.raises(RobotError) as info:
        load_robot(str(path))
    message = str(info.value)
    assert "\n" not in message and "Traceback" not in message
    return message


# ---- the shipped profiles ----

def test_every_shipped_profile_loads_the_default_first():
    assert sorted(robot_names()) == sorted(SHIPPED) and robot_names()[0] == DEFAULT_ROBOT
    for name in robot_names():
        robot = load_robot(name)
        assert robot.name == name and robot.description and "\n" not in robot.description
        assert "\n" not in robot.summary()


def test_the_paper_profile_is_todays_robot():
    robot = load_robot("paper")
    assert robot.body == PAPER and robot.body.is_paper
    assert robot.local_map == LocalMapSensor()
    assert robot.camera == Camera() and (robot.camera.height_m, robot.camera.hfov_deg) == (render.CAMERA_HEIGHT_M, render.HFOV_DEG)
    assert robot.slam_noise is None


def test_the_other_profiles_change_what_they_say():
    wide = load_robot("wide_diff_drive")
    assert wide.body == Body(radius_m=0.30, motion="diff_drive", rate_hz=10, max_v_mps=0.5, max_omega_radps=1.5)
    assert wide.camera == Camera() and wide.local_map == LocalMapSensor() and wide.slam_noise is None
    small = load_robot("small_holonomic")
    assert small.body == Body(radius_m=0.12, motion="holonomic", tick_m=0.25) and small.camera == Camera(height_m=0.3, hfov_deg=90)
    lidar = load_robot("lidar_270")
    assert lidar.body == PAPER and lidar.local_map == LocalMapSensor(fov_deg=270, range_m=4.0, resolution_m=0.05, size=101)
    noisy = load_robot("slam_noisy")
    assert noisy.body == PAPER and noisy.local_map == LocalMapSensor() and noisy.slam_noise == LocalMapNoise()
    low = load_robot("low_camera")
    assert low.body == PAPER and low.camera == Camera(height_m=0.5, hfov_deg=60) and low.local_map == LocalMapSensor()


def test_a_summary_is_one_line_of_body_motion_camera_and_local_map():
    assert load_robot("wide_diff_drive").summary() == (
        "radius 0.30 m, diff_drive 10 Hz v<=0.5 m/s w<=1.5 rad/s, camera 0.9 m 90 deg, local map 360 deg 2.7 m")
    assert load_robot("paper").summary() == "radius 0.18 m, turn_then_move, camera 0.9 m 90 deg, local map 360 deg 2.7 m"
    assert "holonomic 0.25 m/tick" in load_robot("small_holonomic").summary()
    assert load_robot("lidar_270").summary().endswith("local map 270 deg 4 m 101 px at 0.05 m")
    assert load_robot("slam_noisy").summary().endswith("slam noise +-5 deg +-0.1 m dropout 0.05")


def test_loads_are_cached_per_resolved_path():
    assert load_robot("paper") is load_robot("paper") is load_robot(str(ROBOT_DIR / "paper.yaml"))


def test_the_robot_files_ship_with_the_package():
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "sim/robots/*.yaml" in doc["tool"]["setuptools"]["package-data"]["services"]
    assert not (ROBOT_DIR / "__init__.py").exists()  # data, not a package


# ---- a profile from a file ----

def test_a_profile_from_a_path_goes_by_its_stem(tmp_path):
    robot = load_robot(str(write(tmp_path, PAPER_YAML.replace("0.18", "0.25"), name="my_bot")))
    assert robot.name == "my_bot" and robot.description == "a test robot" and robot.body == Body(radius_m=0.25)
    assert robot.local_map == LocalMapSensor() and robot.slam_noise is None


def test_sections_left_out_are_the_papers(tmp_path):
    robot = load_robot_file(write(tmp_path, "description: only a description\n"))
    assert robot.body == PAPER and robot.camera == Camera() and robot.local_map == LocalMapSensor() and robot.slam_noise is None


def test_slam_noise_may_be_a_mapping_of_its_fields(tmp_path):
    robot = load_robot_file(write(tmp_path, PAPER_YAML.replace("slam_noise: false", "slam_noise: {dropout: 0.2, pose_jitter_m: 0}")))
    assert robot.slam_noise == LocalMapNoise(dropout=0.2, pose_jitter_m=0.0)


def test_a_tiny_body_in_range_is_allowed(tmp_path):
    assert load_robot_file(write(tmp_path, PAPER_YAML.replace("0.18", "0.05"))).body.radius_m == 0.05


# ---- one sentence naming the file and the field ----

BAD = [
    ("colour: red", "unknown key(s) colour"),
    ("name: other", "unknown key(s) name (a profile's name is its file's stem)"),
    ("body: {radius_m: 0.04}", "body.radius_m must be a number in 0.05..1 m, got 0.04"),
    ("body: {radius_m: 1.5}", "body.radius_m must be a number in 0.05..1 m, got 1.5"),
    ("body: {radius_m: big}", "body.radius_m must be a number in 0.05..1 m, got 'big'"),
    ("body: {radius_m: true}", "body.radius_m must be a number in 0.05..1 m, got True"),
    ("body: {radius_m: .nan}", "body.radius_m must be a number in 0.05..1 m, got nan"),
    ("body: {mass_kg: 3}", "unknown key(s) body.mass_kg; known: body.radius_m"),
    ("body: 0.18", "body must be a mapping of radius_m, got 0.18"),
    ("motion: {kind: hover}", "motion.kind must be one of turn_then_move, holonomic, diff_drive, got 'hover'"),
    ("motion: turn_then_move", "motion must be a mapping with kind"),
    ("motion: {kind: holonomic, rate_hz: 10}",
     "unknown key(s) motion.rate_hz for motion.kind holonomic; known: motion.kind, motion.tick_m"),
    ("motion: {kind: turn_then_move, tick_m: 0.25}", "unknown key(s) motion.tick_m for motion.kind turn_then_move"),
    ("motion: {kind: holonomic, tick_m: 0}", "motion.tick_m must be a number with 0 < tick_m <= 0.5 m, got 0"),
    ("motion: {kind: diff_drive, rate_hz: -1}", "motion.rate_hz must be a number > 0 Hz, got -1"),
    ("motion: {kind: diff_drive, max_v_mps: 2.0}", "motion.max_v_mps and motion.rate_hz do not go together: diff_drive moves"),
    ("camera: {height_m: 2.5}", "camera.height_m must be a number with 0 < height_m < 2.5 m, got 2.5"),
    ("camera: {height_m: 0}", "camera.height_m must be a number with 0 < height_m < 2.5 m, got 0"),
    ("camera: {hfov_deg: 5}", "camera.hfov_deg must be a number in 10..170 deg, got 5"),
    ("camera: {hfov_deg: 180}", "camera.hfov_deg must be a number in 10..170 deg, got 180"),
    ("camera: {pitch_deg: 10}", "unknown key(s) camera.pitch_deg"),
    ("local_map: {fov_deg: 5}", "local_map.fov_deg must be a number in 10..360 deg, got 5"),
    ("local_map: {fov_deg: 400}", "local_map.fov_deg must be a number in 10..360 deg, got 400"),
    ("local_map: {range_m: 0.4}", "local_map.range_m must be a number in 0.5..10 m, got 0.4"),
    ("local_map: {range_m: 11}", "local_map.range_m must be a number in 0.5..10 m, got 11"),
    ("local_map: {resolution_m: 0.01, size: 51}", "local_map.resolution_m must be a number in 0.02..0.2 m per pixel, got 0.01"),
    ("local_map: {resolution_m: 0.1, size: 7}", "local_map.size must be a whole number in 8..512 pixels, got 7"),
    ("local_map: {resolution_m: 0.1, size: 600}", "local_map.size must be a whole number in 8..512 pixels, got 600"),
    ("local_map: {resolution_m: 0.1, size: 50.5}", "local_map.size must be a whole number in 8..512 pixels, got 50.5"),
    ("local_map: {resolution_m: 0.05}", "local_map.resolution_m and local_map.size go together: give both or neither"),
    ("local_map: {size: 101}", "local_map.resolution_m and local_map.size go together: give both or neither"),
    ("local_map: {beams: 3}", "unknown key(s) local_map.beams"),
    ("slam_noise: maybe", "slam_noise must be true, false or a mapping of pose_jitter_deg, pose_jitter_m, dropout, got 'maybe'"),
    ("slam_noise: {dropout: 1.0}", "slam_noise.dropout must be a number with 0 <= dropout < 1, got 1.0"),
    ("slam_noise: {pose_jitter_m: -0.1}", "slam_noise.pose_jitter_m must be a number >= 0 m, got -0.1"),
    ("slam_noise: {pose_jitter_deg: -1}", "slam_noise.pose_jitter_deg must be a number >= 0 deg, got -1"),
    ("slam_noise: {sigma: 1}", "unknown key(s) slam_noise.sigma"),
]


@pytest.mark.parametrize(("line", "said"), BAD, ids=[b[0] for b in BAD])
def test_a_bad_field_is_one_sentence_naming_the_file_and_the_field(tmp_path, line, said):
    section = line.split(":")[0]
    kept = [ln for ln in PAPER_YAML.splitlines() if not ln.startswith(f"{section}:")]
    path = write(tmp_path, "\n".join([*kept, line]) + "\n")
    message = refusal(path)
    assert message.startswith(f"robot file {path}: "), message
    assert said in message, message


@pytest.mark.parametrize("description", ["", "3", "[a, b]", "|\n  two\n  lines"])
def test_a_description_must_be_one_line(tmp_path, description):
    text = PAPER_YAML.replace("description: a test robot", f"description: {description}")
    path = write(tmp_path, text)
    assert refusal(path).startswith(f"robot file {path}: description must be one line of text")


def test_a_file_without_a_description_says_so(tmp_path):
    path = write(tmp_path, "body: {radius_m: 0.2}\n")
    assert refusal(path) == f"robot file {path}: description must be one line of text, got None"


def test_a_file_inside_the_working_folder_is_named_relative_to_it(tmp_path, monkeypatch):
    (tmp_path / "robots").mkdir()
    path = write(tmp_path / "robots", PAPER_YAML.replace("height_m: 0.9", "height_m: 3"), name="x")
    monkeypatch.chdir(tmp_path)
    assert refusal(path).startswith("robot file robots/x.yaml: camera.height_m must be ")


def test_a_file_that_is_not_a_mapping_or_not_yaml_or_missing(tmp_path):
    listed = write(tmp_path, "- a\n- b\n", name="listed")
    assert refusal(listed) == (f"robot file {listed} is not a YAML mapping of description, body, motion, camera, local_map, "
                               "slam_noise, rolling_map")
    broken = write(tmp_path, "body: {radius_m: [\n", name="broken")
    assert refusal(broken).startswith(f"robot file {broken} is not valid YAML at line")
    assert refusal(tmp_path / "nope.yaml") == f"robot file {tmp_path / 'nope.yaml'} does not exist"


def test_a_stem_that_cannot_name_a_robot_is_refused(tmp_path):
    path = write(tmp_path, PAPER_YAML, name="my robot")
    assert "its file name's stem 'my robot' cannot name a robot" in refusal(path)


def test_an_unknown_name_names_the_shipped_ones_and_the_closest():
    message = refusal("papr")
    assert message.startswith("unknown robot 'papr' (did you mean 'paper'?); known robots: paper, ")
    assert all(name in message for name in SHIPPED)


def test_a_refused_file_is_not_cached(tmp_path):
    path = write(tmp_path, PAPER_YAML.replace("0.18", "2"))
    refusal(path)
    path.write_text(PAPER_YAML)
    assert load_robot(str(path)).body == PAPER


def test_a_camera_out_of_range_is_refused_in_code_too():
    with pytest.raises(ValueError, match="camera.hfov_deg must be"):
        Camera(hfov_deg=200)
