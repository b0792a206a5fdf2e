"""Running the ``lmdpgn`` command in tests: ``run`` calls ``services.cli.main`` in this process (what
``lmdpgn`` runs) and returns its exit code and its one line on stderr (``said``); ``lmdpgn`` runs it
as a whole process, for what needs one (a router, a service's process name)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from services import cli
from services.mesh.config import MeshConfig

ROOT = Path(__file__).resolve().parents[1]
"""the repository root, where ``python -m services.cli`` runs"""


def said(capsys) -> str:
    """The one line on stderr (asserting there is exactly one and no traceback)."""
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def run(argv: list[str], capsys) -> tuple[int, str]:
    code = cli.main(argv)
    return code, said(capsys)


def mesh_args(cfg: MeshConfig) -> list[str]:
    return ["--connect", cfg.connect[0], "--prefix", cfg.prefix]


def lmdpgn_env() -> dict[str, str]:
    """This process's environment without ``LMDPGN_*`` settings, so that the child takes its defaults."""
    return {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}


def lmdpgn(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=ROOT, env=lmdpgn_env(), capture_output=True,
                          text=True, timeout=timeout, check=False)
