"""The demo keeps the evaluator's recordings in its report folder and lists them (services/demo.py)."""

from __future__ import annotations

import argparse

from services import demo


def test_the_demo_copies_each_recording_into_its_run_folder_and_lists_it_in_the_report(tmp_path):
    run = tmp_path / "runs" / "2026-01-01_000000"
    run.mkdir(parents=True)
    (run / "report.md").write_text("# report\n")
    made = tmp_path / "data" / "eval" / "apartment" / "student_mlp__seed0__n50__steps50.mcap"
    made.parent.mkdir(parents=True)
    made.write_bytes(b"\x89MCAP0\r\n")
    lines = demo.keep_recordings(run, {("apartment", "student:mlp"): str(made), ("apartment", "oracle"): "/elsewhere/o.mcap",
                                       ("apartment", "random"): None})
    assert (run / "recordings" / "apartment__student_mlp.mcap").read_bytes() == made.read_bytes()
    report = (run / "report.md").read_text()
    assert "## Recordings (Foxglove)" in report and "recordings/apartment__student_mlp.mcap" in report
    assert "`/elsewhere/o.mcap` on the evaluator's host" in report and "random: not recorded" in report
    assert len(lines) == 3
    assert demo.keep_recordings(run, {}) == [] and (run / "report.md").read_text() == report


def test_the_demo_records_three_episodes_unless_told_otherwise():
    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    assert demo.options_from_args(p.parse_args([])).record_episodes == 3
    assert demo.options_from_args(p.parse_args(["--record-episodes", "0"])).record_episodes == 0
