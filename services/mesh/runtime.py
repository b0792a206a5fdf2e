"""serve / call / liveliness / shutdown: the runtime every service uses. No domain logic.

- ``Service`` holds what must live while a service runs: its session, liveliness token,
  queryables, worker threads and counters. Each endpoint gets its own worker thread fed by a
  Zenoh FIFO channel, so that pure-Python work behind one endpoint does not stall the others
  inside Zenoh's callback thread.
- Every query is answered exactly once: a reply, or an ``ErrorReply`` through ``reply_err``.
  The query is then dropped at once (``query.drop()``): a query object kept alive delays the
  final reply and makes the caller wait out its whole timeout.
- ``call`` returns the reply model or raises ``RemoteError`` (the service answered an
  ErrorReply) or ``NoReply`` (nothing answered in time).
"""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numpy as np
import zenoh
from pydantic import BaseModel

from protocol import keys
from protocol.codec import DecodeError, decode, decode_error, encode
from protocol.common import ErrorCode, ErrorReply, NDArray
from protocol.keys import Endpoint
from protocol.mesh import HealthReply, HealthRequest
from services.core.arrays import array_problem

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

R = TypeVar("R", bound=BaseModel)

__version__ = "0.1.0"


class ServiceError(Exception):
    """Raised by a handler to answer an ErrorReply with this code, message and field."""

    def __init__(self, code: ErrorCode | str, message: str, field: str | None = None):
        super().__init__(message)
        self.code = ErrorCode(code)
        self.message = message
        self.field = field


def check_array(a: NDArray, field: str, dtype: str | tuple[str, ...], shape: tuple[int | str, ...],
                n: tuple[int, int] | None = None, why: str = "") -> np.ndarray:
    """``a`` as numpy if it fits (services/core/arrays.py says how), else ``bad_request`` naming ``field``."""
    if problem := array_problem(a, field, dtype, shape, n, why):
        raise ServiceError("bad_request", problem, field)
    return a.to_numpy()


class RemoteError(RuntimeError):
    """The service answered with an ErrorReply."""

    def __init__(self, key: str, error: ErrorReply):
        where = f" (field {error.field})" if error.field else ""
        super().__init__(f"{key}: {error.code.value}{where}: {error.message}")
        self.key = key
        self.error = error
        self.code = error.code
        self.field = error.field


class NoReply(TimeoutError):
    """Nothing answered a query. ``reason``: ``"unmatched"`` (no queryable matched the key: the
    empty answer comes at once) or ``"timeout"`` (the time ran out)."""

    def __init__(self, message: str, reason: str = "timeout"):
        super().__init__(message)
        self.reason = reason


def host_name() -> str:
    """This host's name as it goes into a key (``instance_id``) and into ``HealthReply.host``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"


def instance_id() -> str:
    """A per-process instance name usable inside a key: host and pid."""
    return f"{host_name()}-{os.getpid()}"


def _serve_hint(key: str) -> str:
    from services.mesh.table import by_segment

    # the prefix may be any 1-4 chunks: the first chunk that is a service's key segment names it
    for segment in str(key).split("/"):
        row = by_segment(segment)
        if row is not None:
            return row.serve_hint
    return "the service for this key"


TIMEOUT_PAYLOAD = b"Timeout"
"""What Zenoh sends as an error reply when a query's time runs out (docs/design.md §10)."""


