"""A map of one's own end to end: ``lmdpgn demo --profile quick --workspace
tests/data/workspaces/small_house.yaml`` (a workspace YAML and a ROS map that are not shipped,
tests/data/maps/small_house/SOURCE.md), as a person runs it from the repository, into empty data,
run and report folders (tests/smoke/demo_run.py). The workspace goes by the file's stem in every
stage, file and row; about as long as the quick profile's own smoke test.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.smoke.demo_run import PLANNERS

DEMO_TIMEOUT_S = 600
WS = "small_house"
FILE = f"tests/data/workspaces/{WS}.yaml"


@pytest.mark.timeout(DEMO_TIMEOUT_S + 120)
def test_the_quick_profile_on_a_workspace_file_reports_it_by_its_stem_with_a_table_per_robot(demo, tmp_path):
    shutil.copytree(Path(__file__).resolve().parents[1] / "data", tmp_path / "tests" / "data")  # the paths as in the repository
    d = demo("--workspace", FILE, "--robot", "small_holonomic")
    code = d.wait(DEMO_TIMEOUT_S)
    out = d.output
    assert code == 0, out
    assert d.leftovers() == [], out

    assert d.lines[0] == f"demo, profile quick: workspaces {WS} ({FILE})", out
    for stage in (f"{WS}: embedding", f"{WS}: teacher", f"{WS}: distill", f"{WS}: student", "report",
                  *(f"{WS}: score {p}" for p in PLANNERS)):
        assert any(s.startswith(stage) for s in d.stages), (stage, out)

    run = tmp_path / "runs" / "latest"
    entries = json.loads((run / "report.json").read_text())
    assert {e["planner"] for e in entries} == PLANNERS and {e["workspace"] for e in entries} == {WS}, entries
    assert {e.get("robot", "paper") for e in entries} == {"paper", "small_holonomic"}, entries
    md = (run / "report.md").read_text()
    assert [ln for ln in md.splitlines() if ln.startswith(f"| {WS} | ")], md
    for needle in ("Random (%)", "NNQL teacher (%)", "MLP student (%)", "Oracle (%)", f"![{WS}](trajectories_{WS}.png)",
                   "### small_holonomic"):
        assert needle in md, needle

    data = tmp_path / "data"
    assert sorted(p.name for p in (data / "models").iterdir()) == [WS]  # nothing named by the file's path
    for f in ("fpv.pt", "lmd.pt", "teacher.npz"):
        assert (data / "models" / WS / f).is_file(), f
    assert list((data / "models" / WS).glob("student-*.pt")), list((data / "models" / WS).iterdir())
    assert (data / "kd" / WS / "samples.npz").is_file()
