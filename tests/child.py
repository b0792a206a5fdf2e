"""A child process a test starts: wait for it to come up, and stop it whatever happened."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable


def wait_live(proc: subprocess.Popen, live: Callable[[], bool], what: str, output: Callable[[], str],
              timeout: float = 60.0, poll_s: float = 0.05) -> None:
    """Return once ``live()``; fail, with the child's last output, if it exits or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while not live():
        assert proc.poll() is None, f"the child exited ({proc.returncode}):\n{output()[-3000:]}"
        assert time.monotonic() < deadline, f"no {what} within {timeout:g} s:\n{output()[-3000:]}"
        time.sleep(poll_s)


def stop(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``grace_s``; returns once it is gone."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(grace_s)
