"""Fuzz every available query endpoint of protocol/schema/index.json (issue 10, item 8).

All seven services serve in this process on a test router (tests/mesh/whole_mesh.py: the real
handlers over tiny models). Each endpoint gets ``EXAMPLES_PER_ENDPOINT`` payloads drawn by
hypothesis (derandomized: the same payloads on every run), then a valid request:

- random bytes;
- msgpack of random structures (half of them with ``schema_version: 1``, to get past the version);
- a request drawn from the endpoint's JSON Schema (protocol/schema/), then mutated or not;
- a valid request with one to three fields mutated, removed, retyped or added, nested ones too;
- a valid request on a key with a wrong parameter (wildcards, ``..``, non-ASCII, too long, unknown).

Each must get an ErrorReply whose code is not ``internal``, or a reply that decodes as the
endpoint's reply model; a key that no queryable matches may get no reply at all. Afterwards every
endpoint answers a valid request and every service its health: 0 deaths, 0 ``internal``.

Cost is not this test's subject (the cost-limit tests are): numbers drawn for a schema's bounded
integers stay near the lower bound, mutations pick out-of-range or wrongly typed values, and a
valid scoring request is cut to 2 episodes of 5 steps, so that a valid request stays small and the
run stays within ~40 s here.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import time
from collections import Counter

import cv2
import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.codec import DecodeError, decode, decode_error, encode, to_wire
from protocol.common import DTYPES, ErrorCode, Image, NDArray, Pose
from protocol.distill import DatasetRequest
from protocol.embedding import FpvEmbedRequest, LmdEmbedRequest
from protocol.evaluate import ScoreRequest
from protocol.export import SCHEMA_DIR
from protocol.mesh import HealthRequest
from protocol.oracle import (
    BestActionRequest,
    DistanceRequest,
    RewardRequest,
    Transition,
)
from protocol.sim import (
    InfoRequest,
    ObserveSpec,
    RenderRequest,
    ResetRequest,
    StepRequest,
)
from protocol.student import StudentActRequest
from protocol.teacher import ActRequest, RanksRequest
from services.mesh.config import MeshConfig
from services.mesh.table import by_segment
from tests.mesh.whole_mesh import (
    SERVICES,
    STUDENT,
    WS,
    tiny_lmd_model,
    whole_mesh,
    write_models,
)

EXAMPLES_PER_ENDPOINT = 80
"""hypothesis examples per endpoint: 15 endpoints x 80 = 1,200 payloads"""
REPLY_TIMEOUT_S = 20.0
"""longer than any valid small request takes here; a stalled service fails the test"""

INDEX = json.loads((SCHEMA_DIR / "index.json").read_text())
FUZZED = [keys.ENDPOINTS[[f"lmdpgn/{ep.template}" for ep in keys.ENDPOINTS].index(e["key"])]
          for e in INDEX["endpoints"] if e["kind"] == "query" and e["available"]]

SMALL = ObserveSpec(fpv_size=16, local_map_size=11)
SAFE = NDArray.of(np.ones((1, 13), bool))
POSE = Pose(x=4.0, y=1.0, psi=30.0)
"""a free pose of the apartment, world frame"""
STEP_EPISODE = "fz-0-0"
"""the episode the step endpoint's valid requests move (reset with a long step limit first)"""


def _rgb(n: int, side: int) -> Image:
    a = (np.arange(n * side * side * 3) % 251).astype(np.uint8).reshape(n, side, side, 3)
    return Image(format="raw", array=NDArray.of(a))


def _png(side: int) -> Image:
    _, buf = cv2.imencode(".png", np.full((side, side, 3), 120, np.uint8))
    return Image(format="png", png=buf.tobytes())


