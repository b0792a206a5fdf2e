"""``lmdpgn view``'s parts through a real router on loopback: the simulator ('apartment'), oracle and
evaluator wired as their ``main`` functions wire them; the live view (services/record/live.py) fed
by ``runtime.subscribe`` on ``sim/*/pose/*`` as the command feeds it, in this process; a plain
WebSocket client (tests/unit/record/test_live.py) watching it while an evaluation runs.
"""

from __future__ import annotations

import os
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from protocol import keys
from protocol.codec import encode
from protocol.common import Pose
from protocol.evaluate import ScoreRequest
from protocol.sim import InfoRequest, PoseUpdate
from services.mesh.config import open_session
from services.mesh.runtime import ask, subscribe
from services.record import channels as fx
from services.record.live import LiveView, recording_channels, replay
from tests.mesh.conftest import scoring_services
from tests.unit.record.test_live import WAIT_S, FoxgloveClient, decode_pose

WS = "apartment"
EPISODES = 3


@pytest.fixture
def mesh(sim, router, client, mesh_cfg, tmp_path):
    """oracle and evaluator on the test's mesh (the simulator comes from conftest's ``sim``)."""
    with scoring_services(client, mesh_cfg, tmp_path) as mesh:
        yield mesh


@pytest.fixture
def watch():
    """A live view on a free port and plain clients of it, closed after the test."""
    made = SimpleNamespace(views=[], clients=[])

    def view(**kw) -> LiveView:
        made.views.append(LiveView(0, **kw))
        return made.views[-1]

    def client(port: int, **kw) -> FoxgloveClient:
        made.clients.append(FoxgloveClient(port, **kw))
        return made.clients[-1]

    yield SimpleNamespace(view=view, client=client)
    for c in made.clients:
        c.close()
    for v in made.views:
        v.close()


def score_in_thread(mesh, **fields):
    """Ask ``eval/{ws}/score`` in a thread; returns (thread, replies)."""
    replies = []
    t = threading.Thread(target=lambda: replies.append(ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(**fields), timeout=120.0,
                                                           prefix=mesh.prefix, workspace=WS)), daemon=True)
    t.start()
    return t, replies


def test_subscribe_decodes_each_sample_and_skips_one_that_does_not_decode(router, client, mesh_cfg):
    got = []
    sub = subscribe(client, keys.SIM_POSE, got.append, prefix=mesh_cfg.prefix, workspace=WS)
    try:
        key = keys.SIM_POSE.key(mesh_cfg.prefix, workspace=WS, episode="e1")
        sender = open_session(mesh_cfg)
        try:
            sender.put(key, b"\x93not a pose update")
            sender.put(keys.SIM_POSE.key(mesh_cfg.prefix, workspace="elsewhere", episode="e1"),
                       encode(PoseUpdate(workspace="elsewhere", episode="e1", step=0, pose=Pose(x=0, y=0, psi=0), done=False,
                                         success=False)))
            sender.put(key, encode(PoseUpdate(workspace=WS, episode="e1", step=3, pose=Pose(x=1.0, y=2.0, psi=30.0), done=True,
                                              success=True)))
            deadline = time.monotonic() + WAIT_S
            while not got and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            sender.close()
    finally:
        sub.undeclare()
    assert [(u.workspace, u.episode, u.step, u.pose.x, u.done) for u in got] == [(WS, "e1", 3, 1.0, True)]
    with pytest.raises(ValueError, match="not a publish endpoint"):
        subscribe(client, keys.SIM_INFO, got.append, prefix=mesh_cfg.prefix)


def test_a_websocket_client_sees_the_channels_and_poses_of_a_running_evaluation(mesh, watch):
    view = watch.view(info=lambda ws: ask(mesh.session, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=10.0,
                                          prefix=mesh.prefix, workspace=ws))
    sub = subscribe(mesh.session, keys.SIM_POSE, view.feed, prefix=mesh.prefix)
    try:
        c = watch.client(view.port, subscribe_new=lambda ch: ch["topic"].endswith("/pose"))
        assert c.until(lambda: c.server_info is not None)
        thread, replies = score_in_thread(mesh, planner="oracle", episodes=EPISODES, seed=0, step_limit=20, trajectories=EPISODES)
        assert c.until(lambda: not thread.is_alive(), timeout=120.0)  # the client takes what comes meanwhile
        assert replies, "the evaluation did not answer"
        ids = [f"eval.oracle.{os.getpid()}-0-{k}" for k in range(EPISODES)]
        topics = [fx.pose_topic(WS, e) for e in ids]
        assert c.until(lambda: all(c.topic(t) is not None for t in topics) and all(c.on(c.topic(t)) for t in topics))
        assert c.until(lambda: c.topic(fx.live_grid_topic(WS)) is not None)  # the map, from sim/{ws}/info
    finally:
        sub.undeclare()
    for topic, trajectory in zip(topics, replies[0].trajectories):
        poses = np.array([decode_pose(p)[1:] for p in c.on(c.topic(topic))])
        assert {decode_pose(p)[0] for p in c.on(c.topic(topic))} == {fx.world_frame(WS)}
        seen = trajectory.to_numpy()
        # every pose the client got is one of the episode's, in its order (the first ones came before it subscribed)
        assert np.allclose(poses, seen[len(seen) - len(poses):], atol=1e-9), topic
    assert view.dropped == 0


def test_a_recording_of_the_evaluator_replays_to_a_websocket_client(mesh, watch):
    reply = ask(mesh.session, keys.EVAL_SCORE, ScoreRequest(planner="oracle", episodes=2, seed=0, step_limit=8, record=2),
                timeout=120.0, prefix=mesh.prefix, workspace=WS)
    assert reply.recording is not None
    from mcap.reader import make_reader

    with open(reply.recording, "rb") as f:
        written = [(ch.topic, m.log_time, bytes(m.data)) for _s, ch, m in make_reader(f).iter_messages(log_time_order=True)]
    assert written
    view = watch.view()
    c = watch.client(view.port, subscribe_new=lambda ch: True)
    sent = []
    channels = len(recording_channels(reply.recording))
    player = threading.Thread(target=lambda: sent.append(replay(reply.recording, view, speed=0, wait_for=channels, wait_s=WAIT_S)),
                              daemon=True)
    player.start()
    assert c.until(lambda: len(c.messages) >= len(written), timeout=30.0)
    player.join(WAIT_S)
    assert sent == [len(written)]
    topics = {cid: ch["topic"] for cid, ch in c.channels.items()}
    assert sorted((topics[cid], t, p) for cid, t, p in c.messages) == sorted(written)
    assert fx.POSE_TOPIC in set(topics.values())
