"""The live view (services/record/live.py) on port 0, fed by hand, watched by a plain WebSocket client.

The client speaks the Foxglove WebSocket protocol (``foxglove.websocket.v1``: JSON text frames for
serverInfo, advertise, unadvertise, subscribe; binary frames ``0x01 | subscription u32 | log time u64
| payload`` for message data) with websockets' own client and decodes the protobuf payloads with the
few lines of ``fields`` below, so that nothing of foxglove-sdk checks foxglove-sdk. It offers the
protocol under both of its names: the SDK's server (0.30) accepts only the newer ``foxglove.sdk.v1``.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from websockets.sync.client import connect

from protocol.common import Pose
from protocol.sim import PoseUpdate
from services.cli.main import main
from services.record import channels as fx
from services.record.live import LiveView, ReplayError, recording_channels, replay
from tests.unit.record.mcap_read import _fields

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
"""the protocol's name in its specification, then the name foxglove-sdk's server answers to"""
WAIT_S = 10.0
"""every wait for the server ends within this"""


# -- a plain client ----------------------------------------------------------------------------

class FoxgloveClient:
    """A Foxglove WebSocket client: what it received, by channel."""

    def __init__(self, port: int, subscribe_new=None):
        self.subscribe_new = subscribe_new
        """a predicate of an advertised channel (dict): subscribe to it as soon as it is advertised"""
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S,
                                                    close_timeout=2))
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        """advertised and not unadvertised, by id"""
        self.unadvertised: set[int] = set()
        self.messages: list[tuple[int, int, bytes]] = []
        """(channel id, log time ns, payload) of every message data"""
        self._subs: dict[int, int] = {}
        self._next = 1

    def topic(self, topic: str) -> int | None:
        return next((cid for cid, c in self.channels.items() if c["topic"] == topic), None)

    def subscribe(self, *channel_ids: int) -> None:
        subs = []
        for cid in channel_ids:
            self._subs[self._next] = cid
            subs.append({"id": self._next, "channelId": cid})
            self._next += 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def on(self, channel_id: int) -> list[bytes]:
        return [p for cid, _, p in self.messages if cid == channel_id]

    def until(self, done, timeout: float = WAIT_S) -> bool:
        """Receive until ``done()`` holds (True) or ``timeout`` seconds run out (False)."""
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                frame = self.ws.recv(timeout=min(left, 0.1))  # a short slice: done() may turn true without a frame
            except TimeoutError:
                continue
            self._take(frame)
        return True

    def _take(self, frame) -> None:
        if isinstance(frame, bytes):
            assert frame[0] == 0x01, f"opcode {frame[0]}"
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            self.messages.append((self._subs[sub], log_time, frame[13:]))
            return
        msg = json.loads(frame)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            self.channels.update({c["id"]: c for c in msg["channels"]})
            if self.subscribe_new is not None and (new := [c["id"] for c in msg["channels"] if self.subscribe_new(c)]):
                self.subscribe(*new)
        elif msg["op"] == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(cid, None)
                self.unadvertised.add(cid)

    def close(self) -> None:
        self._stack.close()


def fields(buf: bytes) -> dict[int, list]:
    """A protobuf message's fields by number: varints as int, fixed64 and fixed32 as bytes, the rest as bytes."""
    out: dict[int, list] = {}
    for number, _wire, value in _fields(buf):
        out.setdefault(number, []).append(value)
    return out


def double(f: dict, number: int) -> float:
    return struct.unpack("<d", f[number][0])[0] if number in f else 0.0  # proto3 leaves a 0 out


def decode_pose(payload: bytes) -> tuple[str, float, float, float]:
    """(frame, x m, y m, psi deg) of a foxglove.PoseInFrame (timestamp 1, frame_id 2, pose 3: position 1, orientation 2)."""
    f = fields(payload)
    pose = fields(f[3][0])
    position, orientation = fields(pose[1][0]), fields(pose[2][0])
    psi = math.degrees(2 * math.atan2(double(orientation, 3), double(orientation, 4)))
    return f[2][0].decode(), double(position, 1), double(position, 2), psi


