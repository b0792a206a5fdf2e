"""How benchmarks/experiments/measure_failures.py names a failed episode: where it ended and how it moved."""

from __future__ import annotations

import numpy as np

from benchmarks.experiments.measure_failures import LOOP_STEPS, failure_kind


def _record(final_m: float, xy: np.ndarray) -> dict:
    return {"final_distance_m": final_m, "trajectory": [(x, y, 0.0) for x, y in xy]}


def test_a_failure_that_ends_within_a_metre_of_the_goal_is_near_however_it_moved():
    line = np.column_stack([np.arange(51) * 0.5, np.zeros(51)])
    assert failure_kind(_record(0.6, line)) == "near"


def test_a_far_failure_whose_last_steps_go_round_one_place_is_looping():
    t = np.arange(51) * 2.1
    circle = np.column_stack([5 + 0.5 * np.cos(t), 5 + 0.5 * np.sin(t)])
    assert failure_kind(_record(4.0, circle)) == "looping"


def test_a_far_failure_still_moving_along_is_wandering():
    line = np.column_stack([np.arange(51) * 0.5, np.zeros(51)])
    assert failure_kind(_record(4.0, line)) == "wandering"


def test_a_far_failure_shorter_than_the_loop_window_is_wandering():
    still = np.zeros((LOOP_STEPS - 1, 2))
    assert failure_kind(_record(4.0, still)) == "wandering"
