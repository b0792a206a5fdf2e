"""The wire contract, read at run time from ``protocol/schema/*.json`` as a foreign client would.

Nothing here knows a message by heart: field order, types, required fields, defaults and bounds
all come from the JSON Schema files, so a change of the contract reaches this client without an
edit (the example once carried a hand-copied table of fields that drifted; issue 19, item 3).

- ``encode(model, **fields)``: one msgpack map, keys in the order of the schema's ``properties``
  (``schema_version`` first), each field not given written as its default (nil included) where
  the schema has one, checked against the schema before it is sent;
- ``decode(payload, model)``: the map of a reply or request, refused with a ``WireError`` (an
  ``ErrorReply``'s code, sentence and dotted field) where it breaks the schema; defaults filled;
- ``ask(session, key, request, reply_model, timeout)``: one Zenoh query, its reply decoded;
- ``serve(session, key, request_model, handler)``: a queryable that decodes each query, answers
  the handler's bytes, or its ``WireError`` as an error reply carrying an ``ErrorReply``;
- ``key(template, prefix, **params)``: a key of ``index.json``'s endpoints, the prefix replaced.

It checks the subset of JSON Schema (2020-12) the exported files use: type, const, enum, minimum,
maximum, maxItems, items, properties, required, additionalProperties, anyOf, oneOf, allOf, $ref.
What a schema says only in words (an NDArray's dtype and shape per field) the caller checks.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from pathlib import Path

import msgpack
import numpy as np
import zenoh

log = logging.getLogger("wire")
SCHEMA_DIR = Path(__file__).resolve().parents[2] / "protocol" / "schema"
MAX_PAYLOAD_BYTES = 80 * 1024 * 1024
TYPES = {"object": dict, "array": list, "boolean": bool, "null": type(None), "string": (str, bytes),
         "integer": int, "number": (int, float)}


class WireError(Exception):
    """A message that breaks the contract: the code, sentence and dotted field of an ErrorReply."""

    def __init__(self, code: str, message: str, field: str | None = None):
        super().__init__(message)
        self.code, self.message, self.field = code, message, field


class NoReply(Exception):
    """Nothing answered a query in time."""


class Wire:
    """The schema files of one folder: ``Wire()`` reads ../../protocol/schema beside this file."""

    def __init__(self, folder: str | Path | None = None):
        self.folder = Path(folder) if folder else SCHEMA_DIR
        self.index = json.loads((self.folder / "index.json").read_text())
        self.version = self.index["schema_version"]
        self._schemas: dict[str, dict] = {}

    def schema(self, model: str) -> dict:
        if model not in self._schemas:
            self._schemas[model] = json.loads((self.folder / f"{model}.json").read_text())
        return self._schemas[model]

    def key(self, template: str, prefix: str, **params: str) -> str:
        default = self.index["prefix_default"]
        if not any(e["key"] == f"{default}/{template}" for e in self.index["endpoints"]):
            raise KeyError(f"{template} is not an endpoint of {self.folder / 'index.json'}")
        return f"{prefix}/{template}".format(**params)

    def message(self, model: str, /, **fields) -> dict:
        """The map of one message in schema order; ValueError where it would break the schema."""
        schema = self.schema(model)
        unknown = set(fields) - set(schema["properties"])
        if unknown:
            raise ValueError(f"{model} has no field(s) {sorted(unknown)}")
        out = {"schema_version": self.version}
        for name, prop in schema["properties"].items():
            if name in fields:
                out[name] = _plain(fields[name])
            elif "default" in prop:
                out[name] = prop["default"]
        try:
            self.check(model, out)
        except WireError as exc:
            raise ValueError(f"{model} would break its schema: {exc.message}") from None
        return out

    def encode(self, model: str, /, **fields) -> bytes:
        return msgpack.packb(self.message(model, **fields), use_bin_type=True)

    def decode(self, payload: bytes, model: str) -> dict:
        """A checked message, the schema's defaults filled in."""
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise WireError("bad_request", f"{len(payload)} bytes is over the limit of {MAX_PAYLOAD_BYTES}")
        try:
            raw = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES,
                                  max_str_len=1 << 20, max_array_len=1_000_000, max_map_len=10_000)
        except (ValueError, TypeError) as exc:  # msgpack's errors for bad input are ValueErrors
            raise WireError("bad_request", f"not msgpack ({type(exc).__name__}); expected a {model} map") from None
        self.check(model, raw)
        props = self.schema(model)["properties"]
        return {name: raw.get(name, prop.get("default")) for name, prop in props.items()}

    def ask(self, session, key: str, request: bytes, reply_model: str, timeout: float) -> dict:
        """One query on a zenoh session: the checked reply; WireError carrying an error reply's
        ErrorReply, or ``internal`` for a reply that breaks the schema; NoReply when none came."""
        for reply in session.get(key, payload=request, timeout=timeout):
            if reply.ok is not None:
                try:
                    return self.decode(reply.ok.payload.to_bytes(), reply_model)
                except WireError as exc:
                    raise WireError("internal", f"the reply of {key} breaks the schema: {exc.message}") from None
            body = reply.err.payload.to_bytes()
            if body == b"Timeout":  # what Zenoh itself answers when the query's time runs out
                break
            try:
                err = self.decode(body, "ErrorReply")
            except WireError as exc:
                raise WireError("internal", f"{key} answered an error that is no ErrorReply: {exc.message}") from None
            raise WireError(err["code"], f"{key} answered {err['code']}: {err['message']}", err["field"])
        raise NoReply(f"no reply on {key} within {timeout:g} s")

    def serve(self, session, key: str, request_model: str, handler) -> Served:
        return Served(self, session, key, request_model, handler)

    def check(self, model: str, value) -> None:
        """WireError at the first place ``value`` breaks the schema of ``model``."""
        _check(value, self.schema(model), self.schema(model), model, "")


