"""``lmdpgn demo --workspace BAD.yaml`` (services/cli/demo.py): a bad workspace file, map YAML or
map image is refused at argument time in one sentence with exit code 2, before the mesh starts
and before any folder is written."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from services import cli
from services.sim import workspaces
from tests.unit.worlds import rewrite_yaml, write_workspace


def demo_refusal(argv_ws: list, tmp_path: Path, capsys, monkeypatch) -> str:
    """``lmdpgn demo --profile quick --workspace ...`` in this process: exit code 2 and one line on
    stderr, with no mesh started and nothing written to its folders; returns the line."""
    from services.mesh import processes

    def no_mesh(*a, **k):
        raise AssertionError("the demo started its mesh with a bad workspace")

    monkeypatch.setattr(processes, "up", no_mesh)
    workspaces._load_cached.cache_clear()
    out = tmp_path / "out"
    code = cli.main(["demo", "--profile", "quick", "--workspace", *map(str, argv_ws), "--data-dir", str(out / "data"),
                     "--run-dir", str(out / "run"), "--runs-dir", str(out / "runs"), "--connect", "tcp/127.0.0.1:9"])
    std, err = capsys.readouterr()
    assert code == 2, (std, err)
    assert err.count("\n") == 1 and err.startswith("lmdpgn: ") and "Traceback" not in err, err
    assert not out.exists(), "the demo wrote its folders before refusing the workspace"
    return err.strip()


def test_the_demo_refuses_a_missing_workspace_file(tmp_path, capsys, monkeypatch):
    path = tmp_path / "my_building.yaml"
    assert demo_refusal([path], tmp_path, capsys, monkeypatch) == f"lmdpgn: workspace file {path} does not exist"


@pytest.mark.parametrize("text, said", [("map: map.yaml\ngoal: [1.5, 1.5\n", "is not valid YAML at line"),
                                        ("- a\n- list\n", "is not a YAML mapping"),
                                        ("", "is not a YAML mapping")])
def test_the_demo_refuses_a_workspace_file_that_is_not_a_yaml_mapping(tmp_path, capsys, monkeypatch, text, said):
    path = write_workspace(tmp_path)
    path.write_text(text)
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert f"workspace file {path}" in message and said in message, message


@pytest.mark.parametrize("field", ["map", "goal", "start_distance"])
def test_the_demo_names_a_missing_workspace_field(tmp_path, capsys, monkeypatch, field):
    path = write_workspace(tmp_path)
    rewrite_yaml(path, lambda doc: doc.pop(field))
    assert demo_refusal([path], tmp_path, capsys, monkeypatch) == f"lmdpgn: workspace file {path} lacks {field}"

@pytest.mark.parametrize("field, value, said", [
    ("map", 5, "map must be the path of a ROS map yaml"),
    ("goal", [1.5], "goal must be 2 finite numbers"),
    ("goal", "middle", "goal must be 2 finite numbers"),
    ("start_distance", 3.0, "start_distance must be 2 finite numbers"),
    ("start_distance", [2.0, 1.0], "start_distance must be [min, max] metres with 0 <= min < max"),
    ("crop", [0.0, 0.0, 3.0], "crop must be 4 finite numbers"),
    ("crop", [3.0, 0.0, 0.0, 3.0], "crop [3.0, 0.0, 0.0, 3.0] must be [x_min, y_min, x_max, y_max]"),
    ("crop", [10.0, 10.0, 12.0, 12.0], "crop [10.0, 10.0, 12.0, 12.0] does not overlap the map, which spans x 0.00..3.00 m"),
    ("paint_seed", -1, "paint_seed must be a whole number"),
    ("rooms", {"max_region_m2": "big"}, "rooms must map segment_rooms settings"),
    ("goal_xy", [1.0, 1.0], "unknown key(s) ['goal_xy']"),
])
def test_the_demo_names_a_workspace_field_of_the_wrong_type_or_shape(tmp_path, capsys, monkeypatch, field, value, said):
    path = write_workspace(tmp_path)
    rewrite_yaml(path, lambda doc: doc.__setitem__(field, value))
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message.startswith(f"lmdpgn: workspace file {path}: ") and said in message, message


@pytest.mark.parametrize("change, said", [
    ({"crop": [0.0, 0.0, 3.0, 1.2]}, "goal [1.5, 1.5] lies outside the map as cropped, which spans x 0.00..3.00 m and y"),
    ({"goal": [9.0, 1.5]}, "goal [9.0, 1.5] lies outside the map, which spans x 0.00..3.00 m"),
    ({"goal": [0.05, 1.5]}, "goal [0.05, 1.5] is in a wall"),
    ({"goal": [0.3, 1.5]}, "goal [0.3, 1.5] has clearance 0.20 m, less than 0.3 m"),
    ({"start_distance": [50.0, 60.0]}, "start_distance [50.0, 60.0] cannot be met"),
])
def test_the_demo_refuses_a_goal_or_start_distance_the_map_cannot_have(tmp_path, capsys, monkeypatch, change, said):
    path = write_workspace(tmp_path)
    rewrite_yaml(path, lambda doc: doc.update(change))
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message.startswith(f"lmdpgn: workspace file {path}: ") and said in message, message


def test_the_demo_refuses_a_goal_in_unknown_space(tmp_path, capsys, monkeypatch):
    px = np.full((60, 60), 254, np.uint8)
    px[:2, :], px[-2:, :], px[:, :2], px[:, -2:] = 0, 0, 0, 0
    px[30:50, 30:50] = 205  # an unknown block (image rows 30..49 = y 0.5..1.5 m), goal inside it
    path = write_workspace(tmp_path, goal="[2.0, 1.0]", image=cv2.imencode(".pgm", px)[1].tobytes())
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert "goal [2.0, 1.0] is not in the free space the robot can reach" in message, message


def test_the_demo_refuses_a_missing_map_yaml(tmp_path, capsys, monkeypatch):
    path = write_workspace(tmp_path)
    (tmp_path / "map.yaml").unlink()
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message == f"lmdpgn: workspace file {path}: map file {tmp_path / 'map.yaml'} does not exist", message


@pytest.mark.parametrize("text, said", [("image: [room.pgm\n", "is not valid YAML at line"),
                                        ("just a string\n", "is not a YAML mapping of image, resolution, origin")])
def test_the_demo_refuses_a_map_yaml_that_is_not_a_yaml_mapping(tmp_path, capsys, monkeypatch, text, said):
    path = write_workspace(tmp_path)
    (tmp_path / "map.yaml").write_text(text)
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert f"map file {tmp_path / 'map.yaml'} {said}" in message, message


@pytest.mark.parametrize("field", ["image", "resolution", "origin"])
def test_the_demo_names_a_missing_map_yaml_field(tmp_path, capsys, monkeypatch, field):
    path = write_workspace(tmp_path)
    rewrite_yaml(tmp_path / "map.yaml", lambda doc: doc.pop(field))
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message == f"lmdpgn: workspace file {path}: map file {tmp_path / 'map.yaml'} lacks {field}", message

@pytest.mark.parametrize("field, value, said", [
    ("image", 5, "image must be the image file's name"),
    ("resolution", "fine", "resolution must be a number"),
    ("resolution", 2.0, "resolution 2 is outside"),
    ("origin", [1.0], "origin must be [x, y, yaw]"),
    ("origin", ["left", 0.0, 0.0], "origin must be a number, got 'left'"),
    ("free_thresh", "low", "free_thresh must be a number"),
    ("free_thresh", 1.5, "free_thresh 1.5 is outside 0..1"),
    ("occupied_thresh", -0.1, "occupied_thresh -0.1 is outside 0..1"),
    ("free_thresh", 0.9, "free_thresh 0.9 must be below occupied_thresh 0.65"),
    ("negate", 2, "negate must be 0 or 1, got 2"),
    ("negate", True, "negate must be 0 or 1, got True"),
    ("mode", "raw", "mode 'raw' is not supported"),
    ("mode", "colour", "unknown mode 'colour' (trinary, scale)"),
])
def test_the_demo_names_a_wrong_map_yaml_field(tmp_path, capsys, monkeypatch, field, value, said):
    path = write_workspace(tmp_path)
    rewrite_yaml(tmp_path / "map.yaml", lambda doc: doc.__setitem__(field, value))
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message.startswith(f"lmdpgn: workspace file {path}: {tmp_path / 'map.yaml'}: ") and said in message, message


@pytest.mark.parametrize("image, said", [(None, "does not exist"), (b"no image here" * 10, "is not an image file that can be read"),
                                         (b"P5\n60 60\n255\n" + b"\xfe" * 100, "is corrupt or truncated")])
def test_the_demo_refuses_a_missing_or_unreadable_map_image(tmp_path, capsys, monkeypatch, image, said):
    path = write_workspace(tmp_path, image=image)
    if image is None:
        (tmp_path / "room.pgm").unlink()
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message.startswith(f"lmdpgn: workspace file {path}: map image {tmp_path / 'room.pgm'} {said}"), message


def test_the_demo_refuses_two_workspace_files_with_the_same_stem(tmp_path, capsys, monkeypatch):
    a, b = write_workspace(tmp_path / "a"), write_workspace(tmp_path / "b")
    message = demo_refusal([a, b], tmp_path, capsys, monkeypatch)
    assert message == f"lmdpgn: workspaces {a} and {b} would both be named 'room' (a workspace file goes by its stem): " \
                      "rename one of them", message


def test_the_demo_refuses_a_workspace_given_twice(tmp_path, capsys, monkeypatch):
    path = write_workspace(tmp_path)
    assert demo_refusal([path, path], tmp_path, capsys, monkeypatch) == f"lmdpgn: workspace {path} is given twice"


def test_the_demo_refuses_a_workspace_file_named_like_a_built_in_one(tmp_path, capsys, monkeypatch):
    path = write_workspace(tmp_path)
    path = path.rename(tmp_path / "apartment.yaml")
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert f"workspace file {path} would be named 'apartment', the name of a built-in or shipped workspace" in message


def test_a_workspace_file_whose_stem_cannot_go_into_a_key_is_refused(tmp_path, capsys, monkeypatch):
    path = write_workspace(tmp_path).rename(tmp_path / "my building.yaml")
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert f"workspace file {path}: its file name's stem 'my building' cannot name a workspace" in message, message


def test_the_demo_refuses_a_bad_file_as_a_person_runs_it(tmp_path):
    """The real command in a child process: one line, exit code 2, no traceback, no folders."""
    import subprocess
    import sys

    path = write_workspace(tmp_path)
    rewrite_yaml(tmp_path / "map.yaml", lambda doc: doc.__setitem__("free_thresh", "low"))
    r = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--profile", "quick", "--workspace", path.name,
                        "--run-dir", "run", "--runs-dir", "runs", "--data-dir", "data"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2, r
    assert r.stderr == "lmdpgn: workspace file room.yaml: map.yaml: free_thresh must be a number, got 'low'\n", r.stderr
    assert r.stdout == "" and not (tmp_path / "run").exists()
