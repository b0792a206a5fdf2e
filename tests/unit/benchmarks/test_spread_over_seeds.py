"""spread_over_seeds: one seed's workspaces may come from several reports, each taken whole or in part."""

from __future__ import annotations

import json
import sys

import pytest

from benchmarks.experiments import spread_over_seeds


def _report(folder, rates: dict[str, float]):
    folder.mkdir(parents=True)
    entries = [{"workspace": ws, "planner": "student:mlp", "success_rate": r, "spl": 0.5} for ws, r in rates.items()]
    (folder / "report.json").write_text(json.dumps(entries))
    return folder


def _main(monkeypatch, capsys, *reports: str) -> str:
    monkeypatch.setattr(sys, "argv", ["spread_over_seeds", "--reports", *reports])
    assert spread_over_seeds.main() == 0
    return capsys.readouterr().out


def test_at_workspaces_takes_only_those_from_a_report(tmp_path, monkeypatch, capsys):
    old = _report(tmp_path / "old", {"apartment": 1.0, "house": 0.885})
    new = _report(tmp_path / "new", {"house": 0.985})
    out = _main(monkeypatch, capsys, f"0={old}@apartment", f"0={new}")
    assert "| 0 | house | - | 98.5 |" in out and "88.5" not in out
    assert "| 0 | apartment | - | 100.0 |" in out


def test_at_a_workspace_the_report_lacks_is_refused_naming_it(tmp_path, monkeypatch, capsys):
    old = _report(tmp_path / "old", {"apartment": 1.0})
    monkeypatch.setattr(sys, "argv", ["spread_over_seeds", "--reports", f"0={old}@office"])
    with pytest.raises(SystemExit) as info:
        spread_over_seeds.main()
    assert info.value.code == 2 and "no workspace office" in capsys.readouterr().err
