"""Choosing the served student among seeds by closed-loop success (services/student/selection.py)."""

import pytest

from services.student import selection
from services.student.selection import Candidate


def _c(seed, success, spl=0.5):
    return Candidate(seed=seed, run_name=f"run{seed}", success_rate=success, spl=spl, path=f"/x/student-mlp.seed-{seed}.pt")


def test_the_seeds_of_a_train_seed_are_its_own_block_of_a_hundred():
    assert selection.candidate_seeds(0, 3) == [0, 1, 2]
    assert selection.candidate_seeds(2, 3) == [200, 201, 202]


@pytest.mark.parametrize("n", [0, selection.MAX_CANDIDATES + 1])
def test_a_number_of_candidates_outside_the_range_is_refused(n):
    with pytest.raises(ValueError, match="candidates"):
        selection.candidate_seeds(0, n)


def test_the_highest_success_wins():
    assert selection.best([_c(0, 0.9), _c(1, 0.97), _c(2, 0.95)]).seed == 1


def test_equal_success_goes_to_the_higher_spl():
    assert selection.best([_c(0, 0.97, 0.70), _c(1, 0.97, 0.75)]).seed == 1


def test_a_full_tie_goes_to_the_earliest_seed():
    assert selection.best([_c(0, 0.97), _c(1, 0.97), _c(2, 0.97)]).seed == 0


def test_the_record_names_the_chosen_run_and_every_candidate(tmp_path):
    student = tmp_path / "student-mlp.pt"
    tried = [_c(0, 0.9), _c(1, 0.97)]
    path = selection.write_record(student, tried, tried[1], selection_seed=123, episodes=200)
    assert path == tmp_path / "student-mlp.selection.json"
    assert selection.chosen_run(student) == "run1"


def test_without_a_readable_record_no_run_counts_as_chosen(tmp_path):
    student = tmp_path / "student-mlp.pt"
    assert selection.chosen_run(student) is None
    selection.record_path(student).write_text("{not json")
    assert selection.chosen_run(student) is None


def test_a_candidate_is_kept_beside_the_student_under_its_seed(tmp_path):
    student = tmp_path / "student-mlp.pt"
    student.write_bytes(b"weights")
    kept = selection.copy_atomic(student, selection.candidate_path(student, 7))
    assert kept.name == "student-mlp.seed-7.pt" and kept.read_bytes() == b"weights"
