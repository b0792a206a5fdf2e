"""How a served classifier takes its input (services.embedding.artefacts)."""

from __future__ import annotations

import numpy as np

from services.core import geodesic
from services.embedding.artefacts import resample_local_maps
from services.sim.localmap import LocalMapSensor, render_local_map
from services.sim.workspaces import load_workspace


def test_local_maps_of_another_side_are_resampled_with_the_robot_on_the_centre_pixel():
    ws = load_workspace("house")
    poses = geodesic.StartSampler(ws, geodesic.distance_field(ws)).sample(40, np.random.default_rng(2))
    fine = render_local_map(ws, poses, sensor=LocalMapSensor(resolution_m=0.05, size=101))
    assert np.array_equal(resample_local_maps(fine, 51), render_local_map(ws, poses, 51))
