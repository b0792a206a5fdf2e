"""A person's mistakes at the command line: one sentence on stderr, exit code 2, never a traceback.

Each case calls ``services.cli.main`` in this process (what ``lmdpgn`` runs) and starts no router;
the cases that need a real router, simulator or a whole process are in
tests/mesh/test_cli_mistakes_mesh.py.
"""

from __future__ import annotations

import argparse
import socket

import pytest

from services import cli
from services.cli import mesh as cli_mesh
from services.core.configs import parse_config
from services.mesh import processes
from services.mesh.config import MeshConfig, MeshUnreachable
from services.teacher import train as teacher_train
from tests.cli_run import mesh_args, run, said
from tests.conftest import free_port


def test_a_misspelt_workspace_in_sim_show_names_the_known_ones_and_the_closest(tmp_path, capsys):
    code, line = run(["sim", "show", "--workspace", "hose", "--out", str(tmp_path / "x.png")], capsys)
    assert code == 2
    assert "unknown workspace 'hose' (did you mean 'house'?)" in line and "apartment, office, house" in line


@pytest.mark.parametrize("episodes", ["0", "100000", "many"])
def test_episodes_outside_their_range_are_refused_saying_the_range(episodes, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["eval", "--planner", "random", "--workspace", "apartment", "--episodes", episodes])
    assert info.value.code == 2
    line = said(capsys)
    assert line.startswith("lmdpgn eval: argument --episodes:") and "count" not in line
    assert "1..1024" in line or "not a whole number" in line


@pytest.mark.parametrize("t", ["-1", "101", "warm"])
def test_a_student_temperature_outside_0_100_is_refused_in_one_sentence(t, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["serve", "student", "--temperature", t])
    assert info.value.code == 2
    line = said(capsys)
    assert line.startswith("lmdpgn serve: argument --temperature:"), line


def test_the_help_of_eval_says_the_range_of_episodes():
    (action,) = [a for a in _parser("eval")._actions if "--episodes" in a.option_strings]
    assert "default 100, 1..1024" in action.help


def test_invariance_at_no_places_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["embed", "invariance", "--workspace", "apartment", "--places", "0"])
    assert info.value.code == 2 and "--places: 0 is outside 1..5000" in said(capsys)


def test_an_abbreviated_option_is_not_taken_for_the_whole_one(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["eval", "--planner", "random", "--workspace", "apartment", "--episode", "5"])
    assert info.value.code == 2 and "unrecognized arguments: --episode 5" in said(capsys)


def test_config_parsers_take_no_abbreviation_either(capsys):
    with pytest.raises(SystemExit) as info:
        parse_config(teacher_train.Config, ["--episode", "5"])
    assert info.value.code == 2


def test_a_config_number_outside_its_range_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "teacher", "--workspace", "apartment", "--parallel", "0"])
    assert info.value.code == 2 and "--parallel: 0 is outside 1..1024" in said(capsys)


def test_one_lmd_grid_count_without_the_other_is_refused_before_the_mesh(capsys):
    code, line = run(["train", "embedding", "--workspace", "house", "--only", "lmd", "--lmd-grid-long", "20"], capsys)
    assert code == 2 and "--lmd-grid-long and --lmd-grid-short go together" in line


def test_out_into_a_missing_folder_is_refused_before_any_work(tmp_path, capsys):
    code, line = run(["sim", "show", "--workspace", "apartment", "--out", str(tmp_path / "no" / "x.png")], capsys)
    assert code == 2 and "does not exist (create it first)" in line


def test_sim_show_refuses_a_pose_inside_a_wall(tmp_path, capsys):
    code, line = run(["sim", "show", "--workspace", "apartment", "--pose", "0.05,0.05,0", "--out", str(tmp_path / "x.png")],
                     capsys)
    assert code == 2 and "does not fit at (0.05, 0.05)" in line


def test_sim_show_writes_a_picture_with_a_legend_under_the_maps(tmp_path, capsys):
    import cv2

    out = tmp_path / "x.png"
    assert cli.main(["sim", "show", "--workspace", "apartment", "--pose", "2.5,2.0,90", "--out", str(out)]) == 0
    capsys.readouterr()
    picture = cv2.imread(str(out))
    assert picture is not None and picture.shape[1] > 600
    legend = picture[-30:]
    assert (legend < 128).any() and (legend == 255).mean() > 0.8  # text on white


def test_an_unreachable_router_is_one_sentence_without_rust_source_paths(capsys):
    code, line = run(["status", "--connect", f"tcp/127.0.0.1:{free_port()}"], capsys)
    assert code == 2 and "cannot reach a Zenoh router" in line
    assert ".rs" not in line and ".cargo" not in line


def test_up_on_a_port_another_program_holds_says_so_in_one_sentence(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cfg = MeshConfig(connect=[f"tcp/127.0.0.1:{port}"], prefix="busy")
        with pytest.raises(MeshUnreachable, match="another program, not a Zenoh router, listens there"):
            processes.up(cfg, ["apartment"], timeout=30.0, run_dir=tmp_path)
    assert not list(tmp_path.glob("*.pid"))  # nothing was started


def test_up_with_a_misspelt_workspace_says_so_before_starting_anything(capsys):
    code, line = run(["up", "--workspace", "intel_lb", "--connect", f"tcp/127.0.0.1:{free_port()}"], capsys)
    assert code == 2 and "unknown workspace 'intel_lb' (did you mean 'intel_lab'?)" in line


def test_serve_with_an_unknown_workspace_is_one_sentence_and_exit_code_2(monkeypatch, capsys):
    monkeypatch.setattr(cli_mesh, "name_process", lambda service: None)  # this is pytest's process: keep its name
    code, line = run(["serve", "sim", "--workspace", "hose", "--connect", f"tcp/127.0.0.1:{free_port()}"], capsys)
    assert code == 2 and line.startswith("lmdpgn: unknown workspace 'hose'")


def _parser(*path: str) -> argparse.ArgumentParser:
    p = cli.build_parser()
    for name in path:
        (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        p = sub.choices[name]
    return p


def _options(p: argparse.ArgumentParser, path=("lmdpgn",)):
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _options(sp, (*path, name))
        elif not isinstance(a, argparse._HelpAction):
            yield " ".join(path), a


def test_every_option_has_help_saying_its_default():
    missing = []
    for where, a in _options(cli.build_parser()):
        flag = isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        if not a.help:
            missing.append(f"{where} {a.dest}: no help")
        elif a.option_strings and not flag and not a.required and a.default not in (None, [], argparse.SUPPRESS) \
                and "default" not in a.help:
            missing.append(f"{where} {a.option_strings[0]}: no default in its help")
    assert not missing, missing


@pytest.mark.parametrize("command", [("eval",), ("embed",), ("sim", "show"), ("status",), ("up",), ("distill",),
                                     ("train", "teacher"), ("ranks",)])
def test_every_number_option_of_a_command_says_its_range(command):
    numbers = [a for _, a in _options(_parser(*command)) if getattr(a.type, "__name__", "") in ("int", "float")]
    assert numbers
    assert not [a.option_strings[0] for a in numbers if ".." not in (a.help or "")]


@pytest.mark.parametrize("behaviour", ["student:", "student:a/b", "oracle"])
def test_distill_refuses_a_behaviour_that_is_not_teacher_or_student_name_in_one_sentence(behaviour, mesh_cfg, tmp_path, capsys):
    code, line = run(["distill", "--workspace", "apartment", "--behaviour", behaviour, "--data-dir", str(tmp_path),
                      *mesh_args(mesh_cfg)], capsys)
    assert code == 2 and "--behaviour" in line


