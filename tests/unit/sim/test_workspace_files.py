"""Files a person gives (services/sim/workspaces.py, maps.py): every bad workspace YAML, map YAML
or map image gets one sentence naming the file and the problem (``WorkspaceError``; exit code 2
from the CLI), never a traceback or an allocation the header asks for; what a simulator tells
remote clients names no server path. What the demo says of the same files:
tests/unit/demo/test_demo_workspace_files.py."""

from __future__ import annotations

import time
import tracemalloc

import pytest

from protocol.sim import InfoRequest
from services import cli
from services.sim import workspaces
from services.sim.service import Simulator, host
from services.sim.workspaces import WorkspaceError, load_workspace
from tests.unit.worlds import rewrite_yaml, write_workspace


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


def test_a_workspace_without_crop_takes_the_whole_map(tmp_path):
    """crop is optional (the module's spec): without it the whole map is the workspace."""
    ws = load_workspace(str(write_workspace(tmp_path)))
    assert ws.shape == (30, 30)



@pytest.mark.parametrize("field", ["free_thresh", "occupied_thresh", "negate", "mode"])
def test_map_yaml_fields_with_ros_defaults_may_be_left_out(tmp_path, field):
    path = write_workspace(tmp_path)
    rewrite_yaml(tmp_path / "map.yaml", lambda doc: doc.pop(field, None))
    assert load_workspace(str(path)).free.any()