def valid_requests() -> dict[type, list]:
    """Request model -> valid, cheap requests (the bases that are mutated), for every endpoint that
    takes that model (a simulator replica's ``sim/{ws}/at/{instance}/...`` included)."""
    states = NDArray.of(np.random.default_rng(0).dirichlet(np.ones(600) * 0.05, 1).astype(np.float32))
    return {
        HealthRequest: [HealthRequest()],
        InfoRequest: [InfoRequest(include_grid=False)],
        ResetRequest: [ResetRequest(count=1, seed=3, observe=SMALL), ResetRequest(count=1, starts=[POSE], tag="fz2", observe=SMALL)],
        StepRequest: [StepRequest(episodes=[STEP_EPISODE], actions=[1], observe=SMALL)],
        RenderRequest: [RenderRequest(poses=NDArray.of(np.array([[4.0, 1.0, 30.0]])), observe=SMALL)],
        DistanceRequest: [DistanceRequest(poses=[POSE])],
        RewardRequest: [RewardRequest(transitions=[Transition(before=POSE, after=Pose(x=4.5, y=1.0, psi=0.0))])],
        BestActionRequest: [BestActionRequest(poses=[POSE])],
        FpvEmbedRequest: [FpvEmbedRequest(images=_rgb(1, 32), k=5), FpvEmbedRequest(images=_png(32))],
        LmdEmbedRequest: [LmdEmbedRequest(maps=_rgb(1, 51)), LmdEmbedRequest(maps=_png(51), k=3)],
        RanksRequest: [RanksRequest(states=states, safe=SAFE), RanksRequest(images=_rgb(1, 32), safe=SAFE)],
        ActRequest: [ActRequest(states=states, safe=SAFE), ActRequest(images=_png(32), safe=SAFE)],
        DatasetRequest: [DatasetRequest(offset=0, limit=4)],
        StudentActRequest: [StudentActRequest(local_maps=_rgb(1, 51), safe=SAFE)],
        ScoreRequest: [ScoreRequest(planner="random", episodes=1, step_limit=2, fpv_size=16, trajectories=1)],
    }


# -- values and structures ---------------------------------------------------------------------

ODD_VALUES = [None, True, False, 0, 1, -1, 2**31, -(2**31), 2**63 - 1, -(2**63), 2**64 - 1, 0.0, -0.0, 1.0, 0.5, -1.5,
              1e300, -1e300, math.nan, math.inf, -math.inf, "", "1", "true", "x" * 300, "é", "*", "..", b"", b"\x00" * 7,
              [], [1], [None], {}, {"x": 1}, [[[]]]]
"""values a sloppy or hostile client sends for anything"""

BAD_PARAMS = ["*", "**", "..", ".", "a$*", "café", "a b", "x" * 65, "no_such_place", "a\tb", "-", "_"]

_leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(), st.text(max_size=12),
                  st.binary(max_size=12), st.sampled_from(ODD_VALUES))
RANDOM_STRUCTURE = st.recursive(_leaf, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                                max_leaves=12)


def _schema(name: str) -> dict:
    return json.loads((SCHEMA_DIR / name).read_text())


def _resolve(node, root: dict):
    while isinstance(node, dict) and "$ref" in node:
        node = root["$defs"][node["$ref"].split("/")[-1]]
    return node


