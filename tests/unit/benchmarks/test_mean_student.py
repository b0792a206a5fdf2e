"""The mean of student seeds (benchmarks/experiments/mean_student.py) acts on the mean of their probabilities."""

from __future__ import annotations

import numpy as np
import torch

from benchmarks.experiments.mean_student import MeanOfStudents
from services.student.mlp import build_mlp, canonical_probs, input_dim


def test_the_mean_student_gives_the_mean_of_its_members_probabilities():
    torch.manual_seed(0)
    members = [build_mlp(8, hidden=(16,)) for _ in range(3)]
    x = np.random.default_rng(0).random((5, 8)).astype(np.float32)
    want = np.mean([canonical_probs(m, x) for m in members], axis=0)
    np.testing.assert_allclose(canonical_probs(MeanOfStudents(members), x), want, rtol=1e-5, atol=1e-7)


def test_the_mean_student_takes_its_members_input():
    assert input_dim(MeanOfStudents([build_mlp(8, hidden=(16,)), build_mlp(8, hidden=(16,))])) == 8
