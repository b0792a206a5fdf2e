"""Merging samples of one place (services/distill/merge.py): descriptors at or above the cosine
threshold become one sample with the mean target, the union of the safe masks and a member count."""

from __future__ import annotations

import numpy as np

from services.distill.merge import DEFAULT_THRESHOLD, merge


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _rows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = rng.random((n, 13)).astype(np.float32)
    return t / t.sum(axis=1, keepdims=True), rng.random((n, 13)) < 0.5


def test_identical_descriptors_merge_into_one_sample_averaging_targets_and_counting_members():
    d = np.abs(np.random.default_rng(0).normal(size=50)).astype(np.float32)
    target, safe = _rows(3, 1)
    m = merge(np.stack([d, d, d]), target, safe)
    assert len(m.merged) == 1 and m.merged.tolist() == [3]
    np.testing.assert_allclose(m.target[0], target.astype(np.float64).mean(axis=0), rtol=1e-6)
    np.testing.assert_array_equal(m.lmd[0], d)
    assert m.members.tolist() == [0, 0, 0]


def test_descriptors_below_the_cosine_threshold_stay_apart_and_those_at_or_above_it_merge():
    rng = np.random.default_rng(2)
    u = _unit(np.abs(rng.normal(size=50)))
    w = rng.normal(size=50)
    w = _unit(w - (w @ u) * u)  # orthogonal to u

    def at(cos: float) -> np.ndarray:
        return (cos * u + np.sqrt(1.0 - cos * cos) * w).astype(np.float32)

    target, safe = _rows(2, 3)
    below = DEFAULT_THRESHOLD - 0.01
    above = min(1.0, DEFAULT_THRESHOLD + 0.005)
    assert merge(np.stack([u.astype(np.float32), at(below)]), target, safe).merged.tolist() == [1, 1]
    assert merge(np.stack([u.astype(np.float32), at(above)]), target, safe).merged.tolist() == [2]
    # the threshold is a parameter: the same pair apart at a stricter one
    assert merge(np.stack([u.astype(np.float32), at(above)]), target, safe, threshold=0.9999).merged.tolist() == [1, 1]


def _clustered(n: int, seed: int, places: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Descriptors of ``places`` places (one-hot-like RRE over 5 cells), each seen with a little noise."""
    rng = np.random.default_rng(seed)
    base = np.zeros((places, 50), np.float32)
    for p in range(places):
        base[p, rng.choice(50, 5, replace=False)] = 1.0 / np.arange(1, 6)
    which = rng.integers(0, places, n)
    lmd = base[which] + rng.normal(0, 0.01, (n, 50)).astype(np.float32) * (rng.random((n, 1)) < 0.5)
    target, safe = _rows(n, seed + 1)
    return lmd.astype(np.float32), target, safe


def test_merging_is_deterministic_for_the_same_samples_in_the_same_order():
    lmd, target, safe = _clustered(300, 4)
    a, b = merge(lmd, target, safe), merge(lmd.copy(), target.copy(), safe.copy())
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_a_merged_sample_keeps_its_first_members_descriptor():
    lmd, target, safe = _clustered(300, 5)
    m = merge(lmd, target, safe)
    first = [int(np.flatnonzero(m.members == g)[0]) for g in range(len(m.merged))]
    assert first == sorted(first)  # merged samples come in the order their first member came
    np.testing.assert_array_equal(m.lmd, lmd[first])


def test_the_merged_safe_mask_is_the_union_of_its_members_masks():
    lmd, target, safe = _clustered(300, 6)
    m = merge(lmd, target, safe)
    assert len(m.merged) < 300  # something merged
    for g in range(len(m.merged)):
        np.testing.assert_array_equal(m.safe[g], safe[m.members == g].any(axis=0), err_msg=f"merged sample {g}")


def test_the_merged_target_is_the_mean_of_its_members_targets():
    lmd, target, safe = _clustered(300, 7)
    m = merge(lmd, target, safe)
    for g in range(len(m.merged)):
        np.testing.assert_allclose(m.target[g], target[m.members == g].astype(np.float64).mean(axis=0), rtol=1e-5, atol=1e-7)


def test_the_merged_counts_sum_to_the_raw_count():
    lmd, target, safe = _clustered(300, 8)
    m = merge(lmd, target, safe)
    assert int(m.merged.sum()) == 300
    np.testing.assert_array_equal(m.merged, np.bincount(m.members, minlength=len(m.merged)))


def test_merging_nothing_gives_nothing():
    m = merge(np.zeros((0, 50), np.float32), np.zeros((0, 13), np.float32), np.zeros((0, 13), bool))
    assert len(m.merged) == 0 and m.lmd.shape == (0, 50) and m.target.shape == (0, 13)
