"""The local map descriptor's frame is invariant to the robot's heading on a real workspace."""

from __future__ import annotations

import numpy as np

from services.core import motion
from services.embedding.invariance import measure_frames, measure_invariance, measure_spatial_stability
from services.embedding.lmd import ReferenceRegion, find_phi
from services.sim import localmap
from services.sim.noise import LocalMapNoise
from services.sim.workspaces import load_workspace


def _render(ws):
    def render(poses, kind, *, size, noise=False, seed=0):
        assert kind == "local_map"
        rng = np.random.default_rng(seed)
        return localmap.render_local_map(ws, poses, size=size, noise=LocalMapNoise() if noise else None, rng=rng)
    return render


def _places(ws, n, seed):
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = ws.free_bbox()
    pts = np.column_stack([rng.uniform(x0, x1, 20 * n), rng.uniform(y0, y1, 20 * n)])
    return pts[motion.disk_fits(ws, pts[:, 0], pts[:, 1])][:n]


def test_phi_agrees_across_twelve_headings_at_nine_in_ten_places_without_noise():
    ws = load_workspace("office")
    result = measure_invariance(_render(ws), _places(ws, 60, seed=3), noise=False, seed=3)
    assert result["places"] == 60
    assert result["agree_rate"] >= 0.9, result


def test_noise_lowers_but_does_not_destroy_agreement():
    ws = load_workspace("office")
    places = _places(ws, 60, seed=4)
    clean = measure_invariance(_render(ws), places, noise=False, seed=4)
    noisy = measure_invariance(_render(ws), places, noise=True, seed=4)
    assert 0.5 <= noisy["agree_rate"] <= clean["agree_rate"]


def test_several_frames_measured_on_one_rendering_score_as_each_measured_alone():
    ws = load_workspace("office")
    places, fits = _places(ws, 20, seed=6), (lambda x, y: motion.disk_fits(ws, x, y))
    calls = []

    def counted(poses, kind, **kw):
        calls.append(len(poses))
        return _render(ws)(poses, kind, **kw)

    walls = ReferenceRegion(criterion="walls_dipole")
    r = measure_frames(counted, fits, places, True, 6, {"entropy": find_phi, "walls": lambda m: find_phi(m, walls)})
    assert len(calls) == 2  # one render of the headings, one of the moves, for both frames
    for name, region in (("entropy", ReferenceRegion()), ("walls", walls)):
        alone = {**measure_invariance(_render(ws), places, True, 6, region=region),
                 **measure_spatial_stability(_render(ws), fits, places, True, 6, region=region)}
        assert r[name] == alone
