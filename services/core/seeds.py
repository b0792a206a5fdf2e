"""Simulator seeds of the episodes a trainer starts, kept apart from the seeds tests use.

The simulator draws episode ``k`` of ``reset(seed)`` from ``SeedSequence([seed, k])`` alone, so a
trainer that reset with seed 0 started its first episodes exactly at the test starts of
``lmdpgn eval --seed 0``. Every trainer (teacher, transfer module, PPO) and the demo's choice of
student therefore draw from seeds at and above ``TRAINING``, which no test seed reaches in
practice (tests use 0, 1, 2, ...).
"""

from __future__ import annotations

ROUND_STRIDE = 1_000_003
"""simulator seeds between two trainer seeds' rounds (a prime, so rounds of nearby seeds differ)"""
TRAINING = 2**40
"""first simulator seed of training episodes"""
SELECTION = 2**41
"""first simulator seed of the starts on which the demo chooses among student seeds"""
_SEEDS = 2**63
"""simulator seeds are 0 .. 2^63 - 1 (protocol/limits.py)"""


def training_reset_seed(seed: int, round_index: int) -> int:
    """The simulator seed of round ``round_index`` of a trainer run with ``seed``."""
    return (TRAINING + int(seed) * ROUND_STRIDE + int(round_index)) % _SEEDS


def selection_seed(train_seed: int) -> int:
    """The simulator seed of the starts that choose the served student of a demo run with ``train_seed``."""
    return (SELECTION + int(train_seed)) % _SEEDS