def decode_path(payload: bytes) -> list[tuple[float, float]]:
    """(x, y) of each pose of a foxglove.PosesInFrame (poses: field 3)."""
    return [(double(p, 1), double(p, 2)) for p in (fields(fields(b)[1][0]) for b in fields(payload).get(3, []))]


def update(episode: str, step: int, x: float, y: float, psi: float = 0.0, done: bool = False, workspace: str = "apartment"):
    return PoseUpdate(workspace=workspace, episode=episode, step=step, pose=Pose(x=x, y=y, psi=psi), done=done, success=False)


@pytest.fixture
def view():
    made = []

    def make(**kw) -> LiveView:
        made.append(LiveView(0, **kw))
        return made[-1]

    yield make
    for v in made:
        v.close()


@pytest.fixture
def client():
    made = []
    yield lambda port, **kw: made.append(FoxgloveClient(port, **kw)) or made[-1]
    for c in made:
        c.close()


def wait(condition, timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


# -- live ------------------------------------------------------------------------------------------

def test_a_client_gets_the_server_info_the_episode_s_channels_and_the_poses_fed_after_it_subscribed(view, client):
    v = view()
    assert v.port > 0
    c = client(v.port)
    assert c.until(lambda: c.server_info is not None)
    assert c.server_info["op"] == "serverInfo" and c.server_info["name"] == "lmdpgn"
    v.feed(update("eval.oracle.1-0-0", 0, 1.0, 2.0, 90.0))
    pose_topic, path_topic = fx.pose_topic("apartment", "eval.oracle.1-0-0"), fx.path_topic("apartment", "eval.oracle.1-0-0")
    assert c.until(lambda: c.topic(pose_topic) and c.topic(path_topic))
    assert pose_topic == "/live/apartment/eval.oracle.1-0-0/pose"
    assert c.channels[c.topic(pose_topic)]["schemaName"] == "foxglove.PoseInFrame"
    assert c.channels[c.topic(path_topic)]["schemaName"] == "foxglove.PosesInFrame"
    c.subscribe(c.topic(pose_topic), c.topic(path_topic))
    assert wait(lambda: v.subscriptions() == 2)
    # the SDK calls on_subscribe before it routes the channel to the client: a message logged in that
    # instant can miss it (seen once in a loaded run), so the poses go out a moment later
    time.sleep(0.3)
    v.feed(update("eval.oracle.1-0-0", 1, 1.5, 2.0, 0.0))
    v.feed(update("eval.oracle.1-0-0", 2, 1.5, 2.5, -90.0, done=True))
    assert c.until(lambda: len(c.on(c.topic(pose_topic))) == 2 and len(c.on(c.topic(path_topic))) == 2)
    got = [decode_pose(p) for p in c.on(c.topic(pose_topic))]
    assert [g[0] for g in got] == ["world/apartment"] * 2
    assert np.allclose([g[1:] for g in got], [(1.5, 2.0, 0.0), (1.5, 2.5, -90.0)])
    # the path holds every pose so far, also those sent before the client subscribed
    assert np.allclose(decode_path(c.on(c.topic(path_topic))[-1]), [(1.0, 2.0), (1.5, 2.0), (1.5, 2.5)])
    assert v.dropped == 0


def test_old_finished_episodes_lose_their_channels_beyond_the_cap(view, client):
    v = view(max_episodes=3)
    c = client(v.port)
    assert c.until(lambda: c.server_info is not None)
    for ep, done in (("a", True), ("b", False), ("c", True)):
        v.feed(update(ep, 0, 1.0, 1.0, done=done))
    assert c.until(lambda: all(c.topic(fx.pose_topic("apartment", e)) for e in "abc"))
    ids = {e: c.topic(fx.pose_topic("apartment", e)) for e in "abc"}
    v.feed(update("d", 0, 1.0, 1.0))  # the oldest finished goes: a
    v.feed(update("e", 0, 1.0, 1.0))  # then c: b is older but runs
    assert v.flush()
    assert v.episodes() == [("apartment", "b"), ("apartment", "d"), ("apartment", "e")]
    assert c.until(lambda: {ids["a"], ids["c"]} <= c.unadvertised)
    assert ids["b"] not in c.unadvertised
    assert c.until(lambda: c.topic(fx.pose_topic("apartment", "e")) is not None)
    # none finished: the one not heard from the longest goes (b, then e after d is heard again)
    v.feed(update("d", 1, 1.5, 1.0))
    v.feed(update("f", 0, 1.0, 1.0))
    v.feed(update("g", 0, 1.0, 1.0))
    assert v.flush()
    assert v.episodes() == [("apartment", "d"), ("apartment", "f"), ("apartment", "g")]
    assert c.until(lambda: len([t for t in (ch["topic"] for ch in c.channels.values()) if t.endswith("/pose")]) == 3)


def fake_info(workspace: str):
    grid = np.zeros((3, 4), dtype=np.uint8)
    grid[0, :] = 1
    grid[2, 3] = 2
    return SimpleNamespace(workspace=workspace, grid=grid, origin=(-1.0, -2.0), resolution_m=0.5, goal=(0.5, 0.0), goal_radius_m=0.25)


def test_the_map_comes_from_info_once_and_again_for_each_client_that_subscribes_later(view, client):
    asked = []
    v = view(info=lambda ws: asked.append(ws) or fake_info(ws))
    v.feed(update("e1", 0, 0.0, 0.0))
    v.feed(update("e2", 0, 0.0, 0.0))
    first = client(v.port)
    map_topic, goal_topic = fx.live_grid_topic("apartment"), fx.live_goal_topic("apartment")
    assert first.until(lambda: first.topic(map_topic) and first.topic(goal_topic))
    assert first.channels[first.topic(map_topic)]["schemaName"] == "foxglove.Grid"
    assert first.channels[first.topic(goal_topic)]["schemaName"] == "foxglove.SceneUpdate"
    for c in (first, client(v.port)):  # the map was logged before either subscribed
        assert c.until(lambda: c.topic(map_topic) is not None)
        c.subscribe(c.topic(map_topic))
        assert c.until(lambda: len(c.on(c.topic(map_topic))) >= 1)
        grid = fields(c.on(c.topic(map_topic))[0])
        assert grid[2][0] == b"world/apartment"
        columns = struct.unpack("<I", grid[4][0])[0]
        assert np.array_equal(fx.grid_cells(grid[9][0], columns), fake_info("apartment").grid)
    assert asked == ["apartment"]


def test_a_workspace_whose_info_fails_still_shows_its_poses(view, client):
    def broken(ws):
        raise TimeoutError("no reply on sim/apartment/info within 10 s")

    v = view(info=broken)
    c = client(v.port)
    v.feed(update("e1", 0, 0.5, 0.5))
    assert c.until(lambda: c.topic(fx.pose_topic("apartment", "e1")) is not None)
    assert v.flush()
    assert c.topic(fx.live_grid_topic("apartment")) is None


def test_a_full_queue_drops_poses_and_counts_them(view):
    v = view(queue_size=1)
    busy, release = threading.Event(), threading.Event()
    v._show = lambda u: busy.set() or release.wait(WAIT_S)  # a worker that falls behind
    v.feed(update("e", 0, 0.0, 0.0))
    assert busy.wait(WAIT_S)
    v.feed(update("e", 1, 0.0, 0.0))  # waits in the queue
    v.feed(update("e", 2, 0.0, 0.0))  # no room
    assert v.dropped == 1
    release.set()
    assert v.flush()


# -- replay ----------------------------------------------------------------------------------------

def write_recording(path, n: int = 3, period_ns: int = 200_000_000) -> list[tuple[str, int, bytes]]:
    """A tiny MCAP written with foxglove-sdk: n poses on /robot/pose and a JSON message; returns (topic, log time, bytes)."""
    import foxglove
    from foxglove.channels import PoseInFrameChannel

    ctx = foxglove.Context()
    written = []
    with foxglove.open_mcap(path, context=ctx):
        pose = PoseInFrameChannel(fx.POSE_TOPIC, context=ctx)
        episode = foxglove.Channel(fx.EPISODE_TOPIC, schema=fx.EPISODE_SCHEMA, context=ctx)
        for k in range(n):
            ns = 1_000_000_000 + k * period_ns
            _tf, message = fx.pose_messages(Pose(x=0.5 * k, y=1.0, psi=30.0 * k), ns)
            pose.log(message, log_time=ns)
            written.append((fx.POSE_TOPIC, ns, message.encode()))
        record = json.dumps({"id": "0-0", "steps": n}).encode()
        episode.log(record, log_time=1_000_000_000 + n * period_ns)
        written.append((fx.EPISODE_TOPIC, 1_000_000_000 + n * period_ns, record))
    return written


def test_a_replay_sends_every_message_of_the_file_with_its_log_time_to_a_subscribed_client(view, client, tmp_path):
    path = tmp_path / "tiny.mcap"
    written = write_recording(path)
    assert {t for t, _, _ in recording_channels(path).values()} == {fx.POSE_TOPIC, fx.EPISODE_TOPIC}
    v = view()
    c = client(v.port)
    sent = []
    player = threading.Thread(target=lambda: sent.append(replay(path, v, speed=0, wait_for=2, wait_s=WAIT_S)), daemon=True)
    player.start()
    assert c.until(lambda: c.topic(fx.POSE_TOPIC) and c.topic(fx.EPISODE_TOPIC))
    c.subscribe(c.topic(fx.POSE_TOPIC), c.topic(fx.EPISODE_TOPIC))
    assert c.until(lambda: len(c.messages) == len(written))
    player.join(WAIT_S)
    assert sent == [len(written)]
    topics = {cid: ch["topic"] for cid, ch in c.channels.items()}
    assert [(topics[cid], t, p) for cid, t, p in c.messages] == written
    assert np.allclose(decode_pose(c.messages[1][2])[1:], (0.5, 1.0, 30.0))


def test_a_replay_keeps_the_spacing_of_the_log_times_divided_by_the_speed(view, tmp_path):
    path = tmp_path / "tiny.mcap"
    write_recording(path, n=3, period_ns=200_000_000)  # 0.6 s from the first message to the last
    v = view()
    t0 = time.monotonic()
    assert replay(path, v, speed=2.0) == 4
    assert 0.28 <= time.monotonic() - t0 < 5.0
    stop = threading.Event()
    stop.set()
    assert replay(path, v, speed=1.0, stop=stop) == 0


def test_a_missing_or_unreadable_file_is_a_replay_error_in_one_sentence(view, tmp_path):
    (tmp_path / "not.mcap").write_bytes(b"this is no MCAP file")
    for name, says in (("missing.mcap", "cannot read the file"), ("not.mcap", "not a readable MCAP file")):
        with pytest.raises(ReplayError, match=says) as err:
            recording_channels(tmp_path / name)
        assert "\n" not in str(err.value)
    with pytest.raises(ReplayError):
        replay(tmp_path / "missing.mcap", view())


# -- the command ----------------------------------------------------------------------------------

def test_the_command_says_a_bad_port_or_recording_in_one_sentence(tmp_path, capsys):
    (tmp_path / "not.mcap").write_bytes(b"nope")
    assert main(["view", "--replay", str(tmp_path / "missing.mcap")]) == 2
    assert main(["view", "--replay", str(tmp_path / "not.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("lmdpgn: --replay ") for line in err)
    taken = LiveView(0)
    try:
        write_recording(tmp_path / "ok.mcap")
        assert main(["view", "--port", str(taken.port), "--replay", str(tmp_path / "ok.mcap")]) == 2
        assert f"--port {taken.port}: cannot listen on 127.0.0.1:{taken.port}" in capsys.readouterr().err
    finally:
        taken.close()
    with pytest.raises(SystemExit) as exc:
        main(["view", "--port", "70000"])
    assert exc.value.code == 2
