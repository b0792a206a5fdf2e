"""The committed schema files, index and golden vectors match the models."""

from __future__ import annotations

import json
import subprocess
import sys

from protocol import export, keys
from protocol.codec import decode, encode
from protocol.examples import examples


def test_schema_check_passes_on_the_committed_files():
    out = subprocess.run([sys.executable, "-m", "services.cli", "schema", "--check"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_index_lists_every_endpoint():
    index = json.loads((export.SCHEMA_DIR / "index.json").read_text())
    listed = {e["key"] for e in index["endpoints"]}
    assert listed == {"lmdpgn/" + ep.template for ep in keys.ENDPOINTS}
    for e in index["endpoints"]:
        for f in (e["request"], e["reply"]):
            assert f is None or (export.SCHEMA_DIR / f).is_file()


def test_golden_vectors_decode_to_the_examples():
    for name, model in examples().items():
        if name in ("ObserveSpec",):
            continue
        raw = (export.VECTOR_DIR / f"{name}.msgpack").read_bytes()
        assert decode(raw, type(model)) == model
        assert encode(model) == raw
