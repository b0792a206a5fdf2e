"""``lmdpgn view``: what the mesh does now, live in Foxglove, or the replay of a recording.

Live: a Foxglove WebSocket server on 127.0.0.1 (``services/record/live.py``) fed by a subscription to
``sim/*/pose/*``; each workspace's map comes from ``sim/{ws}/info``. It declares nothing but that
subscriber (no token, no queryable), so stopping it (Ctrl-C, SIGTERM) leaves the mesh as it was;
the simulator publishes poses only while someone listens. With ``--replay`` it opens no session.
"""

from __future__ import annotations

import logging
import threading

from services.cli.common import UsageError, float_range, int_range, mesh_args, mesh_config, mesh_session

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


def _open_view(port: int, **kw):
    from services.record.live import LiveView

    try:
        return LiveView(port, **kw)
    except RuntimeError as exc:  # the SDK's FoxgloveError: the port is taken or not ours to bind
        raise UsageError(f"--port {port}: cannot listen on 127.0.0.1:{port} ({' '.join(str(exc).split())})") from None


def _announce(view) -> None:
    url = view.server.app_url() or ""
    log.info("Foxglove: open ws://127.0.0.1:%d (Open connection > Foxglove WebSocket)%s; Ctrl-C stops", view.port,
             f", or {url}" if url else "")


def run_view(a):
    from services.mesh.runtime import wait_for_signal
    from services.record.live import ReplayError, recording_channels, replay

    stop = threading.Event()
    if a.replay:
        try:
            recording_channels(a.replay)  # a missing or unreadable file is said before the server starts
        except ReplayError as exc:
            raise UsageError(f"--replay {exc}") from None
        with _open_view(a.port) as view:
            _announce(view)
            log.info("the replay of %s starts when a client subscribes", a.replay)
            sent = []

            def play() -> None:
                try:
                    sent.append(replay(a.replay, view, a.speed, stop=stop, wait_for=1))
                except ReplayError as exc:
                    log.error("%s", exc)
                finally:
                    stop.set()

            player = threading.Thread(target=play, name="replay", daemon=True)
            player.start()
            wait_for_signal(stop)
            stop.set()
            player.join(timeout=5.0)
        if not sent:
            return 1
        print(f"replayed {sent[0]} messages of {a.replay}")
        return 0

    from protocol import keys
    from protocol.sim import InfoRequest
    from services.mesh.runtime import ask, subscribe

    prefix = mesh_config(a).prefix
    with mesh_session(a) as session:
        def info(workspace: str):
            return ask(session, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=10.0, prefix=prefix, workspace=workspace)

        with _open_view(a.port, info=info) as view:
            subscriber = subscribe(session, keys.SIM_POSE, view.feed, prefix=prefix)
            try:
                _announce(view)
                wait_for_signal(stop)
            finally:
                subscriber.undeclare()  # before the session closes: a callback left declared hangs the exit
    return 0


def add(sub) -> None:
    s = sub.add_parser("view", help="a live view of the mesh in Foxglove (WebSocket on 127.0.0.1), or a recording's replay")
    s.add_argument("--port", type=int_range(0, 65535), default=8765,
                   help="the port of the Foxglove WebSocket server on 127.0.0.1 (default 8765; 0: a free one, logged)")
    s.add_argument("--replay", metavar="FILE.mcap", help="replay this recording (`lmdpgn eval --record DIR`) instead of the mesh: "
                   "it starts when a client subscribes and ends with the file")
    s.add_argument("--speed", type=float_range(0, 1000), default=1.0,
                   help="--replay: times real time (default 1: as recorded, a second per simulator step; 0: as fast as possible)")
    mesh_args(s)
    s.set_defaults(fn=run_view)
