"""The invariant reference frame of local maps (services/embedding/lmd.py; docs/design.md §4).

Synthetic local maps only: a small painted world (rooms with flat floor colours, walls with a
colour per cell, a pillar) sampled around a pose without occlusion, in the simulator's
convention (robot at the centre pixel, heading up, left on the left, black = unknown).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.embedding import lmd
from services.embedding.invariance import agreement, circular_diff, measure_invariance

S = 51
C = (S - 1) / 2


def _world(seed: int = 0, n: int = 120) -> np.ndarray:
    """RGB image of a 12 x 12 m world at 0.1 m per pixel, row = y index."""
    rng = np.random.default_rng(seed)
    img = np.zeros((n, n, 3), np.uint8)
    h = n // 2
    floors = np.array([[200, 60, 60], [60, 160, 60], [70, 90, 200], [210, 190, 40]], np.uint8)
    for q, (r0, c0) in enumerate([(0, 0), (0, h), (h, 0), (h, h)]):
        img[r0:r0 + h, c0:c0 + h] = floors[q]
    wall = np.zeros((n, n), bool)
    wall[:2] = wall[-2:] = True
    wall[:, :2] = wall[:, -2:] = True
    wall[h - 1:h + 1, :] = True
    wall[:, h - 1:h + 1] = True
    wall[h - 1:h + 1, 20:32] = False  # doors
    wall[70:82, h - 1:h + 1] = False
    wall[30:38, 30:34] = True  # a pillar
    img[wall] = rng.integers(30, 255, (int(wall.sum()), 3))
    return img


WORLD = _world()


def _local_maps(poses: np.ndarray, world: np.ndarray = WORLD) -> np.ndarray:
    """Egocentric maps of poses (N, 3) = (x px, y px, psi deg) in the world image."""
    rows, cols = np.mgrid[0:S, 0:S]
    fwd = (C - rows).ravel()
    left = (C - cols).ravel()
    disk = np.hypot(fwd, left) <= C + 0.5
    out = np.zeros((len(poses), S * S, 3), np.uint8)
    for k, (x, y, psi) in enumerate(poses):
        p = np.radians(psi)
        wx = np.rint(x + np.cos(p) * fwd - np.sin(p) * left).astype(int)
        wy = np.rint(y + np.sin(p) * fwd + np.cos(p) * left).astype(int)
        ok = disk & (wx >= 0) & (wx < world.shape[1]) & (wy >= 0) & (wy < world.shape[0])
        out[k, ok] = world[wy[ok], wx[ok]]
    return out.reshape(len(poses), S, S, 3)


def _fake_render(poses, kind, *, size, noise=False, seed=0):
    """The data-set render callable over the synthetic world (poses in metres)."""
    assert kind == "local_map" and size == S
    p = np.asarray(poses, dtype=np.float64).copy()
    p[:, :2] *= 10.0
    return _local_maps(p)


def _places(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(15, 105, (n, 2))  # pixels of the world image


def _rotate_content_ccw(maps: np.ndarray, deg: float) -> np.ndarray:
    """Turn each picture's content counter-clockwise by ``deg`` (cv2's positive sense)."""
    m = cv2.getRotationMatrix2D((C, C), deg, 1.0)
    out = np.stack([cv2.warpAffine(x, m, (S, S), flags=cv2.INTER_NEAREST, borderValue=0) for x in maps])
    out[:, np.hypot(*(np.mgrid[0:S, 0:S] - C)) > C + 0.5] = 0
    return out


def test_exact_quarter_turn_shifts_phi_by_90_and_keeps_the_canonical_map():
    maps = _local_maps(np.c_[_places(20, 1), np.random.default_rng(2).uniform(0, 360, 20)])
    phi, canon = lmd.canonicalise(maps)
    turned = np.ascontiguousarray(np.rot90(maps, k=1, axes=(1, 2)))  # content turned CCW by 90
    phi2, canon2 = lmd.canonicalise(turned)
    d = circular_diff(phi2, phi + 90.0)
    assert np.all(np.abs(d) <= 1.0), d
    same = (canon == canon2).all(axis=3).mean(axis=(1, 2))
    assert np.all(same > 0.97), same


def test_content_turned_by_30_degrees_shifts_phi_by_30():
    maps = _local_maps(np.c_[_places(40, 3), np.random.default_rng(4).uniform(0, 360, 40)])
    phi, canon = lmd.canonicalise(maps)
    phi2, canon2 = lmd.canonicalise(_rotate_content_ccw(maps, 30.0))
    d = np.abs(circular_diff(phi2, phi + 30.0))
    assert np.mean(d <= 10.0) >= 0.9, d
    # the same canonical map up to resampling, where phi agrees
    ok = d <= 5.0
    known = canon.any(axis=3) & canon2.any(axis=3)
    same = ((canon == canon2).all(axis=3) & known).sum(axis=(1, 2)) / np.maximum(known.sum(axis=(1, 2)), 1)
    assert np.median(same[ok]) > 0.8, same[ok]
    # sign convention: rotate_frame(m, -a) turns the content counter-clockwise by a
    again = lmd.rotate_frame(maps, -30.0)
    np.testing.assert_allclose(lmd.find_phi(again), lmd.find_phi(_rotate_content_ccw(maps, 30.0)), atol=6.0)


def test_robot_turns_give_one_canonical_direction():
    """psi + phi is the world direction of the canonical axis, whatever the heading."""
    r = measure_invariance(_fake_render, _places(30, 5) / 10.0, False, seed=0)
    assert r["places"] == 30 and r["noise"] is False
    assert r["agree_rate"] >= 0.8, r
    assert r["mean_abs_phi_error_deg"] < 5.0, r


def test_agreement_metric():
    psi = np.array([[0.0, 30.0, 60.0], [0.0, 30.0, 60.0]])
    phi = np.array([[10.0, -20.0, -50.0], [10.0, -20.0, 100.0]])  # psi + phi = 10 | 10, 10, 160
    r = agreement(psi, phi)
    assert r["agree_rate"] == 0.5
    assert r["within_tol_rate"] == pytest.approx(5 / 6)


def test_entropy_of_the_forward_half_disk():
    """Two flat colours, left and right: the box half-disk facing one of them has H = 0."""
    m = np.zeros((1, S, S, 3), np.uint8)
    m[0, :, :25] = (200, 40, 40)  # left of the robot (hue 0)
    m[0, :, 26:] = (40, 40, 200)  # right (hue 170)
    m[0, :, 25] = (200, 40, 40)
    m[0][np.hypot(*(np.mgrid[0:S, 0:S] - C)) > C + 0.5] = 0
    box = lmd.ReferenceRegion(sector_deg=180.0, window="box", alpha=0.0)
    H, K = lmd.entropy_profile(m, box)
    assert H.shape == (1, 360)
    assert H[0, 90] == pytest.approx(0.0, abs=1e-9)  # facing left: all red
    assert H[0, 0] == pytest.approx(1.0, abs=0.05)  # facing ahead: half red, half blue
    # the default (cardioid) finds the side with more of one colour: make red the larger part
    m2 = m.copy()
    m2[0, :, 26:34][m[0, :, 26:34].any(axis=2)] = (200, 40, 40)
    assert abs(circular_diff(lmd.find_phi(m2)[0], 90.0)) <= 10.0


def test_only_known_pixels_count_and_flat_profiles_face_the_known_side():
    m = np.zeros((1, S, S, 3), np.uint8)
    m[0, :, :20] = (60, 160, 60)  # known only on the left; the rest is unknown (black)
    m[0][np.hypot(*(np.mgrid[0:S, 0:S] - C)) > C + 0.5] = 0
    H, K = lmd.entropy_profile(m, lmd.ReferenceRegion(alpha=0.0))
    np.testing.assert_allclose(H, 0.0, atol=1e-9)  # one hue: entropy 0 at every angle
    assert abs(circular_diff(lmd.find_phi(m, lmd.ReferenceRegion(alpha=0.0))[0], 90.0)) <= 2.0
    empty = np.zeros((2, S, S, 3), np.uint8)
    np.testing.assert_array_equal(lmd.find_phi(empty), [0.0, 0.0])  # deterministic


def test_vectorised_equals_one_by_one_and_is_deterministic():
    maps = _local_maps(np.c_[_places(9, 6), np.random.default_rng(7).uniform(0, 360, 9)])
    phi = lmd.find_phi(maps)
    np.testing.assert_array_equal(phi, np.concatenate([lmd.find_phi(m[None]) for m in maps]))
    np.testing.assert_array_equal(phi, lmd.find_phi(maps.copy()))
    assert np.all((phi >= 0) & (phi < 360))


def test_canonical_maps_are_nearest_resampled_and_masked():
    maps = _local_maps(np.c_[_places(5, 8), np.zeros(5)])
    out = lmd.rotate_frame(maps, np.array([0.0, 37.0, 90.0, 180.0, 300.0]))
    np.testing.assert_array_equal(out[0], maps[0])
    colours = {tuple(c) for c in maps.reshape(-1, 3)}
    assert {tuple(c) for c in out.reshape(-1, 3)} <= colours  # no new colours
    corner = np.hypot(*(np.mgrid[0:S, 0:S] - C)) > C + 0.5
    assert not out[:, corner].any()
    # 180 degrees: the picture turned upside down (exact on the pixel grid)
    np.testing.assert_array_equal(out[3], maps[3][::-1, ::-1])


def test_region_settings():
    r = lmd.ReferenceRegion(sector_deg=120.0, window="box", alpha=5.0)
    assert lmd.ReferenceRegion.from_dict(r.to_dict()) == r
    with pytest.raises(ValueError):
        lmd.find_phi(np.zeros((1, S, S, 3), np.uint8), lmd.ReferenceRegion(step_deg=7.0))
    with pytest.raises(ValueError):
        lmd.find_phi(np.zeros((1, S, S, 3), np.uint8), lmd.ReferenceRegion(window="tri"))
    with pytest.raises(ValueError):
        lmd.find_phi(np.zeros((1, S, S), np.uint8))
    with pytest.raises(ValueError):
        lmd.find_phi(np.zeros((1, S, S, 3), np.float32))
