"""The simulator service through a real router on loopback (no mock of Zenoh).

The service is wired exactly as ``services/sim/service.py:main`` wires it, on the test's own
port and key prefix, hosting 'apartment' only (geodesic field computed, not cached on disk).
"""

from __future__ import annotations

import threading

import cv2
import msgpack
import numpy as np
import pytest

from protocol import keys
from protocol.codec import decode, decode_error, to_wire
from protocol.common import ErrorCode, NDArray
from protocol.sim import (
    InfoReply,
    InfoRequest,
    Observations,
    ObserveSpec,
    PoseUpdate,
    RenderReply,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from services.mesh.runtime import (
    NoReply,
    RemoteError,
    ServiceError,
    call,
    wait_for,
)
from services.sim import localmap, render
from services.sim.workspaces import load_workspace

WS = "apartment"
FPV, LMAP = 64, 51


@pytest.fixture
def mesh(sim, client, mesh_cfg):
    """A client session that has seen the simulator's liveliness token."""
    wait_for(client, ["sim"], timeout=10.0, prefix=mesh_cfg.prefix)
    return client


def _key(endpoint, mesh_cfg, workspace=WS):
    return endpoint.key(mesh_cfg.prefix, workspace=workspace)


def _reset(session, mesh_cfg, **kw) -> Observations:
    return call(session, _key(keys.SIM_RESET, mesh_cfg), ResetRequest(**kw), Observations, timeout=10.0)


def _step(session, mesh_cfg, episodes, actions, **kw) -> Observations:
    return call(session, _key(keys.SIM_STEP, mesh_cfg), StepRequest(episodes=episodes, actions=actions, **kw), Observations, timeout=10.0)


def _poses(obs: Observations) -> np.ndarray:
    return np.array([[s.pose.x, s.pose.y, s.pose.psi] for s in obs.states])


def _first_safe(states) -> list[int]:
    """The lowest-numbered safe fixed action of each state (1..12), else theta_o."""
    out = []
    for s in states:
        fixed = [a for a in range(1, 13) if s.safe[a]]
        out.append(fixed[0] if fixed else 0)
    return out


def _raw_error(session, key: str, raw: dict):
    replies = list(session.get(key, payload=msgpack.packb(raw, use_bin_type=True), timeout=10.0))
    assert len(replies) == 1
    assert replies[0].err is not None, "expected an error reply"
    return decode_error(replies[0].err.payload.to_bytes())


def test_info_returns_the_grid_shape_and_goal_of_the_workspace(mesh, mesh_cfg):
    ws = load_workspace(WS)
    info = call(mesh, _key(keys.SIM_INFO, mesh_cfg), InfoRequest(), InfoReply, timeout=10.0)
    assert info.workspace == WS
    assert tuple(info.grid.shape) == ws.shape
    np.testing.assert_array_equal(info.grid.to_numpy(), ws.occupancy)
    assert info.goal == pytest.approx(ws.goal)
    assert (info.eval_step_limit, info.train_step_limit) == (50, 4)


def test_reset_then_step_round_trips_states_and_raw_images_batched_in_order(mesh, mesh_cfg):
    ws = load_workspace(WS)
    spec = ObserveSpec(fpv_size=FPV, local_map_size=LMAP)
    obs = _reset(mesh, mesh_cfg, count=3, seed=5, observe=spec)
    assert [s.episode for s in obs.states] == ["5-0", "5-1", "5-2"]
    assert obs.fpv.array.shape == [3, FPV, FPV, 3] and obs.local_map.array.shape == [3, LMAP, LMAP, 3]

    order = ["5-2", "5-0", "5-1"]  # not the reset's order: replies follow the request
    by_id = {s.episode: s for s in obs.states}
    after = _step(mesh, mesh_cfg, order, _first_safe([by_id[e] for e in order]), observe=spec)
    assert [s.episode for s in after.states] == order
    assert all(s.step == 1 for s in after.states)
    poses = _poses(after)
    assert not np.allclose(poses, _poses(obs)[[2, 0, 1]])  # they moved
    fpv, lmap = after.fpv.array.to_numpy(), after.local_map.array.to_numpy()
    assert fpv.shape == (3, FPV, FPV, 3) and fpv.dtype == np.uint8
    assert lmap.shape == (3, LMAP, LMAP, 3) and lmap.dtype == np.uint8
    np.testing.assert_array_equal(fpv, render.render_fpv(ws, poses, size=FPV))
    np.testing.assert_array_equal(lmap, localmap.render_local_map(ws, poses, size=LMAP))


def test_two_resets_with_the_same_seed_give_identical_observations_step_by_step(mesh, mesh_cfg):
    def rollout() -> list[Observations]:
        obs = _reset(mesh, mesh_cfg, count=2, seed=11, step_limit=20)
        frames = [obs]
        for t in range(6):
            # theta_o (random heading, drawn from each episode's generator) on every other step
            actions = [0] * 2 if t % 2 else _first_safe(obs.states)
            obs = _step(mesh, mesh_cfg, [s.episode for s in obs.states], actions)
            frames.append(obs)
        return frames

    first, second = rollout(), rollout()  # the second reset replaces episodes 11-0 and 11-1
    for a, b in zip(first, second):
        assert a.states == b.states
        np.testing.assert_array_equal(a.fpv.array.to_numpy(), b.fpv.array.to_numpy())
        np.testing.assert_array_equal(a.local_map.array.to_numpy(), b.local_map.array.to_numpy())


def test_start_distance_draws_every_start_within_that_geodesic_range_of_the_goal(mesh, mesh_cfg):
    from services.core import geodesic

    ws = load_workspace(WS)
    obs = _reset(mesh, mesh_cfg, count=64, seed=7, start_distance=[0.0, 2.0], observe=ObserveSpec(fpv=False, local_map=False))
    d = geodesic.geodesic_distance(ws, geodesic.distance_field(ws), _poses(obs))
    assert (d <= 2.0).all() and (d > 0.0).all()
    default = _reset(mesh, mesh_cfg, count=64, seed=7, observe=ObserveSpec(fpv=False, local_map=False))
    assert (geodesic.geodesic_distance(ws, geodesic.distance_field(ws), _poses(default)) > 2.0).any()


def test_a_start_distance_range_with_no_reachable_start_is_bad_request_naming_it(mesh, mesh_cfg):
    with pytest.raises(RemoteError) as info:
        _reset(mesh, mesh_cfg, count=1, seed=8, start_distance=[500.0, 600.0])
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "start_distance")
    assert "500" in info.value.error.message
    assert _reset(mesh, mesh_cfg, count=1, seed=8).states  # and the simulator goes on


