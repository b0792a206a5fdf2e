"""Success rate, Wilson interval, SPL and the summary (services.evaluate.metrics)."""

from __future__ import annotations

import math

import pytest

from services.evaluate import metrics


def test_wilson_interval_known_values():
    low, high = metrics.wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=5e-4) and high == pytest.approx(0.9433, abs=5e-4)
    low, high = metrics.wilson_interval(50, 100)
    assert low == pytest.approx(0.4038, abs=5e-4) and high == pytest.approx(0.5962, abs=5e-4)


def test_wilson_interval_stays_inside_0_1_at_the_extremes():
    low, high = metrics.wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=5e-4)
    low, high = metrics.wilson_interval(10, 10)
    assert low == pytest.approx(0.7225, abs=5e-4) and high == 1.0
    assert metrics.wilson_interval(0, 0) == (0.0, 1.0)


def test_wilson_interval_refuses_impossible_counts():
    with pytest.raises(ValueError):
        metrics.wilson_interval(11, 10)


def test_spl_examples():
    recs = [
        {"success": True, "shortest_path_m": 4.0, "path_length_m": 5.0},   # 0.8
        {"success": True, "shortest_path_m": 3.0, "path_length_m": 3.0},   # 1.0
        {"success": False, "shortest_path_m": 2.0, "path_length_m": 2.0},  # 0.0
        {"success": True, "shortest_path_m": 2.0, "path_length_m": 1.9},   # p < l (discretisation): 1.0
    ]
    assert metrics.spl(recs) == pytest.approx((0.8 + 1.0 + 0.0 + 1.0) / 4)


def test_spl_of_a_start_at_the_goal_is_its_success():
    assert metrics.spl_term(True, 0.0, 0.0) == 1.0
    assert metrics.spl_term(False, 0.0, 0.0) == 0.0


def test_summarise_reports_every_key():
    recs = [
        {"success": True, "shortest_path_m": 4.0, "path_length_m": 5.0, "final_distance_m": 0.1, "collisions": 0},
        {"success": False, "shortest_path_m": 3.0, "path_length_m": 9.0, "final_distance_m": 2.1, "collisions": 3},
    ]
    s = metrics.summarise(recs)
    assert set(s) == {"episodes", "success_rate", "success_ci95", "spl", "mean_final_distance_m",
                      "collisions_per_episode"}
    assert s["episodes"] == 2 and s["success_rate"] == 0.5
    assert s["success_ci95"] == list(metrics.wilson_interval(1, 2))
    assert s["spl"] == pytest.approx(0.4)
    assert s["mean_final_distance_m"] == pytest.approx(1.1)
    assert s["collisions_per_episode"] == pytest.approx(1.5)


def test_summarise_reads_objects_with_attributes_too():
    class Rec:
        success, shortest_path_m, path_length_m, final_distance_m, collisions = True, 1.0, 2.0, 0.2, 1

    assert metrics.summarise([Rec()])["spl"] == pytest.approx(0.5)


def test_summarise_of_no_episodes_is_empty_not_an_error():
    s = metrics.summarise([])
    assert s["episodes"] == 0 and math.isnan(s["success_rate"]) and s["success_ci95"] == [0.0, 1.0]