class Served:
    """A queryable answered on a thread of its own; counts the requests and the errors answered."""

    def __init__(self, wire: Wire, session, key: str, request_model: str, handler):
        self.wire, self.key, self.request_model, self.handler = wire, key, request_model, handler
        self.requests = self.errors = 0
        self.queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(1024), complete=True)
        self.thread = threading.Thread(target=self._work, name=f"serve {key}", daemon=True)
        self.thread.start()

    def undeclare(self) -> None:
        self.queryable.undeclare()  # ends the thread's iteration; a thread left in zenoh aborts the exit
        self.thread.join(timeout=5.0)

    def _work(self) -> None:
        for q in self.queryable:  # iteration, not recv(): a blocked recv() would make undeclare() fail
            self.requests += 1
            try:
                reply = self.handler(self.wire.decode(q.payload.to_bytes() if q.payload is not None else b"",
                                                      self.request_model))
            except WireError as exc:
                reply = exc
            except Exception as exc:  # a bug must not end the service: log it, answer internal
                log.exception("answering %s failed", self.key)
                reply = WireError("internal", f"{type(exc).__name__}: {exc}")
            try:
                if isinstance(reply, WireError):
                    self.errors += 1
                    log.info("%s: %s %s: %s", self.key, reply.code, reply.field or "-", reply.message)
                    q.reply_err(self.wire.encode("ErrorReply", code=reply.code, message=reply.message, field=reply.field))
                else:
                    q.reply(self.key, reply)
            except Exception:  # the asker gone, its time run out: the service goes on
                log.exception("could not reply on %s", self.key)
            finally:
                q.drop()  # a query kept alive delays its final reply


