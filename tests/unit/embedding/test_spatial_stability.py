"""Spatial stability of the LMD canonical axis (services/embedding/invariance.py).

Synthetic maps whose canonical axis is known: a disk half red, a quarter blue, a quarter green,
the red half centred on a world direction ``A(x, y)`` chosen by the test. The hue entropy of
the forward window is least when the window looks at the red half, so ``psi + phi = A(x, y)`` (to a degree or
two), and how much the axis moves with a move of ``d`` follows from ``A``.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.embedding import lmd
from services.embedding.invariance import (
    axis_stability,
    measure_spatial_stability,
    move_key,
    sample_moves,
)

S = 51
C = (S - 1) / 2
_rows, _cols = np.mgrid[0:S, 0:S]
_FWD = (C - _rows).ravel()
_LEFT = (C - _cols).ravel()
_THETA = np.degrees(np.arctan2(_LEFT, _FWD))  # robot-frame angle of each pixel, CCW from the heading
_DISK = np.hypot(_FWD, _LEFT) <= C + 0.5


def _half_disk_render(axis_fn):
    """A render callable: at (x, y, psi) the red half-disk is centred on world direction axis_fn(x, y)."""
    def render(poses, kind, *, size, noise=False, seed=0):
        assert kind == "local_map" and size == S
        poses = np.asarray(poses, dtype=np.float64)
        out = np.zeros((len(poses), S * S, 3), np.uint8)
        for k, (x, y, psi) in enumerate(poses):
            rel = (_THETA - (axis_fn(x, y) - psi) + 180.0) % 360.0 - 180.0  # angle from the red centre
            red = _DISK & (np.abs(rel) < 90.0)
            out[k, red] = (220, 40, 40)
            out[k, _DISK & ~red & (rel > 0)] = (40, 40, 220)
            out[k, _DISK & ~red & (rel < 0)] = (40, 200, 40)
        return out.reshape(len(poses), S, S, 3)
    return render


def _everywhere(x, y):
    return np.ones(np.shape(x), bool)


def _places(n, seed=0):
    return np.random.default_rng(seed).uniform(-3.0, 3.0, (n, 2))


def test_the_synthetic_map_has_the_axis_it_was_built_with():
    render = _half_disk_render(lambda x, y: 40.0)
    psi = np.array([0.0, 17.0, 123.0, 250.0])
    poses = np.column_stack([np.zeros(4), np.zeros(4), psi])
    phi = lmd.find_phi(render(poses, "local_map", size=S), lmd.DEFAULT_REGION)
    err = (psi + phi - 40.0 + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(err) <= 2.0), err


def test_a_constant_axis_is_perfectly_stable():
    r = measure_spatial_stability(_half_disk_render(lambda x, y: 40.0), _everywhere, _places(60), False, seed=1)
    for d in (0.25, 0.5):
        k = move_key(d)
        assert r[f"{k}_pairs"] == 60
        assert r[f"{k}_within_15"] == 1.0
        assert r[f"{k}_median_deg"] <= 2.0
    assert set(r) >= {"move_0_25_within_15", "move_0_25_median_deg", "move_0_5_within_15"}


def test_an_axis_that_turns_with_x_gives_the_predicted_fractions():
    # A = 48 deg/m * x: a move of d at direction theta turns the axis by 48 d cos(theta).
    # d = 0.25: at most 12 deg, always within 15; d = 0.5: within iff |cos theta| <= 0.625,
    # probability 1 - (2/pi) acos(0.625) = 0.430; medians 48 d cos(45 deg) = 8.5 and 17.0 deg.
    k = 48.0
    r = measure_spatial_stability(_half_disk_render(lambda x, y: k * x), _everywhere, _places(400), False, seed=2)
    assert r["move_0_25_within_15"] == 1.0
    assert r["move_0_25_median_deg"] == pytest.approx(k * 0.25 * np.sqrt(0.5), abs=1.5)
    assert r["move_0_5_within_15"] == pytest.approx(1.0 - 2.0 / np.pi * np.arccos(0.625), abs=0.07)
    assert r["move_0_5_median_deg"] == pytest.approx(k * 0.5 * np.sqrt(0.5), abs=1.5)


def test_the_same_heading_option_scores_the_same_field():
    r = measure_spatial_stability(_half_disk_render(lambda x, y: 48.0 * x), _everywhere, _places(200), False,
                                  seed=3, same_heading=True)
    assert r["move_0_25_within_15"] == 1.0


def test_moves_end_and_pass_where_the_robot_fits():
    fits = lambda x, y: np.asarray(x) < 0.0  # noqa: E731  (a wall along x = 0)
    places = np.column_stack([np.linspace(-0.6, -0.01, 50), np.zeros(50)])
    idx, dest = sample_moves(fits, places, 0.5, np.random.default_rng(0))
    assert len(idx) == len(places)  # half the directions go away from the wall
    assert np.all(dest[:, 0] < 0.0)
    assert np.allclose(np.hypot(*(dest - places[idx]).T), 0.5)
    # a place boxed in on every side has no move and is skipped
    idx, _ = sample_moves(lambda x, y: np.hypot(x, y) < 0.1, np.zeros((3, 2)), 0.25, np.random.default_rng(0))
    assert len(idx) == 0


def test_axis_stability_scores_circularly():
    r = axis_stability(np.array([359.0, 10.0, 100.0, 0.0]), np.array([5.0, 30.0, 100.0, 180.0]))
    assert r["within"] == 0.5
    assert r["median_deg"] == pytest.approx(13.0)
    assert r["pairs"] == 4
    assert axis_stability(np.zeros(0), np.zeros(0))["pairs"] == 0
