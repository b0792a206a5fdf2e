"""Reciprocal-rank embedding (services.core.rre.py; docs/design.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.core.rre import fold_to_cells, ranks, rre


def test_worked_example_with_a_tie():
    p = np.array([[0.1, 0.5, 0.2, 0.2]])
    np.testing.assert_array_equal(ranks(p), [[4, 1, 2, 3]])  # the tie goes to the lower index
    v = rre(p, 3)
    expected = np.array([0.0, 1.0, 1 / 2, 1 / 3]) / (1 + 1 / 2 + 1 / 3)
    np.testing.assert_allclose(v[0], expected, rtol=1e-6)
    assert v.dtype == np.float32


def test_k_clipped_and_checked():
    p = np.random.default_rng(0).random((5, 7))
    np.testing.assert_allclose(rre(p, 100), rre(p, 7))
    assert (rre(p, 7) > 0).all()
    with pytest.raises(ValueError):
        rre(p, 0)
    with pytest.raises(ValueError):
        rre(p[0], 3)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 40)), elements=st.floats(-20, 20)),
       st.integers(1, 50))
def test_properties(logits, k):
    v = rre(logits, k)
    kk = min(k, logits.shape[1])
    np.testing.assert_allclose(v.sum(axis=1), 1.0, rtol=1e-5)
    assert np.all((v > 0).sum(axis=1) == kk)
    # only the order matters: a monotone map of the scores gives the same embedding
    np.testing.assert_array_equal(v, rre(logits * 4.0, k))  # exact in binary floating point
    # a more probable class never gets less weight
    r = ranks(logits)
    for row_v, row_r in zip(v, r):
        order = np.argsort(row_r)
        assert np.all(np.diff(row_v[order]) <= 1e-9)


def test_fold_to_cells_sums_the_headings_of_a_cell():
    v = np.zeros((3, 600))
    v[0, 5] = 1.0  # cell 0
    v[0, 12 * 7 + 3] = 3.0  # cell 7
    v[1, :] = 1.0
    out = fold_to_cells(v)
    assert out.shape == (3, 50)
    np.testing.assert_allclose(out[0, [0, 7]], [0.25, 0.75])
    np.testing.assert_allclose(out[1], np.full(50, 1 / 50))
    np.testing.assert_array_equal(out[2], 0.0)  # an all-zero row stays zero
    np.testing.assert_allclose(fold_to_cells(v[0]), out[0])
    with pytest.raises(ValueError):
        fold_to_cells(np.zeros(601))