def _check(v, node: dict, root: dict, model: str, path: str) -> None:
    """Raise WireError at the first place ``v`` breaks ``node`` (a part of ``root``)."""
    def fail(why: str, code: str = "bad_request"):
        raise WireError(code, f"{model}{'.' + path if path else ''}: {why}", path or None)

    if "$ref" in node:
        node = {**root["$defs"][node["$ref"].rsplit("/", 1)[1]], **{k: x for k, x in node.items() if k != "$ref"}}
    if "type" in node:  # strict: True is no integer, 1.0 no integer, 1 no boolean
        if not isinstance(v, TYPES[node["type"]]) or (isinstance(v, bool) and node["type"] in ("integer", "number")):
            fail(f"must be {node['type']}, got a msgpack {type(v).__name__}")
        if node.get("format") == "binary" and not isinstance(v, bytes):
            fail("must be msgpack bin")
    if "const" in node and (isinstance(v, bool) or v != node["const"]):
        fail(f"{v!r} is not {node['const']!r}", "version_mismatch" if path.endswith("schema_version") else "bad_request")
    if "enum" in node and v not in node["enum"]:
        fail(f"{v!r} is not one of {', '.join(map(str, node['enum']))}")
    if isinstance(v, (int, float)) and not isinstance(v, bool) and (
            not math.isfinite(v) or v < node.get("minimum", -math.inf) or v > node.get("maximum", math.inf)):
        fail(f"{v!r} is not a finite number in [{node.get('minimum', '-inf')}, {node.get('maximum', 'inf')}]")
    for sub in node.get("allOf", ()):
        _check(v, sub, root, model, path)
    for word in ("anyOf", "oneOf"):
        if word in node:
            passed = sum(_passes(v, sub, root, model, path) for sub in node[word])
            others = [sub for sub in node[word] if sub != {"type": "null"}]
            if passed == 0 and v is not None and len(others) == 1:
                _check(v, others[0], root, model, path)  # "X or null": say what is wrong with the X
            if passed == 0 or (word == "oneOf" and passed > 1):
                fail(f"matches {passed} of the {len(node[word])} forms it may take ({word})")
    if isinstance(v, list):
        if len(v) > node.get("maxItems", math.inf):
            fail(f"at most {node['maxItems']} items, got {len(v)}")
        for i, item in enumerate(v if "items" in node else ()):
            _check(item, node["items"], root, model, f"{path}.{i}" if path else str(i))
    if isinstance(v, dict) and "properties" in node:
        def at(k):
            return f"{path}.{k}" if path else str(k)
        for name in node.get("required", ()):
            if name not in v:
                raise WireError("bad_request", f"{model}.{at(name)}: field required", at(name))
        for name, item in v.items():
            if name in node["properties"]:
                _check(item, node["properties"][name], root, model, at(name))
            elif node.get("additionalProperties") is False:
                raise WireError("bad_request", f"{model}.{at(name)}: unknown field", at(name))


def _passes(v, node, root, model, path) -> bool:
    try:
        _check(v, node, root, model, path)
        return True
    except WireError:
        return False


def _plain(value):
    """numpy scalars, tuples and arrays -> what msgpack writes (ints, float64, lists, NDArray maps)."""
    if isinstance(value, np.ndarray):
        return nd(value)
    if isinstance(value, dict):
        return {k: _plain(x) for k, x in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(x) for x in value]
    return value.item() if isinstance(value, np.generic) else value


def nd(a: np.ndarray) -> dict:
    """An NDArray map: dtype, shape, data (little-endian, C order)."""
    a = np.ascontiguousarray(a, dtype=np.asarray(a).dtype.newbyteorder("<"))
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}


def array(value: dict, field: str, dtype: str, ndim: int | tuple[int, ...]) -> np.ndarray:
    """A read-only view on an NDArray map already checked by its schema; WireError on ``field``."""
    nbytes = math.prod(value["shape"]) * np.dtype(value["dtype"]).itemsize  # the dtype: one of the schema's enum
    if value["dtype"] != dtype or len(value["shape"]) not in ((ndim,) if isinstance(ndim, int) else ndim):
        raise WireError("bad_request", f"{field}: must be {dtype} with {ndim} dimension(s), got {value['dtype']} "
                        f"{value['shape']}", field)
    if len(value["data"]) != nbytes:
        raise WireError("bad_request", f"{field}: {len(value['data'])} bytes of data for {nbytes}", f"{field}.data")
    return np.frombuffer(value["data"], dtype=np.dtype(dtype).newbyteorder("<")).reshape(value["shape"])
