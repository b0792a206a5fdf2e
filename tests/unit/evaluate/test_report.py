"""The report (services/evaluate/report.py) and its pictures (pictures.py): pure, no mesh."""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.evaluate.episodes import JSON_FIELDS, STABLE_FIELDS
from services.evaluate.pictures import MapView, Panel, draw_panels
from services.evaluate.report import (
    PAPER_TABLE_I,
    label,
    paper_beside_markdown,
    paper_table,
    planners_in,
    table_i_markdown,
    write_report,
)

PAPER_TEX = Path(__file__).resolve().parents[2] / "data" / "paper" / "table_i.tex"
"""the paper's Table I, copied from its .tex source into the repository (a clean clone has no shared/)"""
NOW = dt.datetime(2026, 12, 12, 11, 22, 45)


def entry(ws: str, planner: str, rate: float, n: int = 50) -> dict:
    k = round(rate * n)
    return {"workspace": ws, "planner": planner, "episodes": n, "success_rate": k / n,
            "success_ci95": [max(0.0, k / n - 0.1), min(1.0, k / n + 0.1)], "spl": 0.5 * k / n,
            "mean_final_distance_m": 1.5, "collisions_per_episode": 0.0, "seed": 0, "step_limit": 50,
            "picture": None}


ENTRIES = [entry("apartment", p, r) for p, r in
           [("oracle", 1.0), ("random", 0.12), ("teacher", 0.44), ("student:mlp", 0.42), ("student:foreign", 0.3)]] + \
          [entry("office", p, r) for p, r in [("random", 0.06), ("teacher", 0.3), ("student:mlp", 0.28), ("oracle", 1.0)]]


def view() -> MapView:
    """A 6 x 4 m room (0.1 m cells) with a wall stub; goal at (5, 3)."""
    grid = np.zeros((40, 60), np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    grid[10:30, 30] = 1
    grid[35:39, 1:5] = 2
    return MapView(grid=grid, origin=(0.0, 0.0), resolution_m=0.1, goal=(5.0, 3.0), goal_radius_m=0.25, name="room")


def path(x0: float, y0: float, reach: bool) -> np.ndarray:
    end = (5.0, 3.0) if reach else (2.0, 3.5)
    t = np.linspace(0, 1, 8)[:, None]
    xy = (1 - t) * np.array([x0, y0]) + t * np.array(end)
    return np.column_stack([xy, np.zeros(len(xy))])


def trajectories() -> dict:
    out = {}
    for ws in ("apartment", "office"):
        for p in ("random", "teacher", "student:mlp", "oracle"):
            out[(ws, p)] = [path(1.0, 1.0 + 0.5 * i, p != "random") for i in range(3)]
    return out


def test_paper_table_is_parsed_from_the_tex_and_equals_the_constant():
    assert paper_table(PAPER_TEX.read_text()) == PAPER_TABLE_I


def test_paper_table_reads_the_rows_of_the_tabular_after_its_label():
    tex = r"""\begin{table}\caption{x}\label{tab:goal_achievement_rates}
\begin{tabular}{|l|r|r|r|}
\hline
\textbf{Workspace ID} & \textbf{Random (\%)} & \textbf{NNQL (\%)} & \textbf{MLP (\%)} \\
\hline
A-1 & 1.50 & 20.00 & 30.25 \\
\hline
\end{tabular}"""
    assert paper_table(tex) == {"A-1": {"random": 1.5, "teacher": 20.0, "student:mlp": 30.25}}
    with pytest.raises(ValueError):
        paper_table("no table here")


def test_planners_come_in_table_i_order_then_as_scored():
    assert planners_in(ENTRIES) == ["random", "teacher", "student:mlp", "oracle", "student:foreign"]
    assert [label(p) for p in planners_in(ENTRIES)] == ["Random", "NNQL teacher", "MLP student", "Oracle", "student foreign"]


def test_table_i_has_a_row_per_workspace_and_a_column_per_planner():
    md = table_i_markdown(ENTRIES).splitlines()
    assert md[0] == ("| workspace | Random (%) | NNQL teacher (%) | MLP student (%) | Oracle (%) | student foreign (%) "
                     "| episodes |")
    rows = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[2:-1]] for ln in md[2:]}
    assert set(rows) == {"apartment", "office"}
    assert rows["apartment"][:4] == ["12.0 [2.0, 22.0]", "44.0 [34.0, 54.0]", "42.0 [32.0, 52.0]", "100.0 [90.0, 100.0]"]
    assert rows["office"][4] == "–"  # the foreign student was not scored on office
    assert rows["office"][5] == "50"


def test_the_paper_table_stands_beside_ours_row_by_row():
    md = paper_beside_markdown(ENTRIES).splitlines()
    assert len(md) == 2 + 3
    assert "00800-TEEsavR23oF" in md[2] and "10.20" in md[2] and "44.21" in md[2] and "apartment" in md[2]
    assert "12.0 [2.0, 22.0]" in md[2]
    assert "00802-wcojb4TFT3" in md[4] and "54.11" in md[4]  # the third row: no workspace of ours beside it