def from_schema(node, root: dict, depth: int = 0) -> st.SearchStrategy:
    """Values a JSON Schema admits (roughly: the NDArray length rule and model validators are not
    in it), with bounded integers kept near their lower bound (see the module docstring)."""
    node = _resolve(node, root)
    if node is True or not isinstance(node, dict) or depth > 6:
        return RANDOM_STRUCTURE
    if "const" in node:
        return st.just(node["const"])
    if "enum" in node:
        return st.sampled_from(node["enum"])
    for alt in ("anyOf", "oneOf"):
        if alt in node:
            return st.one_of(*[from_schema(a, root, depth + 1) for a in node[alt]])
    kind = node.get("type")
    if kind == "null":
        return st.none()
    if kind == "boolean":
        return st.booleans()
    if kind == "integer":
        lo = node.get("minimum", node.get("exclusiveMinimum", -9) + (1 if "exclusiveMinimum" in node else 0))
        hi = node.get("maximum", lo + 8)
        return st.integers(lo, min(hi, lo + 8))
    if kind == "number":
        return st.floats(node.get("minimum", -50.0), node.get("maximum", 50.0), allow_nan=False)
    if kind == "string":
        if node.get("format") == "binary":
            return st.binary(max_size=64)
        if "pattern" in node:
            lo, hi = node.get("minLength", 1), min(node.get("maxLength", 16), 16)
            return st.from_regex(node["pattern"], fullmatch=True).filter(lambda s: lo <= len(s) <= hi)
        return st.text(min_size=node.get("minLength", 0), max_size=min(node.get("maxLength", 16), 16))
    if kind == "array":
        if "prefixItems" in node:
            return st.tuples(*[from_schema(i, root, depth + 1) for i in node["prefixItems"]]).map(list)
        lo = node.get("minItems", 0)
        return st.lists(from_schema(node.get("items", True), root, depth + 1), min_size=lo,
                        max_size=max(lo, min(node.get("maxItems", 3), 3)))
    if kind == "object":
        props = node.get("properties", {})
        required = set(node.get("required", []))
        fixed = {k: (st.just(1) if k == "schema_version" else from_schema(v, root, depth + 1))
                 for k, v in props.items() if k in required or k == "schema_version"}
        optional = {k: from_schema(v, root, depth + 1) for k, v in props.items() if k not in fixed}
        return st.fixed_dictionaries(fixed, optional=optional)
    return RANDOM_STRUCTURE


def _paths(value, path=()) -> list[tuple]:
    """Every path into a wire value (dict keys and list indices), the root included."""
    out = [path]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value[:4]):
            out += _paths(v, (*path, i))
    return out


def _copy(v):
    return msgpack.unpackb(msgpack.packb(v, use_bin_type=True), raw=False, strict_map_key=False)


@st.composite
def ndarray(draw, like: dict | None = None) -> dict:
    """A well-formed wire NDArray (data as long as dtype and shape say) of an odd dtype or shape:
    the original shape with a dimension changed, or any small shape of rank 0..4."""
    dtype = draw(st.sampled_from([like["dtype"]] * 3 + list(DTYPES) if like else list(DTYPES)))
    if like and like.get("shape") and draw(st.booleans()):
        shape = list(like["shape"])
        shape[draw(st.integers(0, len(shape) - 1))] = draw(st.sampled_from([0, 1, 2, 3, 7, 8, 13, 600]))
    else:
        shape = draw(st.lists(st.sampled_from([0, 1, 2, 3, 8, 13]), max_size=4))
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if n > 1 << 20:
        shape, n = [1], np.dtype(dtype).itemsize
    return {"dtype": dtype, "shape": shape, "data": draw(st.binary(min_size=n, max_size=n))}


@st.composite
def image(draw) -> dict:
    """A well-formed wire Image of an odd size or kind: raw arrays of any uint8 shape, PNGs of one
    or many channels and odd sides, or bytes that only start like a PNG."""
    kind = draw(st.sampled_from(["raw", "png", "png", "png bytes"]))
    if kind == "raw":
        return {"format": "raw", "array": draw(ndarray({"dtype": "uint8", "shape": [1, 8, 8, 3]})), "png": None}
    if kind == "png bytes":
        return {"format": "png", "array": None, "png": b"\x89PNG\r\n\x1a\n" + draw(st.binary(max_size=64))}
    h, w = draw(st.sampled_from([1, 2, 7, 8, 33])), draw(st.sampled_from([1, 2, 8, 51]))
    channels = draw(st.sampled_from([1, 3, 4]))
    depth = draw(st.sampled_from([np.uint8, np.uint16]))
    pixels = np.zeros((h, w, channels), depth)
    _, buf = cv2.imencode(".png", pixels[..., 0] if channels == 1 else pixels)
    return {"format": "png", "array": None, "png": buf.tobytes()}


