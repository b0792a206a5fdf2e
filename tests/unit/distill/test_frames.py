"""The change of action frame (services/distill/frames.py): robot <-> canonical targets and safe masks.

Robot action k >= 1 points at robot-frame angle (k-1)*30 degrees (counter-clockwise), i.e. at world
heading ``psi + (k-1)*30``; the canonical frame of a local map lies at ``phi`` from the robot's
heading (``embed/{ws}/lmd``), so canonical action j points at world heading ``psi + phi + (j-1)*30``,
and ``psi + phi`` is the same at one place whatever the heading.
"""

from __future__ import annotations

import numpy as np

from services.core import motion
from services.distill.frames import to_canonical, to_robot
from services.embedding.invariance import circular_diff, circular_median
from services.embedding.lmd import find_phi
from services.sim.localmap import render_local_map
from services.sim.workspaces import load_workspace

WS = "apartment"


def _robot_rows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    targets = rng.random((n, 13)).astype(np.float32)
    safe = rng.random((n, 13)) < 0.5
    # any phi: negative, past 360, on the halves (x*30 + 15) and just beside them
    phi = np.concatenate([rng.uniform(-720.0, 720.0, n - 8), [15.0, -15.0, 14.999, 15.001, 345.0, 360.0, -375.0, 0.0]])
    return targets, safe, phi


def test_egocentric_to_canonical_to_egocentric_is_the_identity_for_targets():
    targets, safe, phi = _robot_rows(64, 0)
    t_can, _, _ = to_canonical(targets, safe, phi)
    np.testing.assert_array_equal(to_robot(t_can, phi), targets)


def test_egocentric_to_canonical_to_egocentric_is_the_identity_for_safe_masks():
    targets, safe, phi = _robot_rows(64, 1)
    _, s_can, _ = to_canonical(targets, safe, phi)
    back = to_robot(s_can, phi)
    assert back.dtype == bool
    np.testing.assert_array_equal(back, safe)


def test_to_canonical_keeps_theta_o_and_reports_the_shift_phi_implies():
    targets, safe, phi = _robot_rows(64, 2)
    t_can, s_can, shift = to_canonical(targets, safe, phi)
    np.testing.assert_array_equal(t_can[:, 0], targets[:, 0])
    np.testing.assert_array_equal(s_can[:, 0], safe[:, 0])
    np.testing.assert_array_equal(shift, np.mod(np.floor(phi / 30.0 + 0.5), 12).astype(np.int64))


PLACES = 48
KAPPA = 3.0
THETA_O_WEIGHT = 0.25


def _places(ws, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) world x, y metres where the robot fits."""
    x0, y0, x1, y1 = ws.free_bbox()
    c = np.c_[rng.uniform(x0, x1, 40 * n), rng.uniform(y0, y1, 40 * n)]
    c = c[motion.disk_fits(ws, c[:, 0], c[:, 1])]
    assert len(c) >= n
    return c[:n]


def _phis(ws, places: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """phi (P, M) of the local maps rendered at each place, headings psi (P, M) degrees."""
    p, m = psi.shape
    poses = np.c_[np.repeat(places, m, axis=0), psi.reshape(-1)]
    return find_phi(render_local_map(ws, poses)).reshape(p, m)


def test_a_robot_turned_in_place_by_m_times_30_degrees_gets_the_same_canonical_target():
    """Pins the sign convention end to end: real local maps, real phi (no classifier), the project's
    frames. At each place a target is defined in the world (a weight peaked at a world direction,
    a world-frame safe mask); turned by m*30 degrees the robot sees it shifted by m actions; carried
    into the canonical frame with each map's phi it must be one and the same canonical target.

    The headings are aligned so that psi + phi falls mid-way between two rounding boundaries of phi
    (a first pass measures psi + phi); what is left is the rare map whose phi jumps to another
    minimum of the entropy profile.
    """
    ws = load_workspace(WS)
    rng = np.random.default_rng(11)
    places = _places(ws, PLACES, rng)
    steps = np.arange(12)
    first = (rng.uniform(0.0, 360.0, PLACES)[:, None] + 30.0 * steps) % 360.0
    axis = circular_median((first + _phis(ws, places, first)) % 360.0)  # world direction of the canonical axis
    psi0 = (axis + rng.uniform(-3.0, 3.0, PLACES)) % 360.0
    psi = (psi0[:, None] + 30.0 * steps) % 360.0  # (P, 12): heading m is psi0 + m*30
    phi = _phis(ws, places, psi)

    # World frame: direction i is psi0 + i*30. A weight peaked at a world direction gamma, and a
    # world-frame safe mask (free but for the directions near beta); theta_o has a fixed weight.
    gamma = rng.uniform(0.0, 360.0, PLACES)
    beta = rng.uniform(0.0, 360.0, PLACES)
    world_dir = psi0[:, None] + 30.0 * steps
    w = np.exp(KAPPA * np.cos(np.radians(world_dir - gamma[:, None])))
    w_free = np.cos(np.radians(world_dir - beta[:, None])) < 0.6
    total = THETA_O_WEIGHT + w.sum(axis=1, keepdims=True)
    world_t = np.concatenate([np.full((PLACES, 1), THETA_O_WEIGHT), w], axis=1) / total
    world_s = np.concatenate([np.ones((PLACES, 1), bool), w_free], axis=1)

    # Robot frame at heading m: action k >= 1 points at world direction (m + k - 1) mod 12.
    idx = np.concatenate([np.zeros((12, 1), int), 1 + (steps[:, None] + steps[None, :]) % 12], axis=1)  # (m, k)
    robot_t = world_t[:, idx]  # (P, 12 headings, 13)
    robot_s = world_s[:, idx]
    t_can, s_can, _ = to_canonical(robot_t.reshape(-1, 13), robot_s.reshape(-1, 13), phi.reshape(-1))
    t_can, s_can = t_can.reshape(PLACES, 12, 13), s_can.reshape(PLACES, 12, 13)

    agree = np.array([(t_can[p] == t_can[p, :1]).all() and (s_can[p] == s_can[p, :1]).all() for p in range(PLACES)])
    assert agree.mean() >= 0.95, f"canonical targets differ across headings at places {np.flatnonzero(~agree)}"

    # Exactly, wherever psi + phi is within 10 degrees of its circular median: canonical action
    # j >= 1 points at world direction median + (j-1)*30, i.e. world direction (r + j - 1) mod 12
    # with r = round((median - psi0) / 30) (mid-bin by the alignment above).
    a = (psi + phi) % 360.0
    med = circular_median(a)
    off = circular_diff(med, psi0)
    r = np.rint(off / 30.0).astype(int)
    mid_bin = np.abs(off - 30.0 * r) <= 4.0
    assert mid_bin.mean() >= 0.9
    close = np.abs(circular_diff(a, med[:, None])) <= 10.0
    checked = 0
    for p in np.flatnonzero(mid_bin):
        src = np.concatenate([[0], 1 + (r[p] + steps) % 12])
        for m in np.flatnonzero(close[p]):
            np.testing.assert_array_equal(t_can[p, m], world_t[p, src].astype(np.float32), err_msg=f"place {p} heading {m}")
            np.testing.assert_array_equal(s_can[p, m], world_s[p, src], err_msg=f"place {p} heading {m}")
            checked += 1
    assert checked >= 0.9 * PLACES * 12
