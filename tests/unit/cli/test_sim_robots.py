"""``lmdpgn sim robots``: one line per shipped robot profile, ``name TAB summary``, exit code 0.

Calls ``services.cli.main`` in this process (what ``lmdpgn`` runs), as tests/cli_run.py does."""

from __future__ import annotations

from services import cli
from services.sim.robot import load_robot, robot_names


def test_sim_robots_prints_every_shipped_profile(capsys):
    assert cli.main(["sim", "robots"]) == 0
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    lines = out.splitlines()
    assert [ln.split("\t")[0] for ln in lines] == robot_names()
    assert set(robot_names()) >= {"paper", "wide_diff_drive", "small_holonomic", "lidar_270", "slam_noisy", "low_camera"}
    for line, name in zip(lines, robot_names(), strict=True):
        assert line == f"{name}\t{load_robot(name).summary()}"
    assert ("wide_diff_drive\tradius 0.30 m, diff_drive 10 Hz v<=0.5 m/s w<=1.5 rad/s, camera 0.9 m 90 deg, "
            "local map 360 deg 2.7 m") in lines
