"""What the evaluator accepts as a planner's answer (services/evaluate/episodes.py ``action_problem``):
exactly one action, an integer in 0..12, per episode it asked about (protocol/evaluate.py)."""

from __future__ import annotations

import numpy as np
import pytest

from services.evaluate.episodes import PlannerFailed, RandomPlanner, action_problem
from services.mesh.runtime import NoReply

EPISODES = ["e-0", "e-1", "e-2"]


@pytest.mark.parametrize("actions", [[0, 6, 12], (1, 2, 3), [np.int64(4), np.int32(0), np.uint8(12)]])
def test_one_integer_action_in_0_to_12_per_episode_is_accepted(actions):
    assert action_problem(actions, EPISODES) is None


@pytest.mark.parametrize("actions,problem", [
    ([0, 1], "it answered 2 actions for the 3 episodes it was asked about (one action in 0..12 per episode)"),
    ([0, 1, 2, 3], "it answered 4 actions for the 3 episodes it was asked about (one action in 0..12 per episode)"),
    ([0, 13, 1], "it answered action 13 for episode e-1, outside 0..12"),
    ([-1, 0, 1], "it answered action -1 for episode e-0, outside 0..12"),
    ([0, 1, True], "it answered True for episode e-2, which is not an action (an integer in 0..12)"),
    ([0, 1.0, 2], "it answered 1.0 for episode e-1, which is not an action (an integer in 0..12)"),
    ({"a": 1}, "it answered dict instead of a list of actions"),
])
def test_any_other_answer_is_named_in_one_phrase(actions, problem):
    assert action_problem(actions, EPISODES) == problem


def test_a_planner_past_its_deadline_is_bad_planner_naming_the_deadline():
    planner = RandomPlanner()
    planner.timeout = 2.5
    failed = PlannerFailed.of(planner, 7, 50, NoReply("no reply within 2.5 s", reason="timeout"))
    assert failed.code == "bad_planner"
    assert str(failed) == ("planner random on its key at step 8 of 50: it did not answer within its deadline of 2.5 s "
                           "(ScoreRequest.planner_timeout_s, at most 60 s)")


def test_a_planner_nothing_serves_is_not_ready():
    failed = PlannerFailed.of(RandomPlanner(), 0, 50, NoReply("nothing serves x", reason="unmatched"))
    assert failed.code == "not_ready" and str(failed).startswith("planner random stopped answering on its key after 0 of 50")
