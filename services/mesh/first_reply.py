"""Asking a service that may misbehave (a foreign planner): the first reply counts, at once.

``runtime.call`` trusts the service it asks: it takes Zenoh's default consolidation, which keeps
the *latest* reply of a key and holds replies back until the query ends. Against a student that
answers twice, that made the second reply count (a second reply of 13 actions for 4
maps ended a score with ``internal``); against one that answers and keeps the query open, the
answer waited out the whole timeout. ``ask_first`` asks without consolidation: the first reply is
returned as it arrives, and every later reply to the same query (until the query ends, at most
``timeout`` s) is handed to ``on_late`` from Zenoh's thread and otherwise ignored.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import zenoh

from protocol.codec import DecodeError, decode, encode
from protocol.common import ErrorReply
from protocol.keys import Endpoint
from services.mesh.runtime import TIMEOUT_PAYLOAD, NoReply, RemoteError

END_MARGIN_S = 2.0
"""how long past ``timeout`` to wait for Zenoh to end a query (it ends it at ``timeout`` itself)"""


class BadReply(ValueError):
    """The first reply does not decode as the endpoint's reply model (or as an ErrorReply)."""

    def __init__(self, key: str, error: DecodeError, what: str = "reply"):
        where = f" (field {error.field})" if error.field else ""
        super().__init__(f"its {what} does not decode{where}: {error.message}")
        self.key = key
        self.error = error


def _is_timeout(reply) -> bool:
    return reply.ok is None and reply.err.payload.to_bytes() == TIMEOUT_PAYLOAD


def ask_first(session: zenoh.Session, endpoint: Endpoint, request, *, timeout: float, prefix: str | None = None,
              on_late: Callable[[], None] = lambda: None, **params: str):
    """The first reply to ``request`` on ``endpoint``, decoded as its reply model.

    Raises ``NoReply`` (``"unmatched"``: nothing serves the key; ``"timeout"``: no reply within
    ``timeout`` s), ``RemoteError`` (the first reply is an ErrorReply) or ``BadReply`` (the first
    reply, or its ErrorReply, does not decode). Each later reply to the query calls ``on_late()``.
    """
    if not isinstance(request, endpoint.request):
        raise TypeError(f"{endpoint.template} takes {endpoint.request.__name__}, got {type(request).__name__}")
    key = endpoint.key(prefix, **params)
    arrived: queue.SimpleQueue = queue.SimpleQueue()
    lock = threading.Lock()
    seen = [0]

    def on_reply(reply) -> None:
        if _is_timeout(reply) and seen[0]:
            return  # the query ends at its timeout after a reply that did not close it: not a reply
        with lock:
            seen[0] += 1
            first = seen[0] == 1
        if first:
            arrived.put(reply)
        else:
            on_late()

    t0 = time.monotonic()
    session.get(key, zenoh.handlers.Callback(on_reply, lambda: arrived.put(None)), payload=encode(request),
                timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)
    try:
        reply = arrived.get(timeout=timeout + END_MARGIN_S)
    except queue.Empty:
        reply = None
    waited = time.monotonic() - t0
    if reply is None:
        if waited < 0.5 * timeout:  # the query ended at once with no reply: no queryable matched the key
            raise NoReply(f"nothing serves {key} (no queryable matched the key: the empty answer came after {waited:.2g} s)",
                          reason="unmatched")
        raise NoReply(f"no reply on {key} within {timeout:g} s")
    if reply.ok is not None:
        try:
            return decode(reply.ok.payload.to_bytes(), endpoint.reply)
        except DecodeError as exc:
            raise BadReply(key, exc) from None
    if _is_timeout(reply):
        raise NoReply(f"no reply on {key} within {timeout:g} s: the time ran out (it took the query but did not answer)")
    try:
        error = decode(reply.err.payload.to_bytes(), ErrorReply)
    except DecodeError as exc:
        raise BadReply(key, exc, "error reply") from None
    raise RemoteError(key, error)
