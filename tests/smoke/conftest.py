"""The smoke tests' fixture: ``lmdpgn demo`` in a child process (tests/smoke/demo_run.py)."""

from __future__ import annotations

import pytest

from tests.smoke.demo_run import Demo


@pytest.fixture
def demo(tmp_path):
    """``demo(*args)`` starts ``lmdpgn demo --profile quick *args`` in ``tmp_path``; whatever is
    still running at the test's end is killed."""
    started: list[Demo] = []
    yield lambda *args: started.append(Demo(tmp_path, *args)) or started[-1]
    for d in started:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
        d.kill_leftovers()
