"""msgpack <-> message models.

Wire format: a message is a msgpack map whose keys are the model's field names. ``bytes``
fields are msgpack ``bin``; enums travel as their values (ints for actions, strings for error
codes); ``None`` is ``nil``. Arrays are maps ``{dtype, shape, data}`` (see ``NDArray``).
``decode`` raises ``DecodeError`` alone, which carries the error code, the dotted path of the
field at fault and a sentence a person understands.
"""

from __future__ import annotations

from enum import Enum
from typing import TypeVar

import msgpack
from pydantic import BaseModel, ValidationError

from protocol.common import MAX_ARRAY_BYTES, ErrorCode, ErrorReply, Message
from protocol.version import SCHEMA_VERSION

M = TypeVar("M", bound=BaseModel)

MAX_PAYLOAD_BYTES = MAX_ARRAY_BYTES + 16 * 1024 * 1024
"""Largest payload decode accepts at all, bytes."""


class DecodeError(Exception):
    """A payload that does not decode or validate as the expected model."""

    def __init__(self, code: ErrorCode, message: str, field: str | None = None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.field = field

    def to_reply(self) -> ErrorReply:
        return ErrorReply(code=self.code, message=self.message, field=self.field)


def _default(obj):
    if isinstance(obj, Enum):
        return obj.value
    raise TypeError(f"cannot encode {type(obj).__name__}")


def to_wire(model: BaseModel) -> dict:
    """The plain dict that goes into msgpack (bytes stay bytes, enums become values)."""
    return model.model_dump(mode="python")


def encode(model: BaseModel) -> bytes:
    return msgpack.packb(to_wire(model), use_bin_type=True, default=_default)


def _path(loc) -> str | None:
    return ".".join(str(p) for p in loc) or None


def decode(payload: bytes | bytearray | memoryview, model: type[M]) -> M:
    """Decode and validate one message; raise ``DecodeError`` on anything wrong."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(ErrorCode.bad_request, f"payload of {len(payload)} bytes is over the limit of {MAX_PAYLOAD_BYTES}")
    try:
        raw = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_bin_len=MAX_ARRAY_BYTES,
            max_str_len=1024 * 1024,
            max_array_len=1_000_000,
            max_map_len=10_000,
        )
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, TypeError) as exc:
        raise DecodeError(ErrorCode.bad_request,
                          f"payload is not valid msgpack ({type(exc).__name__}: {exc}); expected a {model.__name__} map") from None
    if not isinstance(raw, dict):
        raise DecodeError(ErrorCode.bad_request, f"payload decodes to a msgpack {type(raw).__name__}, expected a map ({model.__name__})")
    if issubclass(model, Message):
        if "schema_version" not in raw:
            raise DecodeError(ErrorCode.bad_request, f"{model.__name__} needs 'schema_version' (this service speaks {SCHEMA_VERSION})",
                              "schema_version")
        if type(raw["schema_version"]) is not int:  # not even True or 1.0: strict, as every integer field
            got = raw["schema_version"]
            raise DecodeError(ErrorCode.bad_request, f"{model.__name__}.schema_version: should be an integer, got "
                              f"{type(got).__name__} {repr(got)[:40]}", "schema_version")
        if raw["schema_version"] != SCHEMA_VERSION:
            raise DecodeError(
                ErrorCode.version_mismatch,
                f"schema_version {raw['schema_version']!r} is not supported; this service speaks {SCHEMA_VERSION}",
                "schema_version",
            )
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = _path(err["loc"])
        more = f" (and {len(exc.errors()) - 1} more problems)" if len(exc.errors()) > 1 else ""
        kind = err["type"]
        text = err["msg"]
        if kind == "missing":
            text = "field required"
        elif kind == "extra_forbidden":
            text = "unknown field"
        raise DecodeError(ErrorCode.bad_request,
                          f"{model.__name__}.{where}: {text}{more}" if where else f"{model.__name__}: {text}{more}", where) from None


def decode_error(payload: bytes) -> ErrorReply:
    """Decode an error reply; a payload that is not one becomes an ``internal`` ErrorReply."""
    try:
        return decode(payload, ErrorReply)
    except DecodeError as exc:
        return ErrorReply(code=ErrorCode.internal, message=f"undecodable error reply: {exc.message}; raw: {bytes(payload)[:200]!r}")
