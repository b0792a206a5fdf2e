"""Read an MCAP recording back without the writer: the ``mcap`` library reads the file, and the
protobuf messages are decoded here from the schema the file itself carries (a protobuf
FileDescriptorSet), by the protobuf wire format (protobuf.dev/programming-guides/encoding), so
that no code of foxglove-sdk takes part in reading what it wrote."""

from __future__ import annotations

import json
import struct
from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader

_SCALAR = {1: "<d", 2: "<f", 6: "<Q", 7: "<I", 15: "<i", 16: "<q"}
"""fixed-width protobuf field types -> struct formats"""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return out, i


def _fields(buf: bytes):
    """(number, wire type, value) of each field: an int for varints, bytes for fixed and length-delimited ones."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(buf, i)
        elif wire == 1:
            v, i = buf[i:i + 8], i + 8
        elif wire == 5:
            v, i = buf[i:i + 4], i + 4
        elif wire == 2:
            n, i = _varint(buf, i)
            v, i = buf[i:i + n], i + n
        else:
            raise ValueError(f"wire type {wire} is not one protobuf 3 writes")
        yield number, wire, v


def _raw(buf: bytes) -> dict[int, list]:
    out: dict[int, list] = defaultdict(list)
    for number, _, v in _fields(buf):
        out[number].append(v)
    return out


def descriptors(schema_data: bytes) -> dict[str, dict]:
    """Every message type of a FileDescriptorSet: full name -> {field number: (name, type, repeated, type name)}."""
    types: dict[str, dict] = {}

    def message(buf: bytes, scope: str) -> None:
        m = _raw(buf)
        name = f"{scope}.{m[1][0].decode()}" if scope else m[1][0].decode()
        fields = {}
        for f in m.get(2, []):
            d = _raw(f)
            fields[d[3][0]] = (d[1][0].decode(), d[5][0], d.get(4, [1])[0] == 3, d[6][0].decode().lstrip(".") if 6 in d else None)
        types[name] = fields
        for nested in m.get(3, []):
            message(nested, name)

    for file in _raw(schema_data).get(1, []):
        f = _raw(file)
        package = f[2][0].decode() if 2 in f else ""
        for m in f.get(4, []):
            message(m, package)
    return types


def _scalar(kind: int, wire: int, v):
    if kind in _SCALAR:
        return struct.unpack(_SCALAR[kind], v)[0]
    if kind == 8:
        return bool(v)
    if kind in (17, 18):
        return (v >> 1) ^ -(v & 1)
    if kind in (3, 5) and v >= 1 << 63:
        return v - (1 << 64)
    return v


def decode(buf: bytes, type_name: str, types: dict[str, dict]) -> dict:
    """A protobuf message as a dict of its present fields (repeated ones as lists)."""
    spec = types[type_name]
    out: dict = {}
    for number, wire, v in _fields(buf):
        if number not in spec:
            continue
        name, kind, repeated, sub = spec[number]
        if kind == 11:
            values = [decode(v, sub, types)]
        elif kind == 9:
            values = [v.decode()]
        elif kind == 12:
            values = [bytes(v)]
        elif wire == 2:  # a packed repeated scalar
            if kind in _SCALAR:
                size = struct.calcsize(_SCALAR[kind])
                values = [struct.unpack(_SCALAR[kind], v[j:j + size])[0] for j in range(0, len(v), size)]
            else:
                values, j = [], 0
                while j < len(v):
                    x, j = _varint(v, j)
                    values.append(_scalar(kind, 0, x))
        else:
            values = [_scalar(kind, wire, v)]
        if repeated:
            out.setdefault(name, []).extend(values)
        else:
            out[name] = values[-1]
    return out


def read(path: str | Path) -> dict:
    """Everything in a recording: ``topics`` {topic: (schema name, schema encoding, message encoding)},
    ``messages`` {topic: [(log time ns, decoded message)]} in log-time order, ``metadata`` {name: {k: v}}."""
    topics, messages, types = {}, defaultdict(list), {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topics[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.message_encoding == "json":
                body = json.loads(message.data)
            elif channel.message_encoding == "protobuf":
                if schema.id not in types:
                    types[schema.id] = descriptors(schema.data)
                body = decode(message.data, schema.name, types[schema.id])
            else:
                raise ValueError(f"{channel.topic}: message encoding {channel.message_encoding!r}")
            messages[channel.topic].append((message.log_time, body))
    return {"topics": topics, "messages": dict(messages), "metadata": metadata}
