"""Training episodes never start where test episodes do (services/core/seeds.py)."""

from services.core import seeds


def test_a_trainer_run_with_seed_0_resets_no_small_test_seed():
    used = {seeds.training_reset_seed(0, r) for r in range(10_000)}
    assert min(used) >= seeds.TRAINING
    assert not used & set(range(10_000))


def test_rounds_of_one_trainer_seed_are_distinct_and_consecutive():
    assert [seeds.training_reset_seed(3, r) for r in range(3)] == [seeds.training_reset_seed(3, 0) + r for r in range(3)]


def test_every_training_seed_is_a_valid_simulator_seed():
    for s in (0, 1, 2**62, 2**63 - 1):
        assert 0 <= seeds.training_reset_seed(s, 10**6) < 2**63
        assert 0 <= seeds.selection_seed(s) < 2**63


def test_selection_starts_are_neither_test_nor_training_starts_of_small_seeds():
    training = {seeds.training_reset_seed(s, r) for s in range(3) for r in range(1000)}
    chosen = {seeds.selection_seed(s) for s in range(3)}
    assert not chosen & training and min(chosen) >= seeds.SELECTION
