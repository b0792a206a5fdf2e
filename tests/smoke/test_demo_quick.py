"""The demo's quick profile end to end, as a person runs it (``lmdpgn demo --profile quick``), on its
own free port, key prefix, data, run and report folders under tmp_path (tests/smoke/demo_run.py):
the real router and every service of the table as background processes, the real trainers with
tiny budgets, scoring through ``eval/{ws}/score``, the report. About 80 s on this 2-core machine
while other work shares it.
"""

from __future__ import annotations

import json
import signal

import pytest

from services.evaluate.episodes import JSON_FIELDS
from tests.smoke.demo_run import PLANNERS

DEMO_TIMEOUT_S = 600
WS = "apartment"


@pytest.mark.timeout(DEMO_TIMEOUT_S + 120)
def test_the_quick_profile_trains_scores_every_planner_and_writes_the_report(demo, tmp_path):
    d = demo()
    code = d.wait(DEMO_TIMEOUT_S)
    out = d.output
    assert code == 0, out
    assert d.leftovers() == [], out  # every service it started is stopped

    stages = d.stages
    for stage in ("mesh up", f"{WS}: embedding", f"{WS}: teacher", f"{WS}: distill", f"{WS}: student", "report", "mesh down",
                  "total", *(f"{WS}: score {p}" for p in PLANNERS)):
        assert any(s.startswith(stage) for s in stages), (stage, out)

    run = tmp_path / "runs" / "latest"
    assert run.is_symlink() and run.resolve().parent == (tmp_path / "runs").resolve()
    entries = json.loads((run / "report.json").read_text())
    assert isinstance(entries, list)
    for e in entries:
        assert list(e) == list(JSON_FIELDS), e
        assert (e["workspace"], e["episodes"], e["step_limit"], e["seed"]) == (WS, 50, 50, 0), e
    assert {e["planner"] for e in entries} == PLANNERS and len(entries) == len(PLANNERS)
    by = {e["planner"]: e for e in entries}
    assert by["oracle"]["success_rate"] > by["random"]["success_rate"], by

    md = (run / "report.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith(f"| {WS} | ")]
    assert table, md
    for needle in ("Random (%)", "NNQL teacher (%)", "MLP student (%)", "Oracle (%)", "Our workspaces, not HM3D",
                   "00800-TEEsavR23oF", f"![{WS}](trajectories_{WS}.png)"):
        assert needle in md, needle
    assert (run / f"trajectories_{WS}.png").stat().st_size > 10_000
    assert len(list((run / "curves").glob("*.png"))) == 2  # the teacher's and the student's
    models = tmp_path / "data" / "models" / WS
    for f in ("fpv.pt", "lmd.pt", "teacher.npz", "student-mlp.pt"):
        assert (models / f).is_file(), f


@pytest.mark.timeout(300)
def test_ctrl_c_stops_every_service_the_demo_started_and_keeps_the_finished_artefacts(demo, tmp_path):
    from services.embedding.artefacts import artefact_path, load_artefact

    d = demo()
    assert d.wait_line(f"{WS}: embedding", timeout=240), d.output  # the classifiers are finished, the teacher starts
    assert d.proc.poll() is None, d.output
    assert {name for name, _ in d.leftovers()} >= {"router", "sim", "evaluate"}, d.output
    d.proc.send_signal(signal.SIGINT)  # what Ctrl-C sends the foreground process (the services sit in their own sessions)
    assert d.wait(90) == 130, d.output
    assert d.leftovers() == [], d.output
    assert any("interrupted" in ln for ln in d.lines), d.output
    models = tmp_path / "data" / "models"
    for kind in ("fpv", "lmd"):  # written before the Ctrl-C: still there, whole
        assert load_artefact(artefact_path(models, WS, kind), WS, kind).meta["kind"] == kind
    assert not list((models / WS).glob("*.tmp")), "a half-written file was left behind"
