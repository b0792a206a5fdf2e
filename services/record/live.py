"""The live view: a Foxglove WebSocket server that shows what the mesh does now, or replays a recording.

Fed, not subscribed: ``LiveView.feed(update)`` takes each ``PoseUpdate`` (the CLI's subscription to
``sim/{ws}/pose/{episode}`` calls it, a test calls it by hand), so this module imports no Zenoh and the
mesh never learns that it watches. What a Foxglove client sees, in the topics and messages of
``channels.py`` (a recording and the live mesh look the same):

- per workspace and episode, from the episode's first pose: ``/live/{ws}/{episode}/pose``
  (foxglove.PoseInFrame) and ``/live/{ws}/{episode}/path`` (foxglove.PosesInFrame, the poses so far,
  the newest ``path_length``), in the frame ``world/{ws}`` (metres; the heading psi, degrees
  counter-clockwise from +x, as a rotation about z);
- per workspace, once ``info(ws)`` answers (an ``InfoReply`` with its grid; asked in a thread of its
  own when the workspace's first pose arrives, again 10 s after a failure): ``/live/{ws}/map``
  (foxglove.Grid) and ``/live/{ws}/goal`` (foxglove.SceneUpdate), logged again whenever a client
  subscribes to them: a WebSocket server keeps no message for a client that comes later.

Bounded, so that a long run cannot grow it: at most ``max_episodes`` episodes hold channels (two
each); a new one closes (unadvertises) the channels of the oldest finished episode, else of the
one not heard from the longest; at most ``max_workspaces`` workspaces get a map. Poses wait in a
queue of ``queue_size`` for the one thread that logs them (a Zenoh callback only enqueues); when
the view falls behind, new poses are dropped and counted (``dropped``). Log times are wall-clock
nanoseconds at receipt: the simulator has no clock.

``replay(path, view, speed)`` republishes the messages of an MCAP file (``recorder.py``'s) on the
view's server, spaced as their log times are (divided by ``speed``; 0: at once), until the file ends.

The SDK's server speaks the Foxglove WebSocket protocol under the subprotocol name
``foxglove.sdk.v1`` (0.30 refuses the older name ``foxglove.websocket.v1`` alone, HTTP 400): the
messages are the same, so a client offers both names.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import foxglove
from foxglove.channels import GridChannel, PoseInFrameChannel, PosesInFrameChannel, SceneUpdateChannel

from protocol.sim import PoseUpdate
from services.record import channels as fx

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

MAX_EPISODES = 512
"""episodes whose channels stay open at once (a pose and a path channel each)"""
MAX_WORKSPACES = 64
"""workspaces that get a map and a goal channel"""
MAX_REPLAY_CHANNELS = 1024
"""channels a replayed file may have (a recording has a dozen)"""
INFO_RETRY_S = 10.0
"""seconds after a failed ``info(ws)`` before a pose of that workspace asks again"""

Info = Callable[[str], object]
"""``info(workspace)``: the workspace's ``InfoReply`` with its grid (``sim/{ws}/info``), raising when it cannot"""


class ReplayError(ValueError):
    """An MCAP file that cannot be replayed: missing, unreadable, not MCAP, or over a limit."""


@dataclass
class _Episode:
    pose: PoseInFrameChannel
    path: PosesInFrameChannel
    poses: deque
    done: bool = False


@dataclass
class _Workspace:
    asked_at: float | None = None  # monotonic time of the last ask; None once the map is shown
    shown: bool = False
    channels: list = field(default_factory=list)