def _is_ndarray(v) -> bool:
    return isinstance(v, dict) and set(v) == {"dtype", "shape", "data"}


def _is_image(v) -> bool:
    return isinstance(v, dict) and set(v) == {"format", "array", "png"}


def _same_type(draw, v):
    """A value of ``v``'s own type that a handler may not expect."""
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return draw(st.sampled_from([0, -1, 1, 2, 13, 599, 600, 601, 2**31, 2**63 - 1, -(2**63), 2**64 - 1]))
    if isinstance(v, float):
        return draw(st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, math.nan, math.inf, -math.inf, 359.9, -720.0]))
    if isinstance(v, str):
        return draw(st.one_of(st.text(max_size=20), st.sampled_from(["", "random", "oracle", "teacher", "student:",
                                                                      "student:mlp", "student:../x", "student:*", "x" * 300])))
    if isinstance(v, bytes):
        return draw(st.binary(max_size=64))
    if isinstance(v, list):
        return v[:0] if draw(st.booleans()) else v * draw(st.integers(2, 3))
    return v


@st.composite
def mutated(draw, base: dict) -> dict:
    """``base`` with one to three mutations: a value replaced (an odd value, a random structure, the
    value of another type, an odd value of its own type, a well-formed array or image of an odd
    shape), a field removed, an unknown field added, a list emptied or repeated."""
    wire = _copy(base)
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 3]))):  # one, mostly: to get past the decoding
        path = draw(st.sampled_from(_paths(wire)))
        if not path:
            wire[draw(st.sampled_from(["zz", "", "schema_version ", "x" * 40]))] = copy.deepcopy(draw(_leaf))
            continue
        parent = wire
        for p in path[:-1]:
            parent = parent[p]
        last = path[-1]
        if _is_ndarray(parent[last]) and draw(st.booleans()):
            parent[last] = draw(ndarray(parent[last]))
            continue
        if _is_image(parent[last]) and draw(st.booleans()):
            parent[last] = draw(image())
            continue
        op = draw(st.sampled_from(["odd", "random", "same type", "same type", "same type", "remove", "add", "repeat",
                                   "negate"]))
        if op == "same type":
            parent[last] = _same_type(draw, parent[last])
        elif op == "remove" and isinstance(parent, dict):
            parent.pop(last)
        elif op == "add" and isinstance(parent[last], dict):
            parent[last][draw(st.sampled_from(["zz", "dtype ", "0"]))] = copy.deepcopy(draw(_leaf))
        elif op == "repeat" and isinstance(parent[last], list) and parent[last]:
            parent[last] = parent[last] * draw(st.integers(0, 3))
        elif op == "negate" and type(parent[last]) in (int, float):
            parent[last] = -parent[last] - 1
        elif op == "random":
            parent[last] = draw(RANDOM_STRUCTURE)
        else:
            parent[last] = copy.deepcopy(draw(st.sampled_from(ODD_VALUES)))  # a later mutation must not change ODD_VALUES
    return wire