def call(session: zenoh.Session, key: str, request: BaseModel, reply_model: type[R], timeout: float = 10.0) -> R:
    """Send ``request`` to ``key`` and return the first reply, decoded as ``reply_model``.

    Raises ``RemoteError`` when the service answers an ErrorReply, ``NoReply`` when nothing
    answers: at once when no queryable matches the key, or when ``timeout`` seconds run out.
    """
    t0 = time.monotonic()
    replies = session.get(key, payload=encode(request), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            try:
                return decode(reply.ok.payload.to_bytes(), reply_model)
            except DecodeError as exc:
                raise RemoteError(key, ErrorReply(code=ErrorCode.internal, message=f"reply does not decode: {exc.message}",
                                                  field=exc.field)) from None
        payload = reply.err.payload.to_bytes()
        if payload == TIMEOUT_PAYLOAD:
            raise NoReply(f"no reply on {key} within {timeout:g} s: the time ran out (a service took the query "
                          "but did not answer in time)")
        raise RemoteError(key, decode_error(payload))
    waited = time.monotonic() - t0
    if waited < 0.5 * timeout:  # an empty answer at once: no queryable matched the key
        raise NoReply(f"nothing serves {key}; is `{_serve_hint(key)}` running? (no queryable matched the key: "
                      f"the empty answer came after {waited:.2g} s)", reason="unmatched")
    raise NoReply(f"no reply on {key} within {timeout:g} s: the time ran out; is `{_serve_hint(key)}` running?")


def ask(session: zenoh.Session, endpoint: Endpoint, request: BaseModel, *, timeout: float = 10.0,
        prefix: str | None = None, **params: str):
    """``call`` an endpoint by its ``Endpoint``: the key from its template and ``params``, the
    reply decoded as the endpoint's reply model (checked that ``request`` is its request model)."""
    if endpoint.kind != "query" or endpoint.reply is None:
        raise ValueError(f"{endpoint.template} is not a query endpoint")
    if not isinstance(request, endpoint.request):
        raise TypeError(f"{endpoint.template} takes {endpoint.request.__name__}, got {type(request).__name__}")
    return call(session, endpoint.key(prefix, **params), request, endpoint.reply, timeout=timeout)


def publish(session: zenoh.Session, endpoint: Endpoint, message: BaseModel, *, prefix: str | None = None,
            **params: str) -> None:
    """Put ``message`` on a publish endpoint's key (checked that it is the endpoint's model)."""
    if endpoint.kind != "publish" or endpoint.reply is None:
        raise ValueError(f"{endpoint.template} is not a publish endpoint")
    if not isinstance(message, endpoint.reply):
        raise TypeError(f"{endpoint.template} carries {endpoint.reply.__name__}, got {type(message).__name__}")
    session.put(endpoint.key(prefix, **params), encode(message))


def subscribe(session: zenoh.Session, endpoint: Endpoint, callback: Callable[[BaseModel], object], *,
              prefix: str | None = None, **params: str) -> zenoh.Subscriber:
    """Call ``callback(message)`` for every sample on a publish endpoint's key, ``*`` for each
    parameter not given, the sample decoded as the endpoint's model; one that does not decode is
    skipped with a log line. Undeclare the returned subscriber before closing the session."""
    if endpoint.kind != "publish" or endpoint.reply is None:
        raise ValueError(f"{endpoint.template} is not a publish endpoint")
    model = endpoint.reply

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            message = decode(sample.payload.to_bytes(), model)
        except DecodeError as exc:
            log.warning("%s: skipped a sample that is not a %s: %s", sample.key_expr, model.__name__, exc.message)
            return
        callback(message)

    return session.declare_subscriber(endpoint.pattern(prefix, **params), on_sample)


class Service:
    """One running service instance on the mesh."""

    def __init__(self, session: zenoh.Session, service: str, instance: str | None = None,
                 prefix: str | None = None, channel_size: int = 1024):
        self.session = session
        self.service = keys.check_param("service", service)
        self.instance = keys.check_param("instance", instance or instance_id())
        self.prefix = keys.prefix(prefix)
        self.started = time.monotonic()
        self.workspaces: list[str] = []
        self.requests = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._channel_size = channel_size
        self._queryables: list[zenoh.Queryable] = []
        self._threads: list[threading.Thread] = []
        self._pools: list[ThreadPoolExecutor] = []
        self._publishers: list[zenoh.Publisher] = []
        self._endpoints: list[str] = []
        self._closed = False
        self._token: zenoh.LivelinessToken | None = None
        self.serve(keys.HEALTH, self._health, key_expr=keys.HEALTH.key(self.prefix, service=self.service, instance=self.instance))

    def ready(self) -> None:
        """Declare the instance live (``alive/{service}/{instance}``); call it after the last
        ``serve``. Idempotent.

        The token goes last because a client that sees it will query at once: declarations
        travel in order on this session's link, so a router that shows the token already routes
        every queryable declared before it. A token declared first left a window in which a
        client found the service live and its endpoint unmatched (a CI failure).
        """
        if self._token is None and not self._closed:
            self._token = self.session.liveliness().declare_token(keys.ALIVE.key(self.prefix, service=self.service,
                                                                                  instance=self.instance))
            log.info("%s/%s up", self.service, self.instance)

    # -- serving -------------------------------------------------------------------------
    def serve(self, endpoint: Endpoint, handler: Callable[..., BaseModel], key_expr: str | None = None, workers: int = 1,
              **fixed: str) -> str:
        """Answer ``endpoint`` queries with ``handler(request, **key_params)``.

        ``key_expr`` defaults to the endpoint's pattern with ``fixed`` parameters filled in and
        ``*`` for the rest; the handler receives every parameter parsed from the query's key.
        ``workers`` > 1 answers up to that many of the endpoint's queries at once (a thread pool
        fed by the endpoint's receiving thread, which waits while all are busy), for a handler that
        may wait on another service: one query's wait then does not hold up the next.
        """
        if endpoint.kind != "query" or endpoint.request is None:
            raise ValueError(f"{endpoint.template} is not a query endpoint")
        ke = key_expr or endpoint.pattern(self.prefix, **fixed)
        queryable = self.session.declare_queryable(ke, zenoh.handlers.FifoChannel(self._channel_size), complete=True)
        pool = None
        if workers > 1:
            pool = ThreadPoolExecutor(workers, thread_name_prefix=f"serve:{ke}")
            self._pools.append(pool)
        worker = threading.Thread(target=self._work, args=(queryable, endpoint, handler, pool, workers),
                                  name=f"serve:{ke}", daemon=True)
        self._queryables.append(queryable)
        self._threads.append(worker)
        self._endpoints.append(ke)
        worker.start()
        return ke

    def _work(self, queryable: zenoh.Queryable, endpoint: Endpoint, handler: Callable[..., BaseModel],
              pool: ThreadPoolExecutor | None = None, workers: int = 1) -> None:
        # Iterate rather than call queryable.recv(): a blocked recv() holds a borrow on the
        # queryable and makes undeclare() fail ("Already borrowed"); the iteration ends when
        # the queryable is undeclared.
        free = threading.BoundedSemaphore(workers)  # queries wait in Zenoh's channel, not in the pool

        def answer(query: zenoh.Query) -> None:
            try:
                self._answer(query, endpoint, handler)
            finally:
                query.drop()
                free.release()

        for query in queryable:
            free.acquire()
            if pool is None:
                answer(query)
            else:
                try:
                    pool.submit(answer, query)
                except RuntimeError:  # the service is closing
                    query.drop()
                    free.release()

    def _answer(self, query: zenoh.Query, endpoint: Endpoint, handler: Callable[..., BaseModel]) -> None:
        key = str(query.key_expr)
        error: ErrorReply | None = None
        payload = b""
        try:
            # the key first: a wildcard or unsafe parameter is named before the payload is read
            params = endpoint.parse(key, self.prefix)
            request = decode(query.payload.to_bytes() if query.payload is not None else b"", endpoint.request)
            reply = handler(request, **params)
            if endpoint.reply is not None and not isinstance(reply, endpoint.reply):
                raise TypeError(f"handler returned {type(reply).__name__}, expected {endpoint.reply.__name__}")
            payload = encode(reply)
        except keys.KeyParamError as exc:
            error = ErrorReply(code=ErrorCode.bad_request, message=str(exc), field=exc.field)
        except DecodeError as exc:
            error = exc.to_reply()
        except ServiceError as exc:
            error = ErrorReply(code=exc.code, message=exc.message, field=exc.field)
        except Exception as exc:  # a handler bug must not kill the service: log it, answer internal
            log.exception("handler for %s failed", key)
            error = ErrorReply(code=ErrorCode.internal, message=f"{type(exc).__name__}: {exc}")
        with self._lock:
            self.requests += 1
            if error is not None:
                self.errors += 1
        try:
            if error is None:
                query.reply(query.key_expr, payload)
            else:
                log.info("%s: %s %s %s", key, error.code.value, error.field or "", error.message)
                query.reply_err(encode(error))
        except Exception:
            log.exception("could not send the reply on %s", key)

    def _health(self, _request: HealthRequest, **_params: str) -> HealthReply:
        with self._lock:
            requests, errors = self.requests, self.errors
        return HealthReply(service=self.service, instance=self.instance, version=__version__,
                           uptime_s=time.monotonic() - self.started, workspaces=list(self.workspaces),
                           requests=requests, errors=errors, endpoints=list(self._endpoints), host=host_name(), pid=os.getpid())

    def publisher(self, key_expr: str) -> zenoh.Publisher:
        pub = self.session.declare_publisher(key_expr)
        self._publishers.append(pub)
        return pub

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare everything and close the session (a session left open with Python
        callbacks declared hangs the process at exit)."""
        if self._closed:
            return
        self._closed = True
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                log.debug("token already gone", exc_info=True)
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:
                log.debug("queryable already gone", exc_info=True)
        for p in self._publishers:
            try:
                p.undeclare()
            except Exception:
                log.debug("publisher already gone", exc_info=True)
        for t in self._threads:
            t.join(timeout=5.0)
        for pool in self._pools:
            pool.shutdown(wait=False, cancel_futures=True)
        self.session.close()
        log.info("%s/%s down", self.service, self.instance)

    def __enter__(self) -> "Service":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_for_signal(stop: threading.Event | None = None) -> None:
    """Block until SIGINT or SIGTERM (or ``stop`` is set). Call from the main thread."""
    stop = stop or threading.Event()
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def alive(session: zenoh.Session, prefix: str | None = None, service: str | None = None,
          timeout: float = 2.0) -> list[tuple[str, str]]:
    """Live (service, instance) pairs, from liveliness tokens."""
    out = []
    for reply in session.liveliness().get(keys.alive_pattern(prefix, service), timeout=timeout):
        if reply.ok is not None:
            p = keys.ALIVE.parse(str(reply.ok.key_expr), prefix)
            out.append((p["service"], p["instance"]))
    return sorted(set(out))


def wait_for(session: zenoh.Session, services: Iterable[str | tuple[str, str]], timeout: float = 30.0,
             prefix: str | None = None, poll_s: float = 0.05) -> None:
    """Return once every named service has at least one live instance, and every ``(service,
    instance)`` pair named is live itself (a new replica of a service already live); else raise NoReply."""
    wanted = set(services)
    deadline = time.monotonic() + timeout
    while True:
        pairs = alive(session, prefix, timeout=min(1.0, max(0.1, deadline - time.monotonic())))
        live = {s for s, _ in pairs} | set(pairs)
        if wanted <= live:
            return
        if time.monotonic() >= deadline:
            missing = sorted(w if isinstance(w, str) else "/".join(w) for w in wanted - live)
            raise NoReply(f"not live after {timeout:g} s: {', '.join(missing)}")
        time.sleep(poll_s)


def health_of(session: zenoh.Session, prefix: str | None = None, timeout: float = 2.0) -> list[HealthReply | tuple[str, str, str]]:
    """Health of every live instance; an instance whose health does not answer gives
    ``(service, instance, reason)`` instead (liveliness is not health)."""
    out: list[HealthReply | tuple[str, str, str]] = []
    for service, instance in alive(session, prefix, timeout=timeout):
        try:
            out.append(ask(session, keys.HEALTH, HealthRequest(), timeout=timeout, prefix=prefix, service=service, instance=instance))
        except (NoReply, RemoteError) as exc:
            out.append((service, instance, str(exc)))
    return out