def test_a_start_distance_with_low_above_high_is_bad_request_naming_it(mesh, mesh_cfg):
    raw = to_wire(ResetRequest(count=1, seed=9))
    raw["start_distance"] = [3.0, 1.0]
    err = _raw_error(mesh, _key(keys.SIM_RESET, mesh_cfg), raw)
    assert err.code == ErrorCode.bad_request and "start_distance" in err.message


def test_stepping_an_unknown_episode_is_not_found_naming_episodes_and_the_next_request_is_answered(mesh, mesh_cfg):
    obs = _reset(mesh, mesh_cfg, count=1, seed=3, observe=ObserveSpec(fpv=False, local_map=False))
    with pytest.raises(RemoteError) as info:
        _step(mesh, mesh_cfg, ["3-0", "no-such-episode"], [1, 1])
    assert (info.value.code, info.value.field) == (ErrorCode.not_found, "episodes")
    assert "no-such-episode" in info.value.error.message
    after = _step(mesh, mesh_cfg, ["3-0"], _first_safe(obs.states), observe=ObserveSpec(fpv=False, local_map=False))
    assert after.states[0].step == 1  # the failed batch moved nothing


def test_stepping_a_finished_episode_is_bad_request(mesh, mesh_cfg):
    obs = _reset(mesh, mesh_cfg, count=1, seed=4, step_limit=1)
    done = _step(mesh, mesh_cfg, ["4-0"], _first_safe(obs.states))
    assert done.states[0].done
    with pytest.raises(RemoteError) as info:
        _step(mesh, mesh_cfg, ["4-0"], [1])
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "episodes")


def test_action_13_is_bad_request_naming_actions_0(mesh, mesh_cfg):
    _reset(mesh, mesh_cfg, count=1, seed=6)
    raw = to_wire(StepRequest(episodes=["6-0"], actions=[1]))
    raw["actions"] = [13]  # the model refuses to build it: send the bytes a foreign client could
    err = _raw_error(mesh, _key(keys.SIM_STEP, mesh_cfg), raw)
    assert (err.code, err.field) == (ErrorCode.bad_request, "actions.0")


