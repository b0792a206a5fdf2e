"""What the demo takes as already done: a student only when its selection record chose it, and
artefacts only when made with the run's training seed (services/demo.py)."""

from __future__ import annotations

import os

import pytest

from services import demo
from services.student import selection
from services.student.mlp import build_mlp
from services.student.train import FORMAT, save_student

WS = "apartment"


@pytest.fixture
def ws(tmp_path):
    """A workspace folder with a data set and, written after it, a student of run ``run-b``."""
    w = demo.Workspace(WS, str(tmp_path))
    w.samples.parent.mkdir(parents=True)
    w.samples.write_bytes(b"npz")
    os.utime(w.samples, ns=(1, 1))  # older than anything written now
    save_student(w.student, build_mlp(8), {"format": FORMAT, "workspace": WS, "name": "mlp", "d_in": 8, "run_name": "run-b"})
    return w


def _record(w, chosen_run):
    tried = [selection.Candidate(seed=i, run_name=f"run-{c}", success_rate=0.9, spl=0.7, path=f"p{i}")
             for i, c in enumerate("ab")]
    chosen = next(c for c in tried if c.run_name == chosen_run)
    selection.write_record(w.student, tried, chosen, selection_seed=1, episodes=200)


def test_a_student_its_record_chose_is_reused(ws):
    _record(ws, "run-b")
    assert demo.student_run(ws) == "run-b"


def test_a_student_without_a_record_is_trained_again(ws):
    assert demo.student_run(ws) is None


def test_a_student_file_left_by_an_interrupted_choice_is_trained_again(ws):
    _record(ws, "run-a")  # the record chose another seed than the file on disk
    assert demo.student_run(ws) is None


def test_a_student_older_than_its_data_set_is_trained_again(ws):
    _record(ws, "run-b")
    os.utime(ws.student, ns=(0, 0))
    assert demo.student_run(ws) is None


def test_a_data_set_of_another_seed_is_stale(ws, monkeypatch):
    class Meta:
        meta = {"episodes": 1024, "lmd_model": "lmd-run", "seed": 0}

    monkeypatch.setattr(demo, "lmd_run", lambda w: "lmd-run")
    monkeypatch.setattr("services.distill.store.KdStore.open", classmethod(lambda cls, d, w: Meta()))
    ws.teacher.parent.mkdir(parents=True, exist_ok=True)
    ws.teacher.write_bytes(b"t")
    os.utime(ws.teacher, ns=(0, 0))
    profile = demo.PROFILES["default"]
    assert demo.kd_state(profile, ws, train_seed=0) == "fresh"
    assert demo.kd_state(profile, ws, train_seed=1) == "stale"


# -- the teacher ------------------------------------------------------------------------------------

@pytest.fixture
def teacher_ws(tmp_path, monkeypatch):
    """A workspace folder whose FPV classifier is run ``fpv-run`` (its file stood in for)."""
    from services.embedding import artefacts

    class Fpv:
        meta = {"run_name": "fpv-run"}

    monkeypatch.setattr(artefacts, "load_artefact", lambda *a, **k: Fpv)
    return demo.Workspace(WS, str(tmp_path))


def _save_teacher(w, planned: int | None = None, **config):
    """A finished teacher of the demo's config changed by ``config`` (None: absent), with ``planned``
    episodes (default: what that config gives the apartment)."""
    import dataclasses

    from services.sim.workspaces import load_workspace
    from services.teacher.nnql import NNQL
    from services.teacher.train import Config, planned_episodes

    saved = {**dataclasses.asdict(demo.teacher_config(demo.PROFILES["default"], w)), **config}
    saved = {k: v for k, v in saved.items() if v is not None}
    if planned is None:
        planned = planned_episodes(Config(**saved), load_workspace(WS).free_area_m2())
    NNQL().save(w.teacher, {"finished": True, "embedding_model": "fpv-run", "config": saved, "planned_episodes": planned})


def test_a_teacher_trained_with_the_demo_s_settings_is_reused(teacher_ws):
    _save_teacher(teacher_ws)
    assert demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_trained_in_another_data_folder_with_the_same_settings_is_reused(teacher_ws):
    _save_teacher(teacher_ws, data_dir="/elsewhere", checkpoint_s=5.0, threads=2)
    assert demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_whose_budget_gave_this_workspace_other_episodes_is_trained_again(teacher_ws):
    _save_teacher(teacher_ws, episodes_per_m2=100.0, min_episodes=1_000)
    assert not demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_under_another_cap_that_does_not_bind_here_is_reused(teacher_ws):
    _save_teacher(teacher_ws, max_episodes=40_000)  # the apartment's 47 m^2 take 11,776 episodes under either cap
    assert demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_saved_before_starts_near_the_goal_existed_is_reused_as_trained_with_none(teacher_ws):
    _save_teacher(teacher_ws, goal_share=None)  # absent from its config: it trained with none, the default
    assert demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_trained_with_starts_near_the_goal_is_trained_again(teacher_ws):
    _save_teacher(teacher_ws, goal_share=0.25)
    assert not demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


def test_a_teacher_of_another_seed_is_trained_again(teacher_ws):
    _save_teacher(teacher_ws, seed=1)
    assert not demo.teacher_matches(demo.PROFILES["default"], teacher_ws)


# -- the classifiers ----------------------------------------------------------------------------------

def _classifiers(monkeypatch, lmd_grid, *, seed=0):
    """load_artefact stood in for: a first-person classifier of the default profile on a 19.6 x 11.6 m
    box (cells of 1.96 x 2.32 m, as the house's) and a local-map one of ``lmd_grid``."""
    from services.embedding import artefacts
    from services.embedding.places import PlaceGrid

    profile = demo.PROFILES["default"]
    paper = PlaceGrid.from_bbox((0.0, 0.0, 19.6, 11.6))

    class Art:
        def __init__(self, meta, grid):
            self.meta, self.grid = meta, grid

    fpv = Art({"backbone": profile.fpv_backbone, "input_size": profile.fpv_size, "seed": seed}, paper)
    lmd = Art({"frame_bins": 12, "seed": seed}, lmd_grid(paper))
    monkeypatch.setattr(artefacts, "load_artefact", lambda path, ws, kind: fpv if kind == "fpv" else lmd)
    return profile


def test_an_lmd_of_the_cells_the_trainer_picks_is_reused(tmp_path, monkeypatch):
    from services.embedding.places import PlaceGrid

    profile = _classifiers(monkeypatch, lambda g: PlaceGrid(g.bbox, 20, 10))
    assert demo.embedding_matches(profile, demo.Workspace("house", str(tmp_path))) == (True, True)


def test_an_lmd_of_the_paper_cells_where_the_trainer_cuts_them_is_retrained_and_the_fpv_kept(tmp_path, monkeypatch):
    profile = _classifiers(monkeypatch, lambda g: g)
    assert demo.embedding_matches(profile, demo.Workspace("house", str(tmp_path))) == (True, False)
