"""The codec: every message round-trips; bad payloads raise DecodeError with a field path."""

from __future__ import annotations

import types
import typing
from enum import Enum

import msgpack
import numpy as np
import pydantic
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from protocol.codec import DecodeError, decode, encode
from protocol.common import DTYPES, ErrorCode, Image, NDArray
from protocol.export import message_models

_FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e9, max_value=1e9)
_NAME = st.from_regex(r"[A-Za-z0-9_.-]{1,12}", fullmatch=True)


def _ndarray() -> st.SearchStrategy[NDArray]:
    @st.composite
    def build(draw):
        dtype = draw(st.sampled_from(DTYPES))
        shape = draw(st.lists(st.integers(0, 4), min_size=0, max_size=3))
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        return NDArray(dtype=dtype, shape=shape, data=draw(st.binary(min_size=n, max_size=n)))
    return build()


def _image() -> st.SearchStrategy[Image]:
    @st.composite
    def build(draw):
        if draw(st.booleans()):
            return Image(format="png", png=draw(st.binary(max_size=64)))
        shape = draw(st.sampled_from([(2, 2, 3), (1, 3, 3, 3)]))
        a = np.frombuffer(draw(st.binary(min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))), dtype=np.uint8)
        return Image(format="raw", array=NDArray.of(a.reshape(shape)))
    return build()


def strategy_for(tp) -> st.SearchStrategy:
    """A strategy for a field annotation (enough for the protocol's types)."""
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        base, *meta = typing.get_args(tp)
        for m in meta:
            for c in getattr(m, "metadata", []):
                if type(c).__name__ == "_PydanticGeneralMetadata" and getattr(c, "pattern", None):
                    return _NAME
        if base is int:
            lo = next((getattr(c, "ge") for m in meta for c in getattr(m, "metadata", []) if hasattr(c, "ge")), 0)
            hi = next((getattr(c, "le") for m in meta for c in getattr(m, "metadata", []) if hasattr(c, "le")), 1000)
            return st.integers(lo, hi)
        if base is float:  # a bounded number (a pose's coordinates, protocol/limits.py)
            lo = next((getattr(c, "ge") for m in meta for c in getattr(m, "metadata", [m]) if hasattr(c, "ge")), -1e9)
            hi = next((getattr(c, "le") for m in meta for c in getattr(m, "metadata", [m]) if hasattr(c, "le")), 1e9)
            return st.floats(lo, hi, allow_nan=False, allow_infinity=False, width=64)
        if base is str:
            return _NAME
        return strategy_for(base)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*[strategy_for(a) for a in typing.get_args(tp)])
    if origin is list:
        return st.lists(strategy_for(typing.get_args(tp)[0]), min_size=1, max_size=3)
    if origin is tuple:
        return st.tuples(*[strategy_for(a) for a in typing.get_args(tp)])
    if origin is typing.Literal:
        return st.sampled_from(typing.get_args(tp))
    if tp is type(None):
        return st.none()
    if tp is NDArray:
        return _ndarray()
    if tp is Image:
        return _image()
    if isinstance(tp, type) and issubclass(tp, Enum):
        return st.sampled_from(list(tp))
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return model_strategy(tp)
    return {bool: st.booleans(), int: st.integers(0, 2**31), float: _FINITE, str: _NAME, bytes: st.binary(max_size=32)}[tp]


def model_strategy(model: type[BaseModel]) -> st.SearchStrategy:
    fields = {}
    for name, info in model.model_fields.items():
        if name == "schema_version":
            continue
        tp = info.annotation
        lo = next((m.min_length for m in info.metadata if hasattr(m, "min_length")), None)
        hi = next((m.max_length for m in info.metadata if hasattr(m, "max_length")), None)
        if typing.get_origin(tp) is list and (lo or hi):
            lo = lo or 0
            fields[name] = st.lists(strategy_for(typing.get_args(tp)[0]), min_size=lo, max_size=min(hi or lo + 3, lo + 3))
            continue
        if info.metadata and tp in (int, str, float):
            tp = typing.Annotated[tp, pydantic.Field(), *info.metadata]
        fields[name] = strategy_for(tp)

    @st.composite
    def build(draw):
        values = {k: draw(s) for k, s in fields.items()}
        try:
            return model.model_validate(values)
        except ValueError:
            # cross-field rules (lengths that must match, exactly one of two inputs...)
            return model.model_validate(_repair(model, values))
    return build()


def _repair(model, values):
    from protocol.examples import examples

    ex = examples()[model.__name__].model_dump()
    return {**values, **{k: ex[k] for k in ex if k != "schema_version"}}


@pytest.mark.parametrize("model", message_models(), ids=lambda m: m.__name__)
def test_every_message_round_trips_through_the_codec(model):
    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(model_strategy(model))
    def check(msg):
        assert decode(encode(msg), model) == msg

    check()


def test_ndarray_round_trips_values_and_dtype():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    back = decode(encode(NDArray.of(a)), NDArray).to_numpy()
    assert back.dtype == np.float32 and np.array_equal(back, a)


def test_ndarray_refuses_a_dtype_outside_the_whitelist():
    with pytest.raises(ValueError, match="cannot go on the wire"):
        NDArray.of(np.zeros(2, dtype=np.complex64))


def test_ndarray_data_length_must_match_shape():
    from protocol.sim import RenderReply

    bad = {"schema_version": 1, "safe": {"dtype": "bool", "shape": [2, 13], "data": b"\x01" * 25}}
    with pytest.raises(DecodeError) as info:
        decode(msgpack.packb(bad, use_bin_type=True), RenderReply)
    assert info.value.field == "safe" and "need 26" in info.value.message


def test_a_non_map_payload_is_a_bad_request():
    from protocol.mesh import HealthRequest

    with pytest.raises(DecodeError) as info:
        decode(msgpack.packb([1, 2, 3]), HealthRequest)
    assert info.value.code == ErrorCode.bad_request and "expected a map" in info.value.message


def test_missing_schema_version_is_named():
    from protocol.mesh import HealthRequest

    with pytest.raises(DecodeError) as info:
        decode(msgpack.packb({}), HealthRequest)
    assert info.value.field == "schema_version"