def test_a_refused_png_step_of_two_episodes_moves_nothing(mesh, mesh_cfg):
    obs = _reset(mesh, mesh_cfg, count=2, seed=12, observe=ObserveSpec(fpv=False, local_map=False))
    with pytest.raises(RemoteError) as info:
        _step(mesh, mesh_cfg, ["12-0", "12-1"], _first_safe(obs.states), observe=ObserveSpec(image_format="png"))
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "observe.image_format")
    after = _step(mesh, mesh_cfg, ["12-0", "12-1"], _first_safe(obs.states), observe=ObserveSpec(fpv=False, local_map=False))
    assert [s.step for s in after.states] == [1, 1]


def test_a_workspace_the_simulator_does_not_host_is_not_found(mesh, mesh_cfg, sim):
    # The handler's answer, e.g. behind a wildcard queryable or a second simulator's router:
    with pytest.raises(ServiceError) as info:
        sim.info(InfoRequest(), workspace="office")
    assert info.value.code == ErrorCode.not_found and "apartment" in info.value.message
    # As main wires it (one queryable per hosted workspace), nothing matches another workspace's
    # key on the mesh, so the caller learns at once what to start:
    with pytest.raises(NoReply, match=r"lmdpgn serve sim --workspace"):
        call(mesh, _key(keys.SIM_INFO, mesh_cfg, workspace="office"), InfoRequest(), InfoReply, timeout=10.0)


def test_batched_render_of_n_poses_gives_n_images_and_an_n_by_13_safe_mask(mesh, mesh_cfg):
    ws = load_workspace(WS)
    n = 7
    poses = _poses(_reset(mesh, mesh_cfg, count=n, seed=8, observe=ObserveSpec(fpv=False, local_map=False)))
    req = RenderRequest(poses=NDArray.of(poses), observe=ObserveSpec(fpv_size=FPV, local_map_size=LMAP))
    reply = call(mesh, _key(keys.SIM_RENDER, mesh_cfg), req, RenderReply, timeout=10.0)
    assert reply.fpv.array.shape == [n, FPV, FPV, 3]
    assert reply.local_map.array.shape == [n, LMAP, LMAP, 3]
    safe = reply.safe.to_numpy()
    assert safe.shape == (n, 13) and safe.dtype == bool
    np.testing.assert_array_equal(reply.fpv.array.to_numpy(), render.render_fpv(ws, poses, size=FPV))


def test_png_of_one_episode_decodes_to_the_same_picture_as_raw(mesh, mesh_cfg):
    raw = _reset(mesh, mesh_cfg, count=1, seed=9)
    png = _reset(mesh, mesh_cfg, count=1, seed=9, observe=ObserveSpec(image_format="png"))
    assert png.states == raw.states
    for kind in ("fpv", "local_map"):
        img = getattr(png, kind)
        assert img.format == "png" and img.array is None
        decoded = cv2.imdecode(np.frombuffer(img.png, np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), getattr(raw, kind).array.to_numpy()[0])


def test_pose_updates_are_published_on_the_pose_key_when_someone_subscribes(mesh, mesh_cfg):
    got: list[tuple[str, PoseUpdate]] = []
    arrived, stepped = threading.Event(), threading.Event()

    def on_sample(sample):
        update = decode(sample.payload.to_bytes(), PoseUpdate)
        got.append((str(sample.key_expr), update))
        (stepped if update.step == 1 else arrived).set()

    no_images = ObserveSpec(fpv=False, local_map=False)
    with mesh.declare_subscriber(keys.SIM_POSE.pattern(mesh_cfg.prefix, workspace=WS), on_sample):
        # The simulator publishes only once it learns that someone matches, which takes a
        # round of declarations through the router: reset until the first update arrives.
        for _ in range(100):
            obs = _reset(mesh, mesh_cfg, count=1, seed=10, observe=no_images)
            if arrived.wait(0.1):
                break
        assert arrived.is_set(), "no pose update within 10 s of subscribing"
        after = _step(mesh, mesh_cfg, ["10-0"], _first_safe(obs.states), observe=no_images)
        assert stepped.wait(5.0), "no pose update for the step"
    key, update = next((k, u) for k, u in got if u.step == 1)
    assert key == keys.SIM_POSE.key(mesh_cfg.prefix, workspace=WS, episode="10-0")
    assert (update.workspace, update.episode, update.done) == (WS, "10-0", after.states[0].done)
    assert update.pose == after.states[0].pose