def test_write_report_writes_json_markdown_pictures_curves_and_links_latest(tmp_path):
    curve = tmp_path / "data" / "runs" / "apartment__nnql__0__1" / "curve.png"
    draw_panels(curve, view(), [[Panel(path(1, 1, True))]])
    gone = tmp_path / "data" / "runs" / "apartment__student_mlp__0__2" / "curve.png"
    maps = {"apartment": view(), "office": view()}
    run = write_report(tmp_path / "runs", ENTRIES, maps=maps, trajectories=trajectories(), curves=[curve, gone],
                       stages=[("mesh up", 3.2, "router, sim"), ("report", 1.0, "")],
                       about={"profile": "quick", "seed": 0}, now=NOW)
    assert run == tmp_path / "runs" / "2026-12-12_11-22-45"
    data = json.loads((run / "report.json").read_text())
    assert isinstance(data, list) and len(data) == len(ENTRIES)
    for e in data:
        assert list(e) == list(JSON_FIELDS) and set(STABLE_FIELDS) <= set(e)
    assert {(e["workspace"], e["planner"]) for e in data} == {(e["workspace"], e["planner"]) for e in ENTRIES}
    md = (run / "report.md").read_text()
    for needle in ("## Table I (ours)", "Our workspaces, not HM3D", "00801-HaxA7YrQdEC", "![apartment](trajectories_apartment.png)",
                   "![apartment__nnql__0__1](curves/apartment__nnql__0__1.png)", f"missing: `{gone}`", "| mesh up | 3.2 |",
                   "profile quick"):
        assert needle in md, needle
    assert (run / "curves" / "apartment__nnql__0__1.png").is_file()
    for ws in ("apartment", "office"):
        img = cv2.imread(str(run / f"trajectories_{ws}.png"))
        assert img is not None and img.shape[1] > img.shape[0]  # 4 planners side by side, 3 starts
    latest = tmp_path / "runs" / "latest"
    assert latest.is_symlink() and os.readlink(latest) == run.name and latest.resolve() == run.resolve()


def test_a_second_report_in_the_same_second_gets_its_own_folder_and_becomes_latest(tmp_path):
    first = write_report(tmp_path, ENTRIES[:2], now=NOW)
    second = write_report(tmp_path, ENTRIES[2:], now=NOW)
    assert first != second and second.name == first.name + "-2"
    assert (tmp_path / "latest").resolve() == second.resolve()
    assert len(json.loads((first / "report.json").read_text())) == 2  # the first is left as it was


def test_trajectory_picture_has_a_red_start_a_blue_path_and_a_green_goal(tmp_path):
    out = draw_panels(tmp_path / "p.png", view(), [[Panel(path(1.0, 1.0, True), "teacher"), Panel(path(1.0, 2.0, False))]])
    bgr = cv2.imread(str(out)).astype(int)
    b, g, r = bgr[..., 0], bgr[..., 1], bgr[..., 2]
    assert ((r > 200) & (g < 60) & (b < 60)).sum() > 20, "red start"
    assert ((b > 200) & (r < 60) & (g < 60)).sum() > 50, "blue path"
    assert ((g > 100) & (r < 150) & (b < 150) & (g > r + 40)).sum() > 20, "green goal"
    assert ((r < 90) & (g < 90) & (b < 90)).sum() > 100, "walls"


def test_map_view_reads_an_info_reply():
    from protocol.common import NDArray
    from protocol.sim import InfoReply

    v = view()
    info = InfoReply(workspace="room", kind="builtin", source="test", resolution_m=0.1, origin=(-1.0, 2.0), grid=NDArray.of(v.grid),
                     goal=(5.0, 3.0), goal_radius_m=0.25, start_distance_m=(1.0, 5.0), free_bbox=(0.1, 0.1, 5.9, 3.9),
                     robot_radius_m=0.18, step_m=0.5, eval_step_limit=50, train_step_limit=4, local_map_radius_m=2.5)
    m = MapView.from_info(info)
    assert m.extent == (-1.0, 5.0, 2.0, 6.0) and m.name == "room" and (m.grid == v.grid).all()
    with pytest.raises(ValueError):
        MapView.from_info(info.model_copy(update={"grid": None}))


def test_other_robots_get_a_table_each_and_stay_out_of_table_i(tmp_path):
    holo = [{**entry("apartment", p, r), "robot": "small_holonomic", "starts_redrawn": 0}
            for p, r in (("random", 0.1), ("teacher", 0.04), ("student:mlp", 1.0), ("oracle", 1.0))]
    run = write_report(tmp_path, ENTRIES + holo)
    md = (run / "report.md").read_text()
    table_i = md.split("## Table I (ours): goal achievement rate")[1].split("##")[0]
    assert "| 4.0 [0.0, 14.0]" not in table_i  # the teacher's 4 % on the other robot is not Table I's
    other = md.split("### small_holonomic")[1]
    assert "| apartment |" in other and "| 4.0 [0.0, 14.0]" in other and "Starts drawn again: apartment 0." in other
    assert len(json.loads((run / "report.json").read_text())) == len(ENTRIES) + len(holo)
