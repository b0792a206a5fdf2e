"""Robot profiles in the simulator: bodies in episodes, sensors in observations (services.sim)."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.common import NDArray
from protocol.sim import InfoRequest, ObserveSpec, RenderRequest, ResetRequest, StepRequest
from services.core import body, geodesic
from services.core.body import PAPER
from services.mesh.runtime import ServiceError
from services.sim.episodes import EpisodeTable, InvalidRequest
from services.sim.robot import load_robot
from services.sim.service import Simulator, host
from services.sim.workspaces import load_workspace
from tests.unit.worlds import rooms_world

WS = rooms_world()
FIELD = geodesic.distance_field(WS)
WIDE = load_robot("wide_diff_drive").body


def test_starts_a_wider_body_does_not_fit_are_drawn_again_from_the_same_generator_and_counted():
    table = EpisodeTable(WS, FIELD)
    eps = table.reset(100, seed=4, step_limit=50, body=WIDE, robot="wide_diff_drive")
    redrawn = table.last_redrawn
    starts = np.stack([e.start for e in eps])
    assert body.disk_fits(WS, WIDE, starts[:, 0], starts[:, 1]).all()
    assert redrawn > 0
    again = EpisodeTable(WS, FIELD).reset(100, seed=4, step_limit=50, body=WIDE)
    assert np.array_equal(starts, np.stack([e.start for e in again]))


def test_the_paper_robot_keeps_its_starts_and_draws_none_again():
    table = EpisodeTable(WS, FIELD)
    eps = table.reset(50, seed=4, step_limit=50)
    same = EpisodeTable(WS, FIELD).reset(50, seed=4, step_limit=50, body=PAPER, robot="paper")
    assert table.last_redrawn == 0
    assert np.array_equal(np.stack([e.start for e in eps]), np.stack([e.start for e in same]))


def test_the_shortest_path_of_a_body_is_its_own_geodesic():
    eps = EpisodeTable(WS, FIELD).reset(30, seed=1, step_limit=50, body=WIDE)
    wide_field = geodesic.distance_field(WS, radius_m=WIDE.radius_m)
    starts = np.stack([e.start for e in eps])
    assert np.allclose([e.start_distance_m for e in eps], geodesic.geodesic_distance(WS, wide_field, starts))


def test_one_step_may_not_mix_robots():
    table = EpisodeTable(WS, FIELD)
    a = table.reset(1, seed=1, step_limit=50, tag="a")
    b = table.reset(1, seed=1, step_limit=50, tag="b", body=WIDE)
    with pytest.raises(InvalidRequest, match="share one robot"):
        table.step([a[0].id, b[0].id], [1, 1])


@pytest.fixture(scope="module")
def simulator():
    return Simulator({"apartment": host(load_workspace("apartment"), cache_dir=None)})


def test_info_lists_every_shipped_robot_with_its_body_and_sensors(simulator):
    robots = {r.name: r for r in simulator.info(InfoRequest(include_grid=False), "apartment").robots}
    assert {"paper", "wide_diff_drive", "small_holonomic", "lidar_270", "slam_noisy", "low_camera"} <= set(robots)
    assert (robots["wide_diff_drive"].radius_m, robots["wide_diff_drive"].motion) == (0.30, "diff_drive")
    assert (robots["lidar_270"].local_map_size, robots["lidar_270"].local_map_resolution_m) == (101, 0.05)


def test_a_robot_observes_with_its_own_sensors(simulator):
    def first(robot):
        obs = simulator.reset(ResetRequest(count=4, seed=2, robot=robot, tag=robot.replace("_", "")), "apartment")
        return obs.fpv.array.to_numpy(), obs.local_map.array.to_numpy()

    fpv, lm = first("paper")
    assert first("lidar_270")[1].shape == (4, 101, 101, 3)
    assert not np.array_equal(first("low_camera")[0], fpv)
    assert not np.array_equal(first("slam_noisy")[1], lm)
    assert np.array_equal(first("slam_noisy")[0], fpv)


def test_the_safe_mask_of_a_render_is_the_bodys(simulator):
    eps = simulator.reset(ResetRequest(count=50, seed=3, observe=ObserveSpec(fpv=False, local_map=False), tag="m"), "apartment")
    poses = np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in eps.states])
    spec = ObserveSpec(fpv=False, local_map=False)
    paper = simulator.render(RenderRequest(poses=NDArray.of(poses), observe=spec), "apartment").safe.to_numpy()
    wide = simulator.render(RenderRequest(poses=NDArray.of(poses), observe=spec, robot="wide_diff_drive"), "apartment").safe.to_numpy()
    assert (paper & ~wide).any() and not (wide[:, 1:] & ~paper[:, 1:]).any()


def test_a_reset_naming_a_robot_nobody_ships_is_bad_request_on_robot(simulator):
    with pytest.raises(ServiceError) as info:
        simulator.reset(ResetRequest(count=1, robot="hexapod"), "apartment")
    assert (info.value.code, info.value.field) == ("bad_request", "robot")


def test_a_step_moves_the_episode_with_its_robots_body(simulator):
    obs = simulator.reset(ResetRequest(count=20, seed=6, robot="small_holonomic", tag="h",
                                       observe=ObserveSpec(fpv=False, local_map=False)), "apartment")
    acts = [int(np.flatnonzero(s.safe[1:])[0]) + 1 for s in obs.states]
    after = simulator.step(StepRequest(episodes=[s.episode for s in obs.states], actions=acts,
                                       observe=ObserveSpec(fpv=False, local_map=False)), "apartment")
    assert [s.pose.psi for s in after.states] == pytest.approx([s.pose.psi for s in obs.states])  # it never turns


def test_a_rolling_map_keeps_what_the_sensor_saw_and_starts_as_its_view(simulator):
    spec = ObserveSpec(fpv=False)
    plain = simulator.reset(ResetRequest(count=8, seed=9, robot="lidar_270", tag="p", observe=spec), "apartment")
    obs = simulator.reset(ResetRequest(count=8, seed=9, robot="lidar_270_rolling", tag="r", observe=spec), "apartment")
    first = obs.local_map.array.to_numpy()
    # at the start the memory is the first scan: the same map but for cells half-shown at its edges
    assert (first != plain.local_map.array.to_numpy()).any(axis=3).mean() < 0.02
    known = [first.any(axis=3).mean()]
    for _ in range(3):
        acts = [int(np.flatnonzero(s.safe[1:])[0]) + 1 for s in obs.states]
        obs = simulator.step(StepRequest(episodes=[s.episode for s in obs.states], actions=acts, observe=spec), "apartment")
        known.append(obs.local_map.array.to_numpy().any(axis=3).mean())
    assert known[-1] > known[0]  # the quarter behind the robot fills in as it turns and moves


def test_a_rolling_map_draws_only_what_is_in_line_of_sight_now(simulator):
    spec = ObserveSpec(fpv=False)
    obs = simulator.reset(ResetRequest(count=8, seed=9, robot="lidar_270_rolling", tag="s", observe=spec), "apartment")
    for _ in range(4):
        acts = [int(np.flatnonzero(s.safe[1:])[0]) + 1 for s in obs.states]
        obs = simulator.step(StepRequest(episodes=[s.episode for s in obs.states], actions=acts, observe=spec), "apartment")
    poses = np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in obs.states])
    around = simulator.render(RenderRequest(poses=NDArray.of(poses), observe=spec, robot="map_101px"), "apartment")
    full = around.local_map.array.to_numpy()
    rolled = obs.local_map.array.to_numpy()
    shown = rolled.any(axis=3)
    assert np.array_equal(rolled[shown], full[shown])  # every pixel drawn is one a 360-degree sensor sees now


def test_a_wrong_shipped_profile_stops_the_simulator_at_its_start_not_at_a_request(tmp_path, monkeypatch):
    from services.sim import robot as robot_module
    from services.sim.robot import ROBOT_DIR, RobotError

    for name in ("paper", "lidar_270"):
        (tmp_path / f"{name}.yaml").write_text((ROBOT_DIR / f"{name}.yaml").read_text())
    (tmp_path / "broken.yaml").write_text((ROBOT_DIR / "paper.yaml").read_text() + "rolling_map: 3\n")
    monkeypatch.setattr(robot_module, "ROBOT_DIR", tmp_path)
    with pytest.raises(RobotError, match="broken.yaml: rolling_map must be true or false"):
        Simulator({"apartment": host(load_workspace("apartment"), cache_dir=None)})


def test_a_rolling_map_remembers_the_start_scan_of_a_reset_that_renders_no_images(simulator):
    quiet = ObserveSpec(fpv=False, local_map=False)
    maps = ObserveSpec(fpv=False)
    a = simulator.reset(ResetRequest(count=4, seed=11, robot="lidar_270_rolling", tag="qa", observe=quiet), "apartment")
    b = simulator.reset(ResetRequest(count=4, seed=11, robot="lidar_270_rolling", tag="qb", observe=maps), "apartment")
    acts = [int(np.flatnonzero(s.safe[1:])[0]) + 1 for s in a.states]
    after_a = simulator.step(StepRequest(episodes=[s.episode for s in a.states], actions=acts, observe=maps), "apartment")
    after_b = simulator.step(StepRequest(episodes=[s.episode for s in b.states], actions=acts, observe=maps), "apartment")
    assert np.array_equal(after_a.local_map.array.to_numpy(), after_b.local_map.array.to_numpy())
