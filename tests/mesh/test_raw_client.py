"""A client that imports nothing of the project talks to the real simulator service."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "raw_client" / "raw_client.py"


def test_raw_msgpack_client_gets_replies_and_a_named_error(sim, mesh_cfg):
    out = subprocess.run([sys.executable, str(SCRIPT), "--connect", mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix],
                         capture_output=True, text=True, timeout=60, cwd="/")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["grid_shape"] == [60, 100]
    assert result["fpv_shape"] == [2, 32, 32, 3]
    assert result["bad_step"]["code"] == "bad_request" and result["bad_step"]["field"] == "actions.0"


def test_raw_client_imports_nothing_of_the_project():
    import ast

    tree = ast.parse(SCRIPT.read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"__future__", "argparse", "json", "msgpack", "numpy", "zenoh"}
