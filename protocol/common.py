"""Value types shared by every message: the base model, arrays, images, poses, errors.

Every top-level message (a request or a reply) derives from ``Message`` and carries
``schema_version``. Value types nested inside messages (``Pose``, ``NDArray``, ``Image``) do
not repeat it: the message around them is versioned.
"""

from __future__ import annotations

from enum import Enum
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator, model_validator

from protocol.actions import NUM_ACTIONS, Action
from protocol.limits import MAX_ABS_PSI_DEG, MAX_ARRAY_BYTES, MAX_COORDINATE_M
from protocol.version import SCHEMA_VERSION

__all__ = [
    "Action",
    "NUM_ACTIONS",
    "SCHEMA_VERSION",
    "Message",
    "Value",
    "NDArray",
    "Image",
    "Pose",
    "ErrorCode",
    "ErrorReply",
    "MAX_ARRAY_BYTES",
    "DTYPES",
    "FloatPair",
    "FloatQuad",
]

DTYPES = ("uint8", "int8", "uint16", "int16", "int32", "int64", "float32", "float64", "bool")
"""The dtypes an array may have on the wire. Byte order is little-endian, C order."""

WorkspaceName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_.-]+$",
        description="workspace name: letters, digits, '_', '.', '-'",
    ),
]


RobotName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_.-]+$",
        description="a robot profile the simulator ships (`lmdpgn sim robots`: paper, wide_diff_drive, small_holonomic, "
                    "lidar_270, slam_noisy, low_camera): its body, motion and sensors (docs/design.md §13)",
    ),
]


def _list_as_tuple(v: Any) -> Any:
    # msgpack has one array type: a fixed-length array (a JSON-Schema prefixItems tuple) arrives as
    # a list, and strict mode takes only a tuple for a tuple field; the items stay strict
    return tuple(v) if isinstance(v, list) else v


FloatPair = Annotated[tuple[float, float], BeforeValidator(_list_as_tuple)]
"""two numbers: a msgpack array of length 2"""
FloatQuad = Annotated[tuple[float, float, float, float], BeforeValidator(_list_as_tuple)]
"""four numbers: a msgpack array of length 4"""


class Value(BaseModel):
    """A nested value type: strict about unknown fields and about types, not versioned on its own.

    Strict: what protocol/schema/ says is exactly what is accepted. An integer field
    refuses ``true``, ``1.0`` and ``"1"``; a bool field refuses 0 and 1; a str field refuses bin and
    a bytes field str. A float field takes an integer too (JSON Schema's ``number`` admits one, and
    encoders in other languages write a whole float as an int).
    """

    model_config = ConfigDict(extra="forbid", frozen=False, strict=True)


def _version_required(schema: dict[str, Any], cls: type) -> None:
    # The Python default only spares a Python sender from writing it; on the wire the field is
    # required, as decode() has it: were a missing version read as the default, a
    # message written for version 1 would be read as version 2 the day SCHEMA_VERSION moves on,
    # which is what the field is there to prevent.
    schema["required"] = ["schema_version", *(r for r in schema.get("required", []) if r != "schema_version")]
    prop = schema["properties"]["schema_version"]
    prop.pop("default", None)
    prop["const"] = SCHEMA_VERSION


class Message(Value):
    """A top-level message: every request and reply. Carries the schema version, always."""

    model_config = ConfigDict(json_schema_extra=_version_required)

    schema_version: int = Field(
        SCHEMA_VERSION,
        description=f"wire schema version, required: {SCHEMA_VERSION}; a message without it is refused as bad_request, "
                    "one of another version as version_mismatch",
    )

    @field_validator("schema_version")
    @classmethod
    def _this_version(cls, v: int) -> int:
        # decode() answers a top-level message of another version with version_mismatch before this
        # runs; this catches the messages nested in another (a DatasetReply's KdSamples)
        if v != SCHEMA_VERSION:
            raise ValueError(f"schema_version {v} is not supported; this side speaks {SCHEMA_VERSION}")
        return v


