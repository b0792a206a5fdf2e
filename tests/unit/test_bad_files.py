"""Files a person gives: every bad workspace YAML, map YAML or map image gets one sentence naming
the file and the problem (``WorkspaceError``; exit code 2 from the CLI), never a traceback or an
allocation the header asks for; what a simulator tells remote clients names no server path."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from protocol.sim import InfoRequest
from services import cli
from services.sim import workspaces
from services.sim.service import Simulator, host
from services.sim.workspaces import WorkspaceError, load_workspace


def write_workspace(folder: Path, resolution="0.05", start_distance="[0.5, 1.5]", goal="[1.5, 1.5]",
                    image: bytes | None = None) -> Path:
    """A 3 m x 3 m walled room as a ROS map (PGM, 0.05 m) and its workspace file; returns the latter."""
    folder.mkdir(parents=True, exist_ok=True)
    if image is None:
        px = np.full((60, 60), 254, np.uint8)
        px[:2, :], px[-2:, :], px[:, :2], px[:, -2:] = 0, 0, 0, 0
        _, buf = cv2.imencode(".pgm", px)
        image = buf.tobytes()
    (folder / "room.pgm").write_bytes(image)
    (folder / "map.yaml").write_text(f"image: room.pgm\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\n"
                                     "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    path = folder / "room.yaml"
    path.write_text(f"map: map.yaml\ngoal: {goal}\nstart_distance: {start_distance}\n")
    return path


def refusal(path) -> str:
    workspaces._load_cached.cache_clear()
    with pytest.raises(WorkspaceError) as info:
        load_workspace(str(path))
    message = str(info.value)
    assert "\n" not in message and "Traceback" not in message
    return message


def test_a_good_workspace_file_loads(tmp_path):
    ws = load_workspace(str(write_workspace(tmp_path)))
    assert ws.free.any() and ws.kind == "map"


def test_a_missing_workspace_file_is_said_to_be_missing(tmp_path):
    assert refusal(tmp_path / "nope.yaml") == f"workspace file {tmp_path / 'nope.yaml'} does not exist"


def test_a_workspace_file_that_is_not_yaml_names_the_line(tmp_path):
    path = write_workspace(tmp_path)
    path.write_text("map: map.yaml\ngoal: [1.5, 1.5\nstart_distance: [0.5, 1.5]\n")
    assert "is not valid YAML at line" in refusal(path)


def test_a_workspace_file_that_is_not_a_mapping_says_so(tmp_path):
    path = write_workspace(tmp_path)
    path.write_text("- just\n- a list\n")
    assert "is not a YAML mapping" in refusal(path)


@pytest.mark.parametrize("goal", ["[.nan, 1.0]", "[1.0]", "hello", "[true, 1.0]"])
def test_a_goal_that_is_not_two_finite_numbers_is_refused_naming_goal(tmp_path, goal):
    assert "goal must be 2 finite numbers" in refusal(write_workspace(tmp_path, goal=goal))


def test_a_missing_map_file_is_named(tmp_path):
    path = write_workspace(tmp_path)
    (tmp_path / "map.yaml").unlink()
    message = refusal(path)
    assert "map file" in message and "map.yaml does not exist" in message


def test_a_missing_map_image_is_named(tmp_path):
    path = write_workspace(tmp_path)
    (tmp_path / "room.pgm").unlink()
    assert "map image" in refusal(path) and "room.pgm does not exist" in refusal(path)


def test_a_map_image_that_is_not_an_image_is_refused(tmp_path):
    assert "is not an image file that can be read" in refusal(write_workspace(tmp_path, image=b"no image here" * 10))


def test_a_truncated_map_image_is_corrupt(tmp_path):
    assert "is corrupt or truncated" in refusal(write_workspace(tmp_path, image=b"P5\n60 60\n255\n" + b"\xfe" * 100))


def test_a_header_claiming_100000_by_100000_pixels_is_refused_before_decoding(tmp_path):
    path = write_workspace(tmp_path, image=b"P5\n100000 100000\n255\n" + b"\xfe" * 1000)
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        message = refusal(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert "claims 100000 x 100000 pixels" in message
    assert peak < 64 * 1024 * 1024, f"{peak / 2**20:.0f} MiB allocated for a refused header"
    assert time.monotonic() - t0 < 5.0  # a bound on waiting, not a speed test: decoding 10^10 pixels takes minutes


@pytest.mark.parametrize("resolution, said", [("2.0", "resolution 2 is outside"), ("1e6", "resolution 1e+06 is outside"),
                                              (".inf", "resolution must be finite"), (".nan", "resolution must be finite"),
                                              ("-0.05", "resolution -0.05 is outside"), ("0", "resolution 0 is outside"),
                                              ("fine", "resolution must be a number")])
def test_a_resolution_out_of_range_is_refused_naming_the_range(tmp_path, resolution, said):
    assert said in refusal(write_workspace(tmp_path, resolution=resolution))


def test_a_map_whose_grid_would_be_too_large_is_refused_before_decoding(tmp_path):
    path = write_workspace(tmp_path, resolution="0.25", image=b"P5\n7000 7000\n255\n" + b"\xfe" * 1000)
    assert "more than the 4,000,000 cells of 0.1 m" in refusal(path)


def test_start_distances_no_start_can_meet_are_refused(tmp_path):
    message = refusal(write_workspace(tmp_path, start_distance="[100.0, 200.0]"))
    assert "start_distance [100.0, 200.0] cannot be met" in message and "reachable cells lie" in message


def test_start_distances_in_the_wrong_order_are_refused(tmp_path):
    assert "0 <= min < max" in refusal(write_workspace(tmp_path, start_distance="[2.0, 1.0]"))


def test_the_cli_says_a_bad_file_in_one_line_with_exit_code_2(tmp_path, capsys):
    path = write_workspace(tmp_path, resolution="1e6")
    workspaces._load_cached.cache_clear()
    code = cli.main(["sim", "show", "--workspace", str(path), "--out", str(tmp_path / "x.png")])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("lmdpgn: workspace file") and "resolution" in err


def test_what_the_simulator_tells_remote_clients_names_no_absolute_server_path(tmp_path):
    ws = load_workspace(str(write_workspace(tmp_path / "secret" / "place")))
    info = Simulator({"room": host(ws, cache_dir=None)}).info(InfoRequest(include_grid=False), "room")
    assert str(tmp_path) not in info.source and "secret" not in info.source
    assert info.source.startswith("place/map.yaml")


# -- through `lmdpgn demo --workspace BAD.yaml`: refused at argument time, before the mesh starts ----------------------

def _rewrite(path: Path, change) -> None:
    """Rewrite a YAML file through ``change(doc)`` (a dict it may edit in place)."""
    import yaml

    doc = yaml.safe_load(path.read_text())
    change(doc)
    path.write_text(yaml.safe_dump(doc))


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
    _rewrite(path, lambda doc: doc.pop(field))
    assert demo_refusal([path], tmp_path, capsys, monkeypatch) == f"lmdpgn: workspace file {path} lacks {field}"


def test_a_workspace_without_crop_takes_the_whole_map(tmp_path):
    """crop is optional (the module's spec): without it the whole map is the workspace."""
    ws = load_workspace(str(write_workspace(tmp_path)))
    assert ws.shape == (30, 30)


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
    _rewrite(path, lambda doc: doc.__setitem__(field, value))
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
    _rewrite(path, lambda doc: doc.update(change))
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
    _rewrite(tmp_path / "map.yaml", lambda doc: doc.pop(field))
    message = demo_refusal([path], tmp_path, capsys, monkeypatch)
    assert message == f"lmdpgn: workspace file {path}: map file {tmp_path / 'map.yaml'} lacks {field}", message


@pytest.mark.parametrize("field", ["free_thresh", "occupied_thresh", "negate", "mode"])
def test_map_yaml_fields_with_ros_defaults_may_be_left_out(tmp_path, field):
    path = write_workspace(tmp_path)
    _rewrite(tmp_path / "map.yaml", lambda doc: doc.pop(field, None))
    assert load_workspace(str(path)).free.any()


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
    _rewrite(tmp_path / "map.yaml", lambda doc: doc.__setitem__(field, value))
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
    _rewrite(tmp_path / "map.yaml", lambda doc: doc.__setitem__("free_thresh", "low"))
    r = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--profile", "quick", "--workspace", path.name,
                        "--run-dir", "run", "--runs-dir", "runs", "--data-dir", "data"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2, r
    assert r.stderr == "lmdpgn: workspace file room.yaml: map.yaml: free_thresh must be a number, got 'low'\n", r.stderr
    assert r.stdout == "" and not (tmp_path / "run").exists()
