"""Reproducible draws for stochastic planners (services/core/draws.py)."""

import numpy as np

from services.core.draws import episode_draws


def test_a_draw_depends_on_the_episodes_seed_number_and_step_not_on_its_tag():
    a = episode_draws(["eval.student_mlp.111-0-5", "eval.student_mlp.111-0-5"], [3, 4])
    b = episode_draws(["eval.student_mlp.999-0-5", "other-0-5"], [3, 4])
    np.testing.assert_array_equal(a, b)
    assert a[0] != a[1]


def test_draws_do_not_depend_on_which_episodes_share_the_batch():
    ids = [f"t-7-{k}" for k in range(10)]
    whole = episode_draws(ids, [2] * 10)
    parts = np.concatenate([episode_draws(ids[:3], [2] * 3), episode_draws(ids[3:], [2] * 7)])
    np.testing.assert_array_equal(whole, parts)


def test_draws_differ_between_episodes_seeds_and_salts_and_lie_in_0_1():
    ids = [f"t-{s}-{k}" for s in range(3) for k in range(100)]
    d = episode_draws(ids, [0] * len(ids))
    assert len(set(d.tolist())) == len(d) and (d >= 0).all() and (d < 1).all()
    assert (episode_draws(ids, [0] * len(ids), salt=1) != d).all()


def test_an_id_without_a_seed_and_number_still_gets_a_stable_draw():
    assert episode_draws(["plain"], [1]).tolist() == episode_draws(["plain"], [1]).tolist()
    assert episode_draws(["a-b-c"], [1]).tolist() != episode_draws(["a-b-d"], [1]).tolist()