def _packable(v) -> bytes | None:
    try:
        return msgpack.packb(v, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return None


def _zenoh_key(key: str) -> bool:
    try:
        zenoh.KeyExpr(key)
        return True
    except zenoh.ZError:
        return False


def payloads(ep: keys.Endpoint, bases: list) -> st.SearchStrategy[tuple[str, dict, bytes]]:
    """(kind, key parameters, payload) for one endpoint."""
    schema = _schema(f"{ep.request.__name__}.json")
    wires = [to_wire(b) for b in bases]
    params = st.just({})
    if ep is keys.HEALTH:
        params = st.sampled_from([{"service": s} for s in SERVICES])
    key_params = st.fixed_dictionaries({p: st.one_of(st.sampled_from(BAD_PARAMS), st.text(min_size=1, max_size=20))
                                        for p in ep.params}).filter(lambda d: d)
    structure = st.one_of(RANDOM_STRUCTURE, st.dictionaries(st.text(max_size=8), RANDOM_STRUCTURE, max_size=5)
                          .map(lambda d: {**d, "schema_version": 1}))
    return st.one_of(
        st.tuples(st.just("random bytes"), params, st.binary(max_size=96)),
        st.tuples(st.just("random msgpack"), params, structure.map(_packable)),
        st.tuples(st.just("from the schema"), params, from_schema(schema, schema).map(_packable)),
        st.tuples(st.just("schema, mutated"), params, from_schema(schema, schema).flatmap(
            lambda w: mutated(w) if isinstance(w, dict) else st.just(w)).map(_packable)),
        st.tuples(st.just("valid, mutated"), params, st.sampled_from(wires).flatmap(mutated).map(_packable)),
        st.tuples(st.just("valid, mutated"), params, st.sampled_from(wires).flatmap(mutated).map(_packable)),
        st.tuples(st.just("wrong key"), key_params, st.sampled_from(wires).map(_packable)),
    ).filter(lambda t: t[2] is not None)


# -- the mesh -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mesh(module_router, fpv_model, tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("fuzz")
    write_models(data_dir, fpv_model, tiny_lmd_model(tmp_path_factory.mktemp("lmd")))
    cfg = MeshConfig(connect=module_router[0].connect, prefix=f"fuzz{os.getpid()}")
    with whole_mesh(cfg, data_dir) as m:
        yield m


def key_of(mesh, ep: keys.Endpoint, params: dict) -> str:
    """The endpoint's key with ``params`` put in unchecked; an ``instance`` not given is the one of the
    service the key belongs to (health: ``service``; else the first key segment's service)."""
    fill = {"workspace": WS, "name": STUDENT, "service": "sim", **params}
    if "instance" not in params:
        owner = fill["service"] if ep is keys.HEALTH else by_segment(ep.template.split("/")[0]).name
        fill["instance"] = mesh.services[owner].instance if owner in mesh.services else "nobody"
    return f"{mesh.prefix}/" + ep.template.format(**{p: fill[p] for p in ep.params})


def outcomes(mesh, ep: keys.Endpoint, key: str, payload: bytes) -> list[str]:
    """What came back: ``ok``, an error code, or a problem (``PROBLEM: ...``)."""
    got = []
    for r in mesh.session.get(key, payload=payload, timeout=REPLY_TIMEOUT_S, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            try:
                decode(r.ok.payload.to_bytes(), ep.reply)
                got.append("ok")
            except DecodeError as exc:
                got.append(f"PROBLEM: a reply that does not decode: {exc.message}")
            continue
        raw = r.err.payload.to_bytes()
        if raw == b"Timeout":
            got.append(f"PROBLEM: no answer within {REPLY_TIMEOUT_S:g} s")
            continue
        err = decode_error(raw)
        got.append(f"PROBLEM: internal: {err.message}" if err.code == ErrorCode.internal else err.code.value)
    return got


def prepare(mesh, ep: keys.Endpoint) -> None:
    if ep.request is StepRequest:  # an episode that does not end while it is fuzzed
        reset = ResetRequest(count=1, tag="fz", step_limit=10_000, observe=SMALL)
        assert outcomes(mesh, keys.SIM_RESET, key_of(mesh, keys.SIM_RESET, {}), encode(reset)) == ["ok"]


MAX_EVAL_EPISODES, MAX_EVAL_STEPS = 2, 5
"""a valid scoring request (the defaults are 100 episodes of 50 steps: minutes here) is cut to this
before it is sent; what scoring may cost is the cost-limit tests' subject"""


def capped(ep: keys.Endpoint, payload: bytes) -> bytes:
    """``payload``, with a valid scoring request's episodes and steps cut to a few."""
    if ep is not keys.EVAL_SCORE:
        return payload
    try:
        req = decode(payload, ScoreRequest)
    except DecodeError:
        return payload
    return encode(req.model_copy(update={"episodes": min(req.episodes, MAX_EVAL_EPISODES),
                                         "step_limit": min(req.step_limit, MAX_EVAL_STEPS)}))


def fuzz_endpoint(mesh, ep: keys.Endpoint, bases: list, tally: Counter, problems: list[str]) -> None:
    """Send the endpoint its hypothesis payloads; count the outcomes in ``tally``, note problems."""

    @settings(max_examples=EXAMPLES_PER_ENDPOINT, deadline=None, derandomize=True, database=None,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(case=payloads(ep, bases))
    def fuzz(case):
        kind, params, payload = case
        key = key_of(mesh, ep, params)
        if not _zenoh_key(key):  # refused by Zenoh before anything is sent: not a payload
            return
        payload = capped(ep, payload)
        got = outcomes(mesh, ep, key, payload)
        tally["payloads"] += 1
        if not got and kind != "wrong key":
            got = ["PROBLEM: no reply, though the key is served"]
        for g in got or ["unmatched"]:
            tally[g.split(":")[0]] += 1
            if g.startswith("PROBLEM") and len(problems) < 20:
                problems.append(f"{ep.template} [{kind}] key {key!r} payload {payload[:160]!r}: {g[:300]}")

    fuzz()


COLUMNS = ["payloads", "ok", "bad_request", "not_found", "not_ready", "version_mismatch", "unmatched", "PROBLEM"]


def summary(counts: dict[str, Counter], seconds: float) -> str:
    total = sum(c["payloads"] for c in counts.values())
    head = (f"fuzz: {total} payloads on {len(counts)} endpoints in {seconds:.1f} s "
            f"(hypothesis, derandomized, {EXAMPLES_PER_ENDPOINT} examples each); then the replies by outcome "
            "(a wildcard key reaches several queryables; unmatched: no queryable matched the key)")
    rows = [f"  {'endpoint':32s}" + "".join(f"{c:>17s}" for c in COLUMNS)]
    rows += [f"  {t:32s}" + "".join(f"{c[k]:17d}" for k in COLUMNS) for t, c in counts.items()]
    return "\n".join([head, *rows])


def test_every_query_endpoint_answers_fuzzed_payloads_without_internal_and_keeps_serving(mesh, caplog, capsys):
    caplog.set_level(logging.WARNING)
    bases = valid_requests()
    assert {ep.request for ep in FUZZED} <= set(bases), "an available endpoint has no valid request here"
    counts: dict[str, Counter] = {}
    problems: list[str] = []
    t0 = time.monotonic()
    for ep in FUZZED:
        prepare(mesh, ep)
        fuzz_endpoint(mesh, ep, bases[ep.request], counts.setdefault(ep.template, Counter()), problems)
        for base in bases[ep.request]:  # and the endpoint still answers a valid request
            got = outcomes(mesh, ep, key_of(mesh, ep, {}), encode(base))
            if got != ["ok"]:
                problems.append(f"{ep.template}: a valid request after the fuzzing got {got}")
    for name in mesh.services:  # and every service its health
        got = outcomes(mesh, keys.HEALTH, key_of(mesh, keys.HEALTH, {"service": name}), encode(HealthRequest()))
        if got != ["ok"]:
            problems.append(f"{name}: health after the fuzzing got {got}")
    with capsys.disabled():  # the counts belong in the test output, passed or failed
        print("\n" + summary(counts, time.monotonic() - t0))

    assert problems == [], "\n".join(problems)
    total = sum(c["payloads"] for c in counts.values())
    assert total >= 1000, f"only {total} payloads"
    assert all(c["payloads"] >= EXAMPLES_PER_ENDPOINT // 2 for c in counts.values()), counts
    tracebacks = [r for r in caplog.records if r.exc_info]
    assert tracebacks == [], [r.getMessage() for r in tracebacks]