class _Listener:
    """The server's callbacks (its thread): count subscriptions, ask the worker to re-log a map."""

    def __init__(self, view: "LiveView"):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        with self.view._lock:
            self.view._subscriptions[channel.id] += 1
        self.view._post(("resend", channel.id))

    def on_unsubscribe(self, client, channel) -> None:
        with self.view._lock:
            self.view._subscriptions[channel.id] -= 1
            if self.view._subscriptions[channel.id] <= 0:
                del self.view._subscriptions[channel.id]


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` (port 0: a free one, read ``port``) fed with
    pose updates. Close it (or use ``with``): closing stops the server and touches nothing else."""

    def __init__(self, port: int = 8765, *, host: str = "127.0.0.1", info: Info | None = None, max_episodes: int = MAX_EPISODES,
                 max_workspaces: int = MAX_WORKSPACES, path_length: int = 1024, queue_size: int = 65536, name: str = "lmdpgn"):
        if max_episodes < 1 or max_workspaces < 0 or path_length < 1:
            raise ValueError("max_episodes and path_length must be at least 1, max_workspaces at least 0")
        self.max_episodes, self.max_workspaces, self.path_length = max_episodes, max_workspaces, path_length
        self.dropped = 0
        """pose updates dropped because the queue was full"""
        self.context = foxglove.Context()  # a context of its own: channels of this view reach this server alone
        self._info = info
        self._lock = threading.Lock()  # guards _subscriptions (the server's thread) and dropped; never held into foxglove
        self._subscriptions: Counter[int] = Counter()
        self._queue: queue.Queue = queue.Queue(queue_size)
        # the worker's alone: no lock
        self._episodes: OrderedDict[tuple[str, str], _Episode] = OrderedDict()  # least recently heard first
        self._workspaces: dict[str, _Workspace] = {}
        self._latched: dict[int, tuple[object, object]] = {}  # channel id -> (channel, message) logged again on subscribe
        self._adopted: list = []  # replay channels, closed with the view
        self._closed = False
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context, server_listener=_Listener(self))
        self._worker = threading.Thread(target=self._work, name="live-view", daemon=True)
        self._worker.start()
        log.info("live view on ws://%s:%d", host, self.port)

    @property
    def port(self) -> int:
        """The port the server listens on (the bound one when asked for 0)."""
        return self.server.port

    # -- feeding (any thread) ------------------------------------------------------------
    def feed(self, update: PoseUpdate) -> None:
        """Show one pose update; never blocks (a full queue drops it, counted in ``dropped``)."""
        if not self._post(("pose", update)):
            with self._lock:
                self.dropped += 1
                first = self.dropped == 1
            if first:
                log.warning("the live view falls behind: pose updates are dropped (counted in LiveView.dropped)")

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until everything fed so far is logged; False if ``timeout`` seconds ran out."""
        return self._call(lambda: True, timeout) is not None

    def _call(self, fn: Callable[[], object], timeout: float):
        """``fn()`` run by the worker after everything queued before it; None if ``timeout`` ran out."""
        done, out = threading.Event(), []
        try:
            self._queue.put(("call", (fn, done, out)), timeout=timeout)
        except queue.Full:
            return None
        return out[0] if done.wait(timeout) and out else None

    def subscriptions(self) -> int:
        """Subscriptions clients hold now, over all channels."""
        with self._lock:
            return sum(self._subscriptions.values())

    def episodes(self, timeout: float = 10.0) -> list[tuple[str, str]] | None:
        """(workspace, episode) of the episodes with open channels, least recently heard first, once
        everything fed so far is shown; None if ``timeout`` ran out."""
        return self._call(lambda: list(self._episodes), timeout)

    def _post(self, item) -> bool:
        try:
            self._queue.put_nowait(item)
            return True
        except queue.Full:
            return False

    # -- the worker ----------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            kind, item = self._queue.get()
            try:
                if kind == "stop":
                    return
                if kind == "call":
                    fn, done, out = item
                    try:
                        out.append(fn())
                    finally:
                        done.set()
                elif kind == "pose":
                    self._show(item)
                elif kind == "map":
                    self._show_map(*item)
                elif kind == "resend" and item in self._latched:
                    channel, message = self._latched[item]
                    channel.log(message, log_time=time.time_ns())
            except Exception:  # one bad message must not stop the view
                log.exception("the live view could not show %s", kind)

    def _show(self, u: PoseUpdate) -> None:
        key = (u.workspace, u.episode)
        ep = self._episodes.get(key)
        if ep is None:
            while len(self._episodes) >= self.max_episodes:
                self._evict()
            ep = _Episode(PoseInFrameChannel(fx.pose_topic(*key), context=self.context),
                          PosesInFrameChannel(fx.path_topic(*key), context=self.context), deque(maxlen=self.path_length))
            self._episodes[key] = ep
        else:
            self._episodes.move_to_end(key)
            if ep.done and u.step == 0:  # the episode id started again (a reset with the same seed and tag)
                ep.poses.clear()
        ep.done = u.done
        ep.poses.append(u.pose)
        now = time.time_ns()
        world = fx.world_frame(u.workspace)
        if ep.pose.has_sinks():
            _tf, pose = fx.pose_messages(u.pose, now, world=world, base=fx.base_frame(u.episode))
            ep.pose.log(pose, log_time=now)
        if ep.path.has_sinks():
            ep.path.log(fx.path_message(ep.poses, now, world=world), log_time=now)
        self._ask_map(u.workspace)

    def _evict(self) -> None:
        """Close the channels of the oldest finished episode, else of the one not heard from the longest."""
        key = next((k for k, e in self._episodes.items() if e.done), next(iter(self._episodes)))
        ep = self._episodes.pop(key)
        ep.pose.close()
        ep.path.close()

    def _ask_map(self, workspace: str) -> None:
        ws = self._workspaces.get(workspace)
        if ws is None:
            if self._info is None or len(self._workspaces) >= self.max_workspaces:
                return
            ws = self._workspaces[workspace] = _Workspace()
        elif ws.shown or (ws.asked_at is not None and time.monotonic() - ws.asked_at < INFO_RETRY_S):
            return
        ws.asked_at = time.monotonic()
        threading.Thread(target=self._fetch, args=(workspace,), name=f"live-view-info:{workspace}", daemon=True).start()

    def _fetch(self, workspace: str) -> None:
        try:
            info = self._info(workspace)
            messages = (fx.grid_message(info, None, world=fx.world_frame(workspace)),
                        fx.goal_message(info, None, world=fx.world_frame(workspace)))
        except Exception as exc:  # the simulator may be gone or slow: the poses go on without a map
            log.warning("no map of %s for the live view (asked again in %g s): %s", workspace, INFO_RETRY_S, exc)
            return
        self._post(("map", (workspace, messages)))

    def _show_map(self, workspace: str, messages) -> None:
        ws = self._workspaces[workspace]
        if ws.shown or self._closed:
            return
        grid, goal = messages
        now = time.time_ns()
        for channel, message in ((GridChannel(fx.live_grid_topic(workspace), context=self.context), grid),
                                 (SceneUpdateChannel(fx.live_goal_topic(workspace), context=self.context), goal)):
            ws.channels.append(channel)
            self._latched[channel.id()] = (channel, message)
            channel.log(message, log_time=now)
        ws.shown, ws.asked_at = True, None

    # -- replay --------------------------------------------------------------------------
    def adopt(self, channel) -> None:
        """Close ``channel`` with the view (a replay's channels)."""
        self._adopted.append(channel)

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the worker and the server and close every channel. Idempotent."""
        if self._closed:
            return
        self._closed = True
        while True:  # the stop marker must get in: make room
            try:
                self._queue.put_nowait(("stop", None))
                break
            except queue.Full:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    pass
        self._worker.join(timeout=5.0)
        self.server.stop()
        for ep in self._episodes.values():
            ep.pose.close()
            ep.path.close()
        for ws in self._workspaces.values():
            for channel in ws.channels:
                channel.close()
        for channel in self._adopted:
            channel.close()
        self._episodes.clear()
        self._latched.clear()
        self._adopted.clear()
        log.info("live view stopped")

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- replay ------------------------------------------------------------------------------------

def _reader(path: str | Path):
    try:
        from mcap.reader import make_reader
    except ImportError:
        raise ReplayError("replaying needs the mcap package (pip install mcap)") from None
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    try:
        reader = make_reader(stream)
        reader.get_header()
    except Exception as exc:  # the mcap reader raises McapError, EndOfFile, struct or value errors
        stream.close()
        raise ReplayError(f"{path} is not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    return stream, reader


def recording_channels(path: str | Path) -> dict[int, tuple[str, str, object]]:
    """The channels of an MCAP file, {id: (topic, message encoding, mcap Schema or None)}; raises
    ``ReplayError`` when it is missing or unreadable, or has more than ``MAX_REPLAY_CHANNELS``."""
    stream, reader = _reader(path)
    with stream:
        try:
            summary = reader.get_summary()
            if summary is not None:
                found = {cid: (c.topic, c.message_encoding, summary.schemas.get(c.schema_id)) for cid, c in summary.channels.items()}
            else:  # a file whose writer did not finish: read it through once
                found = {}
                for schema, c, _ in reader.iter_messages(log_time_order=False):
                    found.setdefault(c.id, (c.topic, c.message_encoding, schema))
                    if len(found) > MAX_REPLAY_CHANNELS:
                        break
        except Exception as exc:
            raise ReplayError(f"{path} is not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    if len(found) > MAX_REPLAY_CHANNELS:
        raise ReplayError(f"{path} has more than {MAX_REPLAY_CHANNELS} channels; the live view replays at most that many")
    return found


def replay(path: str | Path, view: LiveView, speed: float = 1.0, *, stop: threading.Event | None = None,
           wait_for: int = 0, wait_s: float | None = None) -> int:
    """Republish the messages of the MCAP file ``path`` on ``view``'s server, in log-time order and
    with their log times, spaced as their log times are divided by ``speed`` (0: as fast as
    possible); return how many were sent. It stops at the file's end, or when ``stop`` is set.

    Every channel of the file is advertised first; with ``wait_for`` > 0 the messages start once
    clients hold that many subscriptions (a message sent before a client subscribes reaches no one),
    or after ``wait_s`` seconds. Raises ``ReplayError`` when the file cannot be read."""
    if not speed >= 0:
        raise ValueError(f"speed must be 0 or more, got {speed}")
    stop = stop or threading.Event()
    made = {}
    for cid, (topic, encoding, schema) in recording_channels(path).items():
        fox_schema = None if schema is None else foxglove.Schema(name=schema.name, encoding=schema.encoding, data=bytes(schema.data))
        made[cid] = foxglove.Channel(topic, schema=fox_schema, message_encoding=encoding, context=view.context)
        view.adopt(made[cid])
    deadline = None if wait_s is None else time.monotonic() + wait_s
    while wait_for > 0 and view.subscriptions() < wait_for and not stop.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            break
        stop.wait(0.05)
    sent = 0
    stream, reader = _reader(path)
    with stream:
        t0 = w0 = None
        try:
            for _schema, c, m in reader.iter_messages(log_time_order=True):
                if stop.is_set():
                    break
                if t0 is None:
                    t0, w0 = m.log_time, time.monotonic()
                if speed > 0 and stop.wait(max(0.0, w0 + (m.log_time - t0) / 1e9 / speed - time.monotonic())):
                    break
                channel = made.get(c.id)
                if channel is None:  # a channel the summary did not list
                    if len(made) >= MAX_REPLAY_CHANNELS:
                        continue
                    made[c.id] = channel = foxglove.Channel(c.topic, message_encoding=c.message_encoding, context=view.context)
                    view.adopt(channel)
                channel.log(bytes(m.data), log_time=m.log_time)
                sent += 1
        except Exception as exc:  # a file cut short: what came before it was sent
            log.warning("%s: the replay stopped after %d messages: %s: %s", path, sent, type(exc).__name__, exc)
    log.info("replayed %d messages of %s", sent, path)
    return sent
