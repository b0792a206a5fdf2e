"""``lmdpgn demo`` as a person runs it, for the smoke tests: a child process on its own free port and
key prefix, with its data, run and report folders under a test's folder (which is also its working
directory, so that the services' geodesic cache stays there), its stdout collected line by line.

Bounded: ``wait`` sends SIGTERM past its timeout (the demo stops its services), then SIGKILL, and
the ``demo`` fixture (tests/smoke/conftest.py) kills whatever the pid files still name, so that no
service outlives a test.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.conftest import free_port

PLANNERS = {"random", "teacher", "student:mlp", "oracle"}
"""the planners every demo scores"""


class Demo:
    """``lmdpgn demo --profile quick [args]`` in a child process, its stdout collected line by line."""

    def __init__(self, root: Path, *args: str):
        self.root = root
        port = free_port()
        argv = [sys.executable, "-m", "services.cli", "demo", "--profile", "quick", "--connect", f"tcp/127.0.0.1:{port}",
                "--prefix", f"smoke{port}", "--data-dir", str(root / "data"), "--run-dir", str(root / "run"),
                "--runs-dir", str(root / "runs"), *args]
        env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
        self.proc = subprocess.Popen(argv, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.seen = threading.Condition()
        self._stderr: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, self._stderr), daemon=True).start()

    def _read(self, stream, into: list[str]) -> None:
        for line in stream:
            with self.seen:
                into.append(line.rstrip("\n"))
                self.seen.notify_all()

    def wait_line(self, needle: str, timeout: float) -> bool:
        with self.seen:
            return self.seen.wait_for(lambda: any(needle in ln for ln in self.lines) or self.proc.poll() is not None, timeout)

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)  # the demo stops its services on SIGTERM
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            raise

    @property
    def output(self) -> str:
        time.sleep(0.2)  # let the readers drain
        return "\n".join(self.lines) + "\n--- stderr ---\n" + "\n".join(self._stderr[-40:])

    @property
    def stages(self) -> list[str]:
        """The stage lines' names and details, in order ("   12.3 s  name  detail")."""
        return [m.group(1) for ln in self.lines if (m := re.match(r"^\s*\d+\.\d s  (.*)$", ln))]

    def leftovers(self) -> list[tuple[str, int]]:
        """(name, pid) of every pid file left in the run folder whose process lives."""
        out = []
        for pid_file in (self.root / "run").glob("*.pid"):
            pid = int(pid_file.read_text())
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                continue
            out.append((pid_file.stem, pid))
        return out

    def kill_leftovers(self) -> None:
        for _, pid in self.leftovers():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
