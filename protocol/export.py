"""Write (or check) the JSON Schemas, the endpoint index and the golden vectors.

``lmdpgn schema`` writes ``protocol/schema/*.json``, ``protocol/schema/index.json`` and
``protocol/vectors/*``; ``lmdpgn schema --check`` fails when the committed files differ from
what the models produce now.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import msgpack
from pydantic import BaseModel

from protocol.codec import encode, to_wire
from protocol.common import ErrorReply, Message
from protocol.examples import examples, refused
from protocol.keys import ENDPOINTS
from protocol.version import SCHEMA_VERSION

HERE = Path(__file__).resolve().parent
SCHEMA_DIR = HERE / "schema"
VECTOR_DIR = HERE / "vectors"


def message_models() -> list[type[BaseModel]]:
    """Every top-level message model: requests and replies of the endpoints, plus ErrorReply."""
    seen: dict[str, type[BaseModel]] = {"ErrorReply": ErrorReply}
    for ep in ENDPOINTS:
        for m in (ep.request, ep.reply):
            if m is not None:
                seen[m.__name__] = m
    return [seen[k] for k in sorted(seen)]


def _json_bytes(obj):
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode("ascii")
    if isinstance(obj, dict):
        return {k: _json_bytes(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_bytes(v) for v in obj]
    if hasattr(obj, "value"):
        return obj.value
    return obj


def _dumps(obj) -> str:
    # keys in the order the models define them (schema_version first): the order msgpack maps carry
    return json.dumps(obj, indent=2) + "\n"


def expected_files() -> dict[str, bytes]:
    """Relative path (under protocol/) -> exact file content."""
    files: dict[str, bytes] = {}
    for m in message_models():
        schema = m.model_json_schema(mode="validation")
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        schema["$id"] = f"{m.__name__}.json"
        files[f"schema/{m.__name__}.json"] = _dumps(schema).encode()
    index = {
        "schema_version": SCHEMA_VERSION,
        "prefix_default": "lmdpgn",
        "encoding": ("msgpack map of the model's fields; bytes as bin; arrays {dtype, shape, data}; "
                     "errors as Zenoh error replies carrying ErrorReply"),
        "endpoints": [
            {
                "key": "lmdpgn/" + ep.template,
                "kind": ep.kind,
                "request": f"{ep.request.__name__}.json" if ep.request else None,
                "reply": f"{ep.reply.__name__}.json" if ep.reply else None,
                "error": "ErrorReply.json" if ep.kind == "query" else None,
                "doc": ep.doc,
                "available": not ep.planned,
            }
            for ep in ENDPOINTS
        ],
    }
    files["schema/index.json"] = _dumps(index).encode()
    ex = examples()
    missing = [m.__name__ for m in message_models() if m.__name__ not in ex]
    if missing:
        raise RuntimeError(f"protocol/examples.py has no example of {missing}")
    for name, model in sorted(ex.items()):
        if not isinstance(model, Message):
            continue
        files[f"vectors/{name}.msgpack"] = encode(model)
        files[f"vectors/{name}.json"] = _dumps(_json_bytes(to_wire(model))).encode()
    # payloads that must be refused (strict wire types): each a msgpack file, listed in index.json
    cases = refused()
    for case in cases:
        files[f"vectors/refused/{case['name']}.msgpack"] = msgpack.packb(case["wire"], use_bin_type=True)
    files["vectors/refused/index.json"] = _dumps({
        "doc": "each payload must be refused with an ErrorReply of this code naming this field (a dotted path); "
               "'value' is the field's wrong value as msgpack carries it (1.0 is a msgpack float, not an integer); "
               "'missing': the payload lacks the field",
        "refused": [{"file": f"{c['name']}.msgpack", "model": c["model"], "field": c["field"], "code": "bad_request",
                     **({"value": _json_bytes(_value_at(c["wire"], c["field"]))} if _has(c["wire"], c["field"])
                        else {"missing": True})} for c in cases],
    }).encode()
    return files


def _value_at(wire: dict, path: str):
    node = wire
    for p in path.split("."):
        node = node[int(p)] if isinstance(node, list) else node[p]
    return node


def _has(wire: dict, path: str) -> bool:
    try:
        _value_at(wire, path)
    except (KeyError, IndexError):
        return False
    return True


def _files_under(d: Path) -> list[Path]:
    return sorted(p for p in d.rglob("*") if p.is_file())


def write() -> list[str]:
    files = expected_files()
    for d in (SCHEMA_DIR, VECTOR_DIR):
        d.mkdir(exist_ok=True)
        for old in _files_under(d):
            if old.relative_to(HERE).as_posix() not in files:
                old.unlink()
    for rel, content in files.items():
        (HERE / rel).parent.mkdir(parents=True, exist_ok=True)
        (HERE / rel).write_bytes(content)
    return sorted(files)


def check() -> list[str]:
    """Problems: files missing, stale or extra. Empty when the committed files are current."""
    files = expected_files()
    problems = []
    for rel, content in files.items():
        p = HERE / rel
        if not p.is_file():
            problems.append(f"missing protocol/{rel}")
        elif p.read_bytes() != content:
            problems.append(f"stale protocol/{rel}")
    for d in (SCHEMA_DIR, VECTOR_DIR):
        if d.is_dir():
            for p in _files_under(d):
                if p.relative_to(HERE).as_posix() not in files:
                    problems.append(f"extra protocol/{p.relative_to(HERE).as_posix()}")
    return problems