class NDArray(Value):
    """A numpy array: dtype from a whitelist, shape, and the raw little-endian C-order bytes."""

    dtype: Literal["uint8", "int8", "uint16", "int16", "int32", "int64", "float32", "float64", "bool"]
    shape: list[Annotated[int, Field(ge=0)]] = Field(max_length=8)
    data: bytes = Field(description="raw bytes, little-endian, C order; len = prod(shape) * itemsize")

    @model_validator(mode="after")
    def _size_matches(self) -> "NDArray":
        itemsize = np.dtype(self.dtype).itemsize
        count = 1
        for n in self.shape:
            count *= n
        nbytes = count * itemsize
        if nbytes > MAX_ARRAY_BYTES:
            raise ValueError(f"array of shape {self.shape} and dtype {self.dtype} is {nbytes} bytes, over the limit of {MAX_ARRAY_BYTES}")
        if len(self.data) != nbytes:
            raise ValueError(f"data holds {len(self.data)} bytes but shape {self.shape} and dtype {self.dtype} need {nbytes}")
        return self

    @classmethod
    def of(cls, array: np.ndarray) -> "NDArray":
        a = np.asarray(array)
        name = a.dtype.name
        if name not in DTYPES:
            raise ValueError(f"dtype {name} cannot go on the wire; allowed: {', '.join(DTYPES)}")
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        return cls(dtype=name, shape=list(a.shape), data=a.tobytes())

    def to_numpy(self) -> np.ndarray:
        """A read-only view on the bytes (no copy)."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype).newbyteorder("<")).reshape(self.shape)


class Image(Value):
    """An RGB image (uint8, rows from the top), as PNG bytes or as a raw array: exactly one of
    ``array`` and ``png``, the one ``format`` names; the other absent or null.

    ``png``: the PNG file's bytes (OpenCV writes it; any PNG decoder reads it; channels RGB
    in the decoded picture). ``raw``: ``array`` holds uint8 (H, W, 3) RGB, or (N, H, W, 3)
    for a batch.
    """

    # exactly one body, the one its format names: the model validator's rule, said in the schema;
    # under allOf, so that a reader that takes a oneOf for a union of kinds still sees one object
    model_config = ConfigDict(json_schema_extra={"allOf": [{"oneOf": [
        {"properties": {"format": {"const": "raw"}, "array": {"type": "object"}, "png": {"type": "null"}},
         "required": ["array"]},
        {"properties": {"format": {"const": "png"}, "png": {"type": "string"}, "array": {"type": "null"}},
         "required": ["png"]},
    ]}]})

    format: Literal["raw", "png"]
    array: NDArray | None = Field(None, description="format raw: uint8 (H, W, 3) or (N, H, W, 3), RGB")
    png: bytes | None = Field(None, description="format png: the PNG file bytes")

    @model_validator(mode="after")
    def _one_body(self) -> "Image":
        if self.format == "raw":
            if self.array is None or self.png is not None:
                raise ValueError("format raw needs 'array' and no 'png'")
            if self.array.dtype != "uint8" or len(self.array.shape) not in (3, 4) or self.array.shape[-1] != 3:
                raise ValueError(f"a raw image must be uint8 (H, W, 3) or (N, H, W, 3), got {self.array.dtype} {self.array.shape}")
        else:
            if self.png is None or self.array is not None:
                raise ValueError("format png needs 'png' and no 'array'")
            if len(self.png) > MAX_ARRAY_BYTES:
                raise ValueError("png is over the size limit")
        return self


class Pose(Value):
    """A robot pose in the world frame: x, y in metres; psi in degrees counter-clockwise from +x."""

    x: float = Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, description="metres, world frame")
    y: float = Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, description="metres, world frame")
    psi: float = Field(ge=-MAX_ABS_PSI_DEG, le=MAX_ABS_PSI_DEG, description="heading, degrees counter-clockwise from +x, world frame")


class ErrorCode(str, Enum):
    """Why a service did not answer (docs/hardening.md, "Errors", lists the causes of each).

    ``bad_request``: the request is malformed or over a limit; ``version_mismatch``: another
    ``schema_version``; ``not_found``: an episode or workspace nobody has; ``not_ready``: a service
    or trained file this one needs is not there (yet); ``bad_planner``: the evaluator's planner on
    the mesh misbehaved (an answer that does not decode, other than one action in 0..12 per
    episode, or none within the per-call deadline: ``limits.PLANNER_CALL_TIMEOUT_S``); the message
    names the planner, its key and the step; ``internal``: a bug of the service.
    """

    bad_request = "bad_request"
    version_mismatch = "version_mismatch"
    not_found = "not_found"
    not_ready = "not_ready"
    bad_planner = "bad_planner"
    internal = "internal"


def _error_code(v: Any) -> Any:
    # an enum travels as its value; strict mode alone takes only an ErrorCode instance
    if type(v) is str:
        try:
            return ErrorCode(v)
        except ValueError:
            raise ValueError(f"should be one of {', '.join(c.value for c in ErrorCode)}") from None
    return v


class ErrorReply(Message):
    """What a service answers when it cannot answer the request.

    It comes back as a Zenoh error reply (``reply_err``), its payload this message in msgpack.
    """

    code: Annotated[ErrorCode, BeforeValidator(_error_code)]
    message: str = Field(description="a sentence a person understands")
    field: str | None = Field(None, description="dotted path of the offending field, e.g. 'poses.3.x'")
