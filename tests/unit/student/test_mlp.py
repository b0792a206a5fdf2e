"""The student's network and its answer (services/student/mlp.py): the KL loss, ``act`` (mask,
renormalise, argmax, or a draw at a temperature)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.student.mlp import act, kl_loss

# -- KL loss ---------------------------------------------------------------------------------------

def _targets() -> torch.Tensor:
    t = torch.tensor([[0.5, 0.25, 0.25] + [0.0] * 10,
                      [1.0] + [0.0] * 12,
                      [1.0 / 13] * 13,
                      [0.0, 0.1, 0.0, 0.2, 0.0, 0.3, 0.0, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0]])
    return t


def test_kl_loss_is_zero_for_a_student_equal_to_its_target():
    t = _targets()
    logits = torch.where(t > 0, torch.log(t.clamp_min(1e-30)), torch.full_like(t, -1e4))  # zeros: a vanishing probability
    assert float(kl_loss(logits, t)) == pytest.approx(0.0, abs=1e-6)
    assert float(kl_loss(logits + 3.0, t)) == pytest.approx(0.0, abs=1e-6)  # softmax ignores a constant


def test_kl_loss_is_zero_for_logits_that_are_exactly_log_target_with_its_zeros():
    t = _targets()
    assert float(kl_loss(torch.log(t), t)) == pytest.approx(0.0, abs=1e-6)


def test_kl_loss_is_positive_for_a_student_other_than_its_target():
    t = _targets()
    logits = torch.log(t.clamp_min(1e-30))
    other = torch.roll(logits, 1, dims=1)
    assert float(kl_loss(other, t)) > 0.01
    assert float(kl_loss(torch.zeros_like(t), t)) > 0.01
    per_row = [float(kl_loss(torch.zeros(1, 13), t[i:i + 1])) for i in range(len(t))]
    assert per_row[2] == pytest.approx(0.0, abs=1e-6) and min(per_row[:2] + per_row[3:]) > 0.01


def test_kl_loss_weighs_rows_by_their_weight():
    t = _targets()
    logits = torch.zeros_like(t)
    rows = torch.stack([kl_loss(logits[i:i + 1], t[i:i + 1]) for i in range(len(t))])
    w = torch.tensor([1.0, 0.0, 2.0, 3.0])
    assert float(kl_loss(logits, t, w)) == pytest.approx(float((rows * w).sum() / w.sum()), rel=1e-6)


# -- act -------------------------------------------------------------------------------------------

def test_act_never_picks_an_unsafe_action():
    p = np.full((1, 13), 0.01)
    p[0, 5] = 0.9
    safe = np.ones((1, 13), bool)
    safe[0, 5] = False
    actions, probs = act(p, safe)
    assert actions.tolist() == [int(np.argmax(np.where(safe[0], p[0], -1)))] and actions[0] != 5
    assert probs[0, 5] == 0.0


def test_act_renormalises_the_probabilities_over_the_safe_actions():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(13), 20)
    safe = rng.random((20, 13)) < 0.5
    safe[:, 3] = True
    _, probs = act(p, safe)
    assert probs.dtype == np.float32
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-6)
    assert (probs[~safe] == 0).all()
    np.testing.assert_allclose(probs, np.where(safe, p, 0) / np.where(safe, p, 0).sum(axis=1, keepdims=True), rtol=1e-6)


def test_act_breaks_ties_towards_the_lowest_index():
    p = np.zeros((2, 13))
    p[0, [4, 9, 2]] = 1 / 3
    p[1, [11, 7]] = 0.5
    safe = np.ones((2, 13), bool)
    safe[0, 2] = False
    actions, _ = act(p, safe)
    assert actions.tolist() == [4, 7]


def test_act_answers_0_and_zero_probabilities_for_a_row_with_no_safe_action():
    p = np.random.default_rng(1).dirichlet(np.ones(13), 2)
    safe = np.zeros((2, 13), bool)
    safe[1, 6] = True
    actions, probs = act(p, safe)
    assert actions.tolist() == [0, 6]
    assert (probs[0] == 0).all() and probs[1, 6] == pytest.approx(1.0)


def test_act_answers_the_only_safe_action_even_when_the_student_gives_it_no_probability():
    p = np.zeros((1, 13))
    p[0, 1] = 1.0
    safe = np.zeros((1, 13), bool)
    safe[0, 8] = True
    actions, _ = act(p, safe)
    assert actions.tolist() == [8]


def test_a_drawing_act_picks_the_first_action_whose_cumulative_weight_exceeds_the_draw():
    p = np.zeros((4, 13))
    p[:, [2, 5, 9]] = [0.2, 0.3, 0.5]
    safe = np.ones((4, 13), bool)
    actions, _ = act(p, safe, temperature=1.0, draws=np.array([0.0, 0.19, 0.21, 0.99]))
    assert actions.tolist() == [2, 2, 5, 9]


def test_a_drawing_act_sharpens_by_the_temperature():
    p = np.zeros((1, 13))
    p[0, [3, 4]] = [0.4, 0.6]  # at T = 0.5 the weights are 0.16 : 0.36, so action 3 up to 0.16 / 0.52
    safe = np.ones((1, 13), bool)
    assert act(p, safe, 0.5, np.array([0.30]))[0].tolist() == [3]
    assert act(p, safe, 0.5, np.array([0.31]))[0].tolist() == [4]


def test_a_drawing_act_never_draws_an_unsafe_action_and_reaches_every_safe_one():
    rng = np.random.default_rng(3)
    p = np.tile(rng.dirichlet(np.ones(13)), (2000, 1))
    safe = np.tile(rng.random(13) < 0.5, (2000, 1))
    safe[:, 0] = True
    actions, _ = act(p, safe, 1.0, rng.random(2000))
    assert set(actions.tolist()) == set(np.flatnonzero(safe[0]).tolist())


def test_a_drawing_act_at_a_tiny_temperature_is_the_argmax_without_underflow():
    p = np.random.default_rng(4).dirichlet(np.ones(13), 50) * 1e-30
    safe = np.ones((50, 13), bool)
    actions, _ = act(p, safe, 1e-3, np.full(50, 0.999999))
    assert actions.tolist() == act(p, safe)[0].tolist()


def test_a_draw_of_almost_one_still_picks_a_safe_action():
    p = np.zeros((1, 13))
    p[0, [1, 6]] = 0.5
    safe = np.zeros((1, 13), bool)
    safe[0, [1, 6, 12]] = True  # 12 is safe but the student gives it nothing
    assert act(p, safe, 1.0, np.array([np.nextafter(1.0, 0.0)]))[0].tolist() == [6]


def test_a_drawing_act_needs_one_draw_per_row():
    with pytest.raises(ValueError, match="draws"):
        act(np.ones((2, 13)) / 13, np.ones((2, 13), bool), 1.0, np.array([0.5]))
