"""Waiting for a lost service: one bounded back-off for every client job of the mesh.

A job (``lmdpgn eval``, the trainers, the transfer module, ``lmdpgn ranks``) that loses a service
- nothing serves the key any more, no reply in time, or the service answers ``not_ready`` -
says so in one sentence in the log, waits ``BACKOFF_S`` (0.5 s doubling to 8 s: about a minute
in all, long enough for ``make up`` to restart a service, short enough that a job with a dead
mesh ends on its own) and asks again; once the service answers it says so and goes on. After the
last wait it raises ``ServiceLost``, which the CLI turns into one sentence and exit code 1.

Only a service that has answered this job is waited for (``seen``): one that never answered is a
setup mistake (not started, no model yet), said at once, not after a minute.

A refusal that waiting does not change (``bad_request``, ``version_mismatch``, ``internal``, a
``not_found`` other than lost episodes) is raised at once. Lost episodes (a restarted simulator
answers ``not_found`` on field ``episodes``) are the caller's to re-create: ``retrying`` calls
its ``recover`` (services/mesh/replay.py re-creates them with the same seeds and actions).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from services.mesh.runtime import NoReply, RemoteError

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

T = TypeVar("T")

BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0)
"""seconds to wait before each new try after a service was lost: 55.5 s in all, then give up"""

_default_backoff = BACKOFF_S


def backoff_for(patience_s: float) -> tuple[float, ...]:
    """The waits of ``BACKOFF_S`` (then 8 s each) that add up to ``patience_s`` seconds, the last cut short."""
    out: list[float] = []
    left = float(patience_s)
    for wait in (*BACKOFF_S, *([BACKOFF_S[-1]] * 10_000)):
        if left <= 1e-9:
            break
        out.append(min(wait, left))
        left -= out[-1]
    return tuple(out)


def set_patience(patience_s: float) -> None:
    """Set the process's back-off (``lmdpgn --patience``): what every wait uses unless given its own."""
    global _default_backoff
    _default_backoff = backoff_for(patience_s)


class ServiceLost(NoReply):
    """A service stayed lost through the whole back-off: the job gives up (exit code 1)."""

    def __init__(self, what: str, waited_s: float, cause: Exception):
        super().__init__(f"gave up on {what} after waiting {waited_s:.0f} s for it: {cause}")
        self.what = what
        self.waited_s = waited_s
        self.cause = cause


def episodes_lost(exc: Exception) -> bool:
    """A simulator that no longer knows the episodes asked for (it restarted, or dropped them):
    ``not_found`` on field ``episodes``, or on a ``step`` key."""
    return isinstance(exc, RemoteError) and exc.code.value == "not_found" and (
        (exc.field or "").startswith("episodes") or str(exc.key).endswith("/step"))


def is_lost(exc: Exception) -> bool:
    """A failure that waiting may cure: no reply, ``not_ready``, or lost episodes."""
    if isinstance(exc, ServiceLost):
        return False
    if isinstance(exc, NoReply):
        return True
    return isinstance(exc, RemoteError) and (exc.code.value == "not_ready" or episodes_lost(exc))


def on_lost(exc: Exception, attempt: int, what: str = "a service", backoff: tuple[float, ...] | None = None,
            waited_s: float | None = None) -> float:
    """The seconds to wait before try ``attempt + 1`` after ``exc`` (attempt counts from 1), logged;
    raise ``exc`` when waiting will not cure it, ``ServiceLost`` when the back-off (default: the
    process's, ``set_patience``) is spent."""
    backoff = _default_backoff if backoff is None else backoff
    if not is_lost(exc):
        raise exc
    if attempt > len(backoff):
        raise ServiceLost(what, sum(backoff) if waited_s is None else waited_s, exc) from None
    wait = backoff[attempt - 1]
    if attempt == 1:
        log.warning("lost %s (%s); waiting for it to come back (bounded back-off, %g s at most)", what, exc, sum(backoff))
    log.warning("retrying %s in %.1f s (try %d of %d)", what, wait, attempt + 1, len(backoff) + 1)
    return wait


def service_label(service: str, workspace: str | None = None) -> str:
    """How logs and ``seen`` name a service: ``the sim service (apartment)``."""
    return f"the {service} service" + (f" ({workspace})" if workspace else "")


def retrying(fn: Callable[[], T], what: str, *, seen: set[str] | None = None, recover: Callable[[], None] | None = None,
             stateful: bool = False, backoff: tuple[float, ...] | None = None, stop: threading.Event | None = None,
             answers_are_final: bool = False) -> T:
    """``fn()``, asked again with the back-off while its service ``what`` is lost.

    With ``seen`` (the job's set of services that have answered), a service not in it is not
    waited for: its failure is raised at once; its first answer adds it. ``recover`` runs before
    the next try once the service answers again: after lost episodes and, when ``stateful`` (a
    step: a timed-out step may have moved the episodes all the same), after any loss. Its own
    failures count as tries. ``stop`` (set by SIGTERM) ends the waiting at once with ``ServiceLost``.
    With ``answers_are_final`` only silence is waited for: an error reply, ``not_ready`` included, is
    raised at once.
    """
    attempt = 0
    must_recover = False
    t0 = time.monotonic()
    while True:
        try:
            if must_recover and recover is not None:
                recover()
                must_recover = False
            out = fn()
            if seen is not None:
                seen.add(what)
            if attempt:
                log.warning("%s answers again after %.1f s; going on", what, time.monotonic() - t0)
            return out
        except (NoReply, RemoteError) as exc:
            if (episodes_lost(exc) and recover is None) or (seen is not None and what not in seen) \
                    or (answers_are_final and isinstance(exc, RemoteError)):
                raise
            attempt += 1
            wait = on_lost(exc, attempt, what, backoff, waited_s=time.monotonic() - t0)
            must_recover = must_recover or episodes_lost(exc) or stateful
            if stop is not None:
                if stop.wait(wait):
                    raise ServiceLost(what, time.monotonic() - t0, exc) from None
            else:
                time.sleep(wait)
