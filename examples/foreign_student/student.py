"""A foreign student: a point-goal navigation student that imports nothing of lmd-pgn.

It uses only zenoh, msgpack, numpy and the standard library, and was written from the wire
contract alone (``protocol/schema/*.json``, ``protocol/vectors/``, the README's "Writing a client
in another language"), to show what a student in any language has to do:

1. download the distillation data set, page by page, from ``{prefix}/kd/{workspace}/dataset``
   (``DatasetRequest`` -> ``DatasetReply`` until ``next_offset`` is null);
2. fit a model of its own: a softmax regression, numpy only, from the local map
   descriptor (``KdSample.lmd``) to a distribution over the 13 actions in the canonical frame of
   the local map, by full-batch Adam on KL(target || model), the softmax restricted to the
   sample's safe actions (see ``fit``);
3. serve ``{prefix}/student/{name}/{workspace}/act`` (``StudentActRequest`` ->
   ``StudentActReply``): forward the local maps to ``{prefix}/embed/{workspace}/lmd``, get
   ``phi_deg`` and the descriptor ``rre``, run the model, carry its probabilities from the
   canonical frame to the robot's by the cyclic shift that phi implies, mask with the robot's
   safe actions, and draw the action with probability proportional to p^(1/temperature) by the
   request's uniform ``draws`` (inverse CDF in index order; argmax at temperature 0);
4. announce itself like every service: the liveliness token ``{prefix}/alive/student/{name}``
   and a ``HealthReply`` on ``{prefix}/student/{name}/health`` (so ``lmdpgn status`` lists it).

    python examples/foreign_student/student.py --name NAME --workspace W [--connect ENDPOINT]

Exit status: 0 after SIGINT, SIGTERM or ``--max-seconds``; 2 when it cannot start (no router,
no data set within ``--wait`` seconds, the name already taken, a bad argument).

Wire rules it follows (README, "Writing a client in another language"): one msgpack map per
message, keys in the order of the schema's ``properties`` with ``schema_version`` (1) first,
every field written (nil included); arrays as ``{dtype, shape, data}`` with little-endian C-order
bytes; bytes as msgpack bin; floats as float64; errors as a Zenoh error reply (``reply_err``)
carrying an ``ErrorReply`` map.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import signal
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh

log = logging.getLogger("foreign-student")

VERSION = "foreign-student-0.1.0"
SCHEMA_VERSION = 1
NUM_ACTIONS = 13  # 0 = theta_o (random turn); k = 1..12 turn by (k-1)*30 deg counter-clockwise
N_TURNS = 12
MAX_LMD_DIM = 4096  # descriptor length: the LMD classifier's classes (600 by default, 50 in the paper), read from the data
MAX_BATCH = 4096  # local maps per act request (what embed/{ws}/lmd accepts)
MAX_TEMPERATURE = 100.0  # StudentActRequest.temperature at most (its schema's maximum)
TEMPERATURE = 0.2  # this student's own, when a request names none: it draws, as the schema allows
MAX_ARRAY_BYTES = 64 * 1024 * 1024
MAX_PAYLOAD_BYTES = MAX_ARRAY_BYTES + 16 * 1024 * 1024
TIMEOUT_PAYLOAD = b"Timeout"  # what Zenoh answers as an error reply when a query's time runs out

_PARAM = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_PREFIX = re.compile(r"^[A-Za-z0-9_.-]{1,64}(/[A-Za-z0-9_.-]{1,64}){0,3}$")

# ---------------------------------------------------------------------------- keys (index.json)
# Every key is the prefix followed by a template of protocol/schema/index.json.
KEY_ALIVE = "{prefix}/alive/{service}/{instance}"
KEY_HEALTH = "{prefix}/{service}/{instance}/health"
KEY_DATASET = "{prefix}/kd/{workspace}/dataset"
KEY_EMBED_LMD = "{prefix}/embed/{workspace}/lmd"
KEY_STUDENT_ACT = "{prefix}/student/{name}/{workspace}/act"

# ------------------------------------------------------------------------- messages (schema/*.json)
# For each message: its fields in the order of the schema's "properties" (schema_version, always
# first, is left out here and written by encode), each with its default, or REQUIRED.
REQUIRED = object()
FIELDS = {
    "HealthRequest": (),
    "HealthReply": (("service", REQUIRED), ("instance", REQUIRED), ("version", REQUIRED), ("uptime_s", REQUIRED),
                    ("workspaces", ()), ("requests", 0), ("errors", 0), ("endpoints", ())),
    "ErrorReply": (("code", REQUIRED), ("message", REQUIRED), ("field", None)),
    "DatasetRequest": (("offset", 0), ("limit", 256), ("merged", True)),
    "DatasetReply": (("samples", REQUIRED), ("total", REQUIRED), ("next_offset", REQUIRED)),
    "KdSample": (("workspace", REQUIRED), ("episode", REQUIRED), ("step", REQUIRED), ("lmd", REQUIRED),
                 ("phi_deg", REQUIRED), ("shift", REQUIRED), ("target", REQUIRED), ("safe", REQUIRED),
                 ("merged", 1), ("local_map", None)),
    "LmdEmbedRequest": (("maps", REQUIRED), ("k", None)),
    "LmdEmbedReply": (("phi_deg", REQUIRED), ("rre", REQUIRED), ("top1", REQUIRED), ("k", REQUIRED), ("model", None)),
    "StudentActRequest": (("local_maps", REQUIRED), ("safe", REQUIRED), ("temperature", None), ("draws", None)),
    "StudentActReply": (("actions", REQUIRED), ("probs", None)),
}
# Value types nested in messages: no schema_version of their own.
VALUE_FIELDS = {
    "NDArray": (("dtype", REQUIRED), ("shape", REQUIRED), ("data", REQUIRED)),
    "Image": (("format", REQUIRED), ("array", None), ("png", None)),
}
ITEMSIZE = {"uint8": 1, "int8": 1, "uint16": 2, "int16": 2, "int32": 4, "int64": 8, "float32": 4, "float64": 8, "bool": 1}
ERROR_CODES = ("bad_request", "version_mismatch", "not_found", "not_ready", "internal")


class WireError(Exception):
    """A message that cannot be used: answered as an ErrorReply (code, sentence, dotted field)."""

    def __init__(self, code: str, message: str, field: str | None = None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.field = field


def _plain(value):
    """numpy scalars and tuples -> what msgpack writes as the README says (ints, float64, lists)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)  # msgpack writes a Python float as float64, integral or not
    return value


def message(model: str, **fields) -> dict:
    """The map of one message: schema_version first, then every field in schema order."""
    spec = FIELDS[model]
    unknown = set(fields) - {name for name, _ in spec}
    if unknown:
        raise TypeError(f"{model} has no field(s) {sorted(unknown)}")
    out = {"schema_version": SCHEMA_VERSION}
    for name, default in spec:
        if name in fields:
            out[name] = fields[name]
        elif default is REQUIRED:
            raise TypeError(f"{model} needs {name!r}")
        else:
            out[name] = default
    return _plain(out)


def encode(model: str, **fields) -> bytes:
    return msgpack.packb(message(model, **fields), use_bin_type=True)


def nd(a: np.ndarray) -> dict:
    """An NDArray map: dtype, shape, data (little-endian, C order)."""
    a = np.asarray(a)
    if a.dtype.name not in ITEMSIZE:
        raise TypeError(f"dtype {a.dtype.name} cannot go on the wire")
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.name, "shape": [int(n) for n in a.shape], "data": a.tobytes()}


def _check_fields(raw, spec, name: str, where: str, versioned: bool = False) -> dict:
    """Refuse unknown fields, require the required ones, fill the defaults.

    ``versioned``: a message nested in another (a DatasetReply's KdSample) may carry its own
    schema_version, which must then be 1."""
    if not isinstance(raw, dict):
        raise WireError("bad_request", f"{name}{'.' + where if where else ''} must be a map, got a msgpack {type(raw).__name__}",
                        where or None)
    known = {f for f, _ in spec}
    if versioned and "schema_version" in raw:
        v = raw["schema_version"]
        if isinstance(v, bool) or v != SCHEMA_VERSION:
            path = f"{where}.schema_version" if where else "schema_version"
            raise WireError("version_mismatch", f"{name}.{path}: {v!r} is not supported (this student speaks {SCHEMA_VERSION})", path)
        known = known | {"schema_version"}
    for key in raw:
        if key not in known:
            path = f"{where}.{key}" if where else str(key)
            raise WireError("bad_request", f"{name}.{path}: unknown field", path)
    out = {}
    for f, default in spec:
        path = f"{where}.{f}" if where else f
        if f in raw:
            out[f] = raw[f]
        elif default is REQUIRED:
            raise WireError("bad_request", f"{name}.{path}: field required", path)
        else:
            out[f] = default
    return out


def decode(payload: bytes, model: str) -> dict:
    """Decode one message: a msgpack map, schema_version 1, no unknown field, every required one."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError("bad_request", f"payload of {len(payload)} bytes is over the limit of {MAX_PAYLOAD_BYTES}")
    try:
        raw = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=MAX_ARRAY_BYTES,
                              max_str_len=1024 * 1024, max_array_len=1_000_000, max_map_len=10_000)
    except Exception as exc:  # msgpack raises several types for bad input
        raise WireError("bad_request", f"payload is not valid msgpack ({type(exc).__name__}: {exc}); expected a {model} map") from None
    if not isinstance(raw, dict):
        raise WireError("bad_request", f"payload decodes to a msgpack {type(raw).__name__}, expected a map ({model})")
    if "schema_version" not in raw:
        raise WireError("bad_request", f"{model} needs 'schema_version' (this student speaks {SCHEMA_VERSION})", "schema_version")
    if isinstance(raw["schema_version"], bool) or raw["schema_version"] != SCHEMA_VERSION:
        raise WireError("version_mismatch", f"schema_version {raw['schema_version']!r} is not supported; this student speaks "
                        f"{SCHEMA_VERSION}", "schema_version")
    body = {k: v for k, v in raw.items() if k != "schema_version"}
    return _check_fields(body, FIELDS[model], model, "")


def array(value, field: str, model: str, dtype: str | None = None, ndim: int | None = None) -> np.ndarray:
    """A read-only numpy view on an NDArray map, every part of it checked first."""
    a = _check_fields(value, VALUE_FIELDS["NDArray"], model, field)
    if a["dtype"] not in ITEMSIZE:
        raise WireError("bad_request", f"{model}.{field}.dtype: {a['dtype']!r} is not one of {', '.join(ITEMSIZE)}", f"{field}.dtype")
    shape = a["shape"]
    if (not isinstance(shape, list) or len(shape) > 8
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise WireError("bad_request", f"{model}.{field}.shape: must be a list of at most 8 non-negative ints, got {shape!r}",
                        f"{field}.shape")
    if not isinstance(a["data"], (bytes, bytearray)):
        raise WireError("bad_request", f"{model}.{field}.data: must be msgpack bin", f"{field}.data")
    nbytes = math.prod(shape) * ITEMSIZE[a["dtype"]]
    if nbytes > MAX_ARRAY_BYTES:
        raise WireError("bad_request", f"{model}.{field}: {nbytes} bytes is over the limit of {MAX_ARRAY_BYTES}", field)
    if len(a["data"]) != nbytes:
        raise WireError("bad_request", f"{model}.{field}: data holds {len(a['data'])} bytes but shape {shape} and dtype "
                        f"{a['dtype']} need {nbytes}", f"{field}.data")
    if dtype is not None and a["dtype"] != dtype:
        raise WireError("bad_request", f"{model}.{field}: must be {dtype}, got {a['dtype']}", f"{field}.dtype")
    if ndim is not None and len(shape) != ndim:
        raise WireError("bad_request", f"{model}.{field}: must have {ndim} dimensions, got shape {shape}", f"{field}.shape")
    return np.frombuffer(a["data"], dtype=np.dtype(a["dtype"]).newbyteorder("<")).reshape(shape)


def image_count(value, field: str, model: str) -> tuple[int, dict]:
    """(how many images, the Image map re-written in schema order) of an Image map."""
    img = _check_fields(value, VALUE_FIELDS["Image"], model, field)
    if img["format"] == "raw":
        if img["array"] is None or img["png"] is not None:
            raise WireError("bad_request", f"{model}.{field}: format raw needs 'array' and no 'png'", field)
        a = array(img["array"], f"{field}.array", model, dtype="uint8")
        if a.ndim not in (3, 4) or a.shape[-1] != 3:
            raise WireError("bad_request", f"{model}.{field}.array: a raw image must be uint8 (H, W, 3) or (N, H, W, 3), got "
                            f"shape {list(a.shape)}", f"{field}.array.shape")
        if min(a.shape[-3:-1]) < 8:
            raise WireError("bad_request", f"{model}.{field}.array: local maps of at least 8 x 8 pixels, got {list(a.shape)}",
                            f"{field}.array.shape")
        n = 1 if a.ndim == 3 else a.shape[0]
        body = {"format": "raw", "array": {"dtype": "uint8", "shape": list(a.shape), "data": img["array"]["data"]}, "png": None}
        return n, body
    if img["format"] == "png":
        if img["png"] is None or img["array"] is not None:
            raise WireError("bad_request", f"{model}.{field}: format png needs 'png' and no 'array'", field)
        if not isinstance(img["png"], (bytes, bytearray)):
            raise WireError("bad_request", f"{model}.{field}.png: must be msgpack bin", f"{field}.png")
        return 1, {"format": "png", "array": None, "png": img["png"]}
    raise WireError("bad_request", f"{model}.{field}.format: must be 'raw' or 'png', got {img['format']!r}", f"{field}.format")


def error_map(payload: bytes) -> dict:
    """An error reply's ErrorReply map (or an 'internal' one if it is not one)."""
    try:
        err = decode(payload, "ErrorReply")
        if err["code"] in ERROR_CODES and isinstance(err["message"], str):
            return err
    except WireError:
        pass
    return {"code": "internal", "message": f"undecodable error reply: {bytes(payload)[:200]!r}", "field": None}


class NoReply(Exception):
    pass


def query(session: zenoh.Session, key: str, payload: bytes, timeout: float) -> tuple[str, bytes | dict]:
    """One request: ("ok", the reply's bytes) or ("err", its ErrorReply map); NoReply when nothing answers."""
    t0 = time.monotonic()
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return "ok", reply.ok.payload.to_bytes()
        body = reply.err.payload.to_bytes()
        if body == TIMEOUT_PAYLOAD:
            raise NoReply(f"no reply on {key} within {timeout:g} s")
        return "err", error_map(body)
    if time.monotonic() - t0 < 0.5 * timeout:
        raise NoReply(f"nothing serves {key}")
    raise NoReply(f"no reply on {key} within {timeout:g} s")


# -------------------------------------------------------------- the action frame (DESIGN section 7)
# A KdSample's lmd, target and safe are in the canonical frame of its local map. phi (degrees,
# counter-clockwise, robot frame; embed/{ws}/lmd's phi_deg) rounded to whole 30-degree steps,
# m = floor(phi/30 + 0.5) mod 12 (halves up), turns the change of frame into a cyclic shift of
# actions 1..12; action 0 (theta_o) stays. Robot -> canonical: canonical j takes robot
# 1 + ((j-1) + m) mod 12. Canonical -> robot: robot k takes canonical 1 + ((k-1) - m) mod 12.

def shift_steps(phi_deg) -> np.ndarray:
    return np.mod(np.floor(np.asarray(phi_deg, dtype=np.float64) / 30.0 + 0.5), N_TURNS).astype(np.int64)


def choose(probs: np.ndarray, temperature: float, draws: np.ndarray | None) -> np.ndarray:
    """Actions (N,) from safe probabilities (N, 13): argmax at temperature 0 (ties: the lowest
    index), else the first action whose cumulative weight p^(1/T) exceeds draw x total."""
    if temperature == 0 or draws is None:
        return np.argmax(probs, axis=1)
    with np.errstate(divide="ignore"):
        logw = np.log(probs) / temperature
    top = logw.max(axis=1, keepdims=True)
    w = np.where(probs > 0, np.exp(logw - np.where(np.isfinite(top), top, 0.0)), 0.0)
    cum = np.cumsum(w, axis=1)
    pick = (cum <= draws[:, None] * cum[:, -1:]).sum(axis=1)
    last = w.shape[1] - 1 - np.argmax((w > 0)[:, ::-1], axis=1)
    return np.where(cum[:, -1] > 0, np.minimum(pick, last), np.argmax(probs, axis=1))


def canonical_to_robot(v: np.ndarray, phi_deg) -> np.ndarray:
    """(N, 13) rows in the canonical frame of their map -> the robot frame."""
    v = np.asarray(v)
    m = shift_steps(phi_deg).reshape(-1, 1)
    src = 1 + (np.arange(N_TURNS)[None, :] - m) % N_TURNS
    out = v.copy()
    out[:, 1:] = np.take_along_axis(v, src, axis=1)
    return out


def robot_to_canonical(v: np.ndarray, phi_deg) -> np.ndarray:
    """Inverse of canonical_to_robot: canonical j takes robot 1 + ((j-1) + m) mod 12 (not needed
    to act; it states the convention the other way, as the transfer module applies it)."""
    v = np.asarray(v)
    m = shift_steps(phi_deg).reshape(-1, 1)
    src = 1 + (np.arange(N_TURNS)[None, :] + m) % N_TURNS
    out = v.copy()
    out[:, 1:] = np.take_along_axis(v, src, axis=1)
    return out


# ------------------------------------------------------------------------------------ the data set
class Unavailable(Exception):
    """Not there yet (no router, no dataset service, an empty data set): worth another try."""


class Fatal(Exception):
    """Another try will not help (a reply this student cannot use, a name already taken)."""


def download(session, key: str, merged: bool, page: int, timeout: float, max_samples: int, workspace: str,
             stop: threading.Event) -> dict:
    """Every sample of the data set, page by page; the arrays stacked."""
    lmd, target, safe, weight, shift_ok = [], [], [], [], 0
    dropped: dict[str, int] = {}
    offset, pages, total = 0, 0, None
    while True:
        if stop.is_set():
            raise Unavailable("stopped")
        try:
            kind, body = query(session, key, encode("DatasetRequest", offset=offset, limit=page, merged=merged), timeout)
        except NoReply as exc:
            raise Unavailable(f"{exc}; is the transfer module (`lmdpgn serve distill`) running?") from None
        if kind == "err":
            where = f" (field {body['field']})" if body.get("field") else ""
            text = f"{key} answered {body['code']}{where}: {body['message']}"
            if body["code"] in ("bad_request", "version_mismatch"):
                raise Fatal(text)
            raise Unavailable(text)
        try:
            rep = decode(body, "DatasetReply")
        except WireError as exc:
            raise Fatal(f"the reply of {key} does not decode: {exc.message}") from None
        if not isinstance(rep["samples"], list) or not isinstance(rep["total"], int):
            raise Fatal(f"the reply of {key} has no list of samples or no total")
        pages += 1
        total = rep["total"]  # the data set may grow while we page through it: the latest total
        max_pages = min(total, max_samples) // page + 3  # bounded: a service that never says null cannot keep us
        for raw in rep["samples"]:
            try:
                s = _check_fields(raw, FIELDS["KdSample"], "KdSample", "", versioned=True)
                x = array(raw["lmd"], "lmd", "KdSample", dtype="float32", ndim=1)
                t = array(raw["target"], "target", "KdSample", dtype="float32", ndim=1)
                m = array(raw["safe"], "safe", "KdSample", dtype="bool", ndim=1)
                dim = len(lmd[0]) if lmd else x.shape[0]  # the first usable sample fixes the descriptor's length
                if not 1 <= x.shape[0] <= MAX_LMD_DIM or x.shape[0] != dim or t.shape[0] != NUM_ACTIONS or m.shape[0] != NUM_ACTIONS:
                    raise WireError("bad_request", f"lmd ({dim},), target (13,), safe (13,)")
                if s["workspace"] != workspace:
                    raise WireError("bad_request", "another workspace")
                w = s["merged"]
                if not isinstance(w, int) or isinstance(w, bool) or w < 1:
                    raise WireError("bad_request", "merged must be an int >= 1")
            except WireError as exc:
                dropped[exc.message] = dropped.get(exc.message, 0) + 1
                continue
            if isinstance(s["phi_deg"], (int, float)) and not isinstance(s["phi_deg"], bool) and \
                    int(shift_steps(s["phi_deg"])) == s["shift"]:
                shift_ok += 1
            lmd.append(x)
            target.append(t)
            safe.append(m)
            weight.append(w)
        nxt = rep["next_offset"]
        if nxt is None or len(lmd) >= max_samples:
            break
        if not isinstance(nxt, int) or isinstance(nxt, bool) or nxt <= offset:
            raise Fatal(f"{key} gave next_offset {nxt!r} after offset {offset}: paging must move forward")
        if pages >= max_pages:
            raise Fatal(f"{key} has not ended after {pages} pages of {page} for a total of {total}")
        offset = nxt
    if not lmd:
        why = f" ({sum(dropped.values())} unusable: {dropped})" if dropped else ""
        raise Unavailable(f"the data set on {key} is empty{why}")
    n = min(len(lmd), max_samples)
    return {
        "lmd": np.stack(lmd[:n]).astype(np.float64), "target": np.stack(target[:n]).astype(np.float64),
        "safe": np.stack(safe[:n]), "merged": np.asarray(weight[:n], dtype=np.float64),
        "total": total, "pages": pages, "dropped": dropped, "shift_ok": shift_ok, "received": len(lmd),
    }


# --------------------------------------------------------------------------------------- the model
class SoftmaxRegression:
    """p(a | x) = softmax(x W + b), over the 13 actions of the canonical frame; x is the LMD."""

    def __init__(self, dim: int, n_actions: int = NUM_ACTIONS):
        self.W = np.zeros((dim, n_actions))
        self.b = np.zeros(n_actions)

    def probs(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        z = x @ self.W + self.b
        if mask is not None:
            z = np.where(mask, z, -np.inf)
        z = z - z.max(axis=1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=1, keepdims=True)


def _kl(t: np.ndarray, p: np.ndarray, w: np.ndarray) -> float:
    """sum_i w_i KL(t_i || p_i), w summing to 1 (0 log 0 = 0)."""
    pos = t > 0
    terms = np.zeros_like(t)
    terms[pos] = t[pos] * (np.log(t[pos]) - np.log(np.maximum(p[pos], 1e-300)))
    return float(w @ terms.sum(axis=1))


def _agreement(p: np.ndarray, t: np.ndarray, w: np.ndarray) -> float:
    """Weighted share of samples whose most probable action is the teacher's best (ties: lowest index)."""
    return float(w @ (np.argmax(p, axis=1) == np.argmax(t, axis=1)))


def fit(data: dict, *, iters: int, lr: float, l2: float, holdout: float, seed: int, weighting: str,
        mask_unsafe: bool, max_seconds: float, stop: threading.Event) -> SoftmaxRegression:
    """Full-batch Adam on the weighted KL(target || model).

    Targets are L1-normalised; rows with no target mass are dropped. With ``mask_unsafe`` the
    softmax of a sample runs over its safe actions only (plus any action its target weighs), the
    same restriction the student applies when it acts, so the model learns the teacher's
    preferences among safe actions and spends nothing on pushing down actions the bumper forbids.
    ``weighting`` merged: a sample counts ``merged`` times (the merged data set then weighs places
    as the raw one does); uniform: every sample once.
    """
    x, t, safe, merged = data["lmd"], data["target"], data["safe"], data["merged"]
    mass = t.sum(axis=1)
    keep = np.isfinite(x).all(axis=1) & np.isfinite(t).all(axis=1) & (mass > 0) & (t >= 0).all(axis=1)
    if not keep.all():
        log.info("training: dropped %d samples with no usable target", int((~keep).sum()))
    x, t, safe, merged = x[keep], t[keep] / mass[keep, None], safe[keep], merged[keep]
    if not len(x):
        raise Fatal("no sample of the data set has a usable target (all zero or not finite)")
    mask = (safe | (t > 0)) if mask_unsafe else np.ones_like(safe, dtype=bool)
    w_all = merged if weighting == "merged" else np.ones(len(x))
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(x))
    n_val = int(round(holdout * len(x))) if len(x) >= 20 else 0
    val, tr = order[:n_val], order[n_val:]
    w_tr = w_all[tr] / w_all[tr].sum()
    w_val = w_all[val] / w_all[val].sum() if n_val else None

    # A constant policy as the bar to clear: the weighted mean target, restricted to safe actions.
    prior = np.where(mask, (w_tr @ t[tr])[None, :], 0.0)
    prior = prior / np.maximum(prior.sum(axis=1, keepdims=True), 1e-300)

    model = SoftmaxRegression(x.shape[1], t.shape[1])
    xt, tt, mt = x[tr], t[tr], mask[tr]
    params = [model.W, model.b]
    m1 = [np.zeros_like(p) for p in params]
    m2 = [np.zeros_like(p) for p in params]
    b1, b2, eps = 0.9, 0.999, 1e-8
    t0 = time.monotonic()
    every = max(1, iters // 5)
    for it in range(1, iters + 1):
        p = model.probs(xt, mt)
        g = (p - tt) * w_tr[:, None]  # d KL / d logits, per sample, weighted
        grads = [xt.T @ g + l2 * model.W, g.sum(axis=0)]
        for i, (param, grad) in enumerate(zip(params, grads)):
            m1[i] = b1 * m1[i] + (1 - b1) * grad
            m2[i] = b2 * m2[i] + (1 - b2) * grad * grad
            param -= lr * (m1[i] / (1 - b1 ** it)) / (np.sqrt(m2[i] / (1 - b2 ** it)) + eps)
        last = it == iters or stop.is_set() or time.monotonic() - t0 > max_seconds
        if it % every == 0 or last:
            p = model.probs(xt, mt)
            line = f"training: iter {it}/{iters}  loss KL {_kl(tt, p, w_tr):.4f}  top-1 {_agreement(p, tt, w_tr):.3f}"
            if n_val:
                pv = model.probs(x[val], mask[val])
                line += f"  held-out KL {_kl(t[val], pv, w_val):.4f} top-1 {_agreement(pv, t[val], w_val):.3f}"
            log.info(line)
        if last:
            if it < iters and not stop.is_set():
                log.info("training: stopped at iteration %d after --train-seconds %g", it, max_seconds)
            break
    if n_val:
        log.info("trained in %.1f s on %d samples, %d held out: held-out top-1 %.3f (the constant policy: %.3f), "
                 "KL %.4f (constant: %.4f)", time.monotonic() - t0, len(tr), n_val,
                 _agreement(model.probs(x[val], mask[val]), t[val], w_val), _agreement(prior[val], t[val], w_val),
                 _kl(t[val], model.probs(x[val], mask[val]), w_val), _kl(t[val], prior[val], w_val))
    else:
        log.info("trained in %.1f s on %d samples (too few to hold any out)", time.monotonic() - t0, len(tr))
    return model


# ------------------------------------------------------------------------------------- the service
class Student:
    """The queryables and the token of one running student."""

    def __init__(self, session, prefix: str, name: str, workspace: str, model: SoftmaxRegression, *,
                 embed_timeout: float, k: int | None, data_k: int | None):
        self.session = session
        self.name, self.workspace, self.model = name, workspace, model
        self.embed_timeout, self.k, self.data_k = embed_timeout, k, data_k
        self.embed_key = KEY_EMBED_LMD.format(prefix=prefix, workspace=workspace)
        self.act_key = KEY_STUDENT_ACT.format(prefix=prefix, name=name, workspace=workspace)
        self.health_key = KEY_HEALTH.format(prefix=prefix, service="student", instance=name)
        self.alive_key = KEY_ALIVE.format(prefix=prefix, service="student", instance=name)
        self.started = time.monotonic()
        self.requests = self.errors = 0
        self._lock = threading.Lock()
        self.rng = np.random.default_rng()  # draws for requests that bring none
        self._embed_seen = False
        self._queryables, self._threads, self._token = [], [], None

    def start(self) -> None:
        for key, handler, model in ((self.health_key, self.health, "HealthRequest"),
                                    (self.act_key, self.act, "StudentActRequest")):
            q = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(1024), complete=True)
            th = threading.Thread(target=self._work, args=(q, key, handler, model), name=f"serve:{key}", daemon=True)
            self._queryables.append(q)
            self._threads.append(th)
            th.start()
        # The token last: once it is up, both endpoints answer.
        self._token = self.session.liveliness().declare_token(self.alive_key)

    def close(self) -> None:
        for thing in ([self._token] if self._token is not None else []) + self._queryables:
            try:
                thing.undeclare()
            except Exception:
                log.debug("already undeclared", exc_info=True)
        for th in self._threads:
            th.join(timeout=5.0)

    def _work(self, queryable, key: str, handler, model: str) -> None:
        # Iterate rather than recv(): a blocked recv() keeps the queryable borrowed and makes
        # undeclare() fail; the iteration ends when the queryable is undeclared.
        for q in queryable:
            try:
                self._answer(q, key, handler, model)
            finally:
                q.drop()  # a query kept alive delays its final reply

    def _answer(self, q, key: str, handler, model: str) -> None:
        error = None
        try:
            request = decode(q.payload.to_bytes() if q.payload is not None else b"", model)
            payload = handler(request)
        except WireError as exc:
            error = exc
        except Exception as exc:  # a bug must not end the student: log it, answer internal
            log.exception("answering %s failed", key)
            error = WireError("internal", f"{type(exc).__name__}: {exc}")
        with self._lock:
            self.requests += 1
            self.errors += error is not None
        try:
            if error is None:
                q.reply(key, payload)
            else:
                log.info("%s: %s %s: %s", key, error.code, error.field or "-", error.message)
                q.reply_err(encode("ErrorReply", code=error.code, message=error.message, field=error.field))
        except Exception:
            log.exception("could not send the reply on %s", key)

    def health(self, _request: dict) -> bytes:
        with self._lock:
            requests, errors = self.requests, self.errors
        return encode("HealthReply", service="student", instance=self.name, version=VERSION,
                      uptime_s=time.monotonic() - self.started, workspaces=[self.workspace],
                      requests=requests, errors=errors, endpoints=[self.health_key, self.act_key])

    def act(self, req: dict) -> bytes:
        n, maps = image_count(req["local_maps"], "local_maps", "StudentActRequest")
        if not 1 <= n <= MAX_BATCH:
            raise WireError("bad_request", f"StudentActRequest.local_maps: 1..{MAX_BATCH} local maps, got {n}", "local_maps.array.shape")
        safe = array(req["safe"], "safe", "StudentActRequest", dtype="bool", ndim=2)
        if safe.shape != (n, NUM_ACTIONS):
            raise WireError("bad_request", f"StudentActRequest.safe: must be bool ({n}, {NUM_ACTIONS}) for {n} local map(s), got "
                            f"shape {list(safe.shape)}", "safe")
        phi, rre = self.embed(maps, n)
        canonical = self.model.probs(rre)  # (N, 13), canonical frame of each map
        robot = canonical_to_robot(canonical, phi) * safe
        total = robot.sum(axis=1, keepdims=True)
        probs = np.divide(robot, total, out=np.zeros_like(robot), where=total > 0)
        actions = choose(probs, *self.how_to_choose(req, n))
        actions[~safe.any(axis=1)] = 0  # nothing safe: theta_o, the simulator draws a free heading itself
        return encode("StudentActReply", actions=[int(a) for a in actions], probs=nd(probs.astype(np.float32)))

    def how_to_choose(self, req: dict, n: int) -> tuple[float, np.ndarray | None]:
        """(temperature, draws (N,) or None) of a StudentActRequest, checked."""
        t = req["temperature"]
        if t is None:
            t = TEMPERATURE
        elif isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= MAX_TEMPERATURE:
            raise WireError("bad_request", f"StudentActRequest.temperature: a number in [0, {MAX_TEMPERATURE}], got {t!r}", "temperature")
        if req["draws"] is None:
            with self._lock:
                return float(t), (self.rng.random(n) if t > 0 else None)
        draws = array(req["draws"], "draws", "StudentActRequest", dtype="float64", ndim=1)
        if draws.shape != (n,) or not np.all((draws >= 0) & (draws < 1)):
            raise WireError("bad_request", f"StudentActRequest.draws: {n} numbers in [0, 1), one per map", "draws")
        return float(t), draws

    def embed(self, maps: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
        """phi_deg (N,) and rre (N, D) of the local maps, from embed/{ws}/lmd (D: the model's input)."""
        try:
            kind, body = query(self.session, self.embed_key, encode("LmdEmbedRequest", maps=maps, k=self.k), self.embed_timeout)
        except NoReply as exc:
            raise WireError("not_ready", f"{exc}: the student needs the embedding service (`lmdpgn serve embedding`)") from None
        if kind == "err":
            if body["code"] == "bad_request":
                theirs = body.get("field")
                field = "local_maps" + (theirs[len("maps"):] if theirs and theirs.startswith("maps") else "")
                raise WireError("bad_request", f"the embedding service refused the local maps: {body['message']}", field)
            raise WireError("not_ready", f"the embedding service answered {body['code']}: {body['message']}")
        try:
            rep = decode(body, "LmdEmbedReply")
            rre = array(rep["rre"], "rre", "LmdEmbedReply", dtype="float32", ndim=2)
            phi = rep["phi_deg"]
            dim = self.model.W.shape[0]
            if (not isinstance(phi, list) or len(phi) != n or rre.shape != (n, dim)
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in phi)):
                raise WireError("internal", f"phi_deg must be {n} finite numbers and rre float32 ({n}, {dim}), got "
                                f"{len(phi) if isinstance(phi, list) else phi!r} and {list(rre.shape)}")
        except WireError as exc:
            raise WireError("internal", f"the reply of {self.embed_key} is unusable: {exc.message}") from None
        if not self._embed_seen:
            self._embed_seen = True
            log.info("embedding: %s answers with model %s, k %s", self.embed_key, rep.get("model"), rep.get("k"))
            if self.data_k is not None and rep.get("k") != self.data_k:
                log.warning("embedding: k %s differs from the data set's descriptors (%s non-zero entries): pass --k %s "
                            "if the transfer module embedded with that", rep.get("k"), self.data_k, self.data_k)
        return np.asarray(phi, dtype=np.float64), np.asarray(rre, dtype=np.float64)


# ------------------------------------------------------------------------------------------ main
def open_session(endpoints: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')  # services are clients of the router, never peers
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise Unavailable(f"cannot reach a Zenoh router at {', '.join(endpoints)} ({str(exc).split(' at ')[0]})") from None


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="A student written from the wire contract alone: it downloads kd/{ws}/dataset, "
                                 "fits a numpy softmax regression and serves student/{name}/{ws}/act.")
    ap.add_argument("--name", required=True, help="the student's name in its keys (1-64 of A-Za-z0-9_.-)")
    ap.add_argument("--workspace", required=True, help="the workspace whose data set it learns and whose maps it acts on")
    ap.add_argument("--connect", action="append", default=None,
                    help="Zenoh endpoint of the router (repeat or comma-separate; env LMDPGN_CONNECT; default tcp/127.0.0.1:7447)")
    ap.add_argument("--prefix", default=os.environ.get("LMDPGN_PREFIX") or "lmdpgn", help="key prefix (env LMDPGN_PREFIX; default lmdpgn)")
    ap.add_argument("--wait", type=float, default=120.0, help="seconds to keep trying for a router and a non-empty data set (default 120)")
    ap.add_argument("--max-seconds", type=float, default=0.0, help="stop after serving this many seconds (0: until SIGINT/SIGTERM)")
    ap.add_argument("--raw", action="store_true", help="learn from every raw sample instead of the merged data set")
    ap.add_argument("--weighting", choices=("merged", "uniform"), default="merged",
                    help="a sample counts `merged` times (default) or once")
    ap.add_argument("--no-mask", action="store_true", help="train the softmax over all 13 actions, not only the safe ones")
    ap.add_argument("--iters", type=int, default=400, help="full-batch Adam iterations (default 400)")
    ap.add_argument("--lr", type=float, default=0.05, help="Adam learning rate (default 0.05)")
    ap.add_argument("--l2", type=float, default=1e-4, help="L2 penalty on the weights (default 1e-4)")
    ap.add_argument("--holdout", type=float, default=0.1, help="share of samples held out to report accuracy (default 0.1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the held-out split (default 0)")
    ap.add_argument("--train-seconds", type=float, default=30.0, help="stop training after this many seconds (default 30)")
    ap.add_argument("--page", type=int, default=1024, help="samples per DatasetRequest (1..4096, default 1024)")
    ap.add_argument("--max-samples", type=int, default=500_000, help="download at most this many samples (default 500000)")
    ap.add_argument("--k", type=int, default=None, help="top-K asked of embed/{ws}/lmd (default: the embedding service's own)")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply of the dataset and embedding services")
    a = ap.parse_args(argv)
    for what in ("name", "workspace"):
        v = getattr(a, what)
        if not _PARAM.match(v) or v in (".", ".."):
            ap.error(f"--{what} {v!r} cannot go into a key: use 1-64 letters, digits, '_', '.' or '-'")
    if not _PREFIX.match(a.prefix):
        ap.error(f"--prefix {a.prefix!r} must be 1-4 chunks of letters, digits, '_', '.', '-' separated by '/'")
    if not 1 <= a.page <= 4096:
        ap.error("--page must be 1..4096 (DatasetRequest.limit)")
    if not 0 <= a.holdout <= 0.5:
        ap.error("--holdout must be 0..0.5")
    if a.iters < 1 or a.wait < 0 or a.max_seconds < 0 or a.timeout <= 0 or a.max_samples < 1:
        ap.error("--iters and --max-samples must be >= 1, --wait and --max-seconds >= 0, --timeout > 0")
    if a.k is not None and not 1 <= a.k <= 50:
        ap.error("--k must be 1..50 (LmdEmbedRequest.k)")
    raw = a.connect or [os.environ.get("LMDPGN_CONNECT") or "tcp/127.0.0.1:7447"]
    a.connect = [e.strip() for v in raw for e in v.split(",") if e.strip()]
    return a


def main(argv=None) -> int:
    a = parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s %(levelname)s foreign-student {a.name}: %(message)s")
    stop = threading.Event()
    signals: list[int] = []

    def on_signal(signum, _frame):  # only set the event here; the main loop says so
        signals.append(signum)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)

    dataset_key = KEY_DATASET.format(prefix=a.prefix, workspace=a.workspace)
    session = None
    try:
        # 1. a router and a non-empty data set, within --wait seconds
        deadline = time.monotonic() + a.wait
        delay, attempt = 0.5, 0
        while True:
            attempt += 1
            try:
                if session is None:
                    session = open_session(a.connect)
                    taken = [r for r in session.liveliness().get(
                        KEY_ALIVE.format(prefix=a.prefix, service="student", instance=a.name), timeout=2.0) if r.ok is not None]
                    if taken:
                        raise Fatal(f"a student named {a.name!r} is already live on {a.prefix}/alive/student/{a.name}: choose another --name")
                data = download(session, dataset_key, not a.raw, a.page, a.timeout, a.max_samples, a.workspace, stop)
                break
            except Unavailable as exc:
                if stop.is_set():
                    log.info("signal %d: stopping before serving", signals[0])
                    return 0
                left = deadline - time.monotonic()
                if left <= 0:
                    log.error("no usable data set on %s after %g s (%d tries; last: %s), so the student cannot start.",
                              dataset_key, a.wait, attempt, exc)
                    return 2
                pause = min(delay, left)
                log.info("try %d: %s; next try in %.1f s (%.0f s left of --wait %g)", attempt, exc, pause, left, a.wait)
                if stop.wait(pause):
                    log.info("signal %d: stopping before serving", signals[0])
                    return 0
                delay = min(2 * delay, 10.0)
        # the top-K of the descriptors: their non-zero entries, counted where no merging averaged them
        single = data["merged"] == 1
        nonzero = np.count_nonzero(data["lmd"][single] if single.any() else data["lmd"], axis=1)
        data_k = int(np.bincount(nonzero).argmax())
        log.info("downloaded %d samples in %d page(s) from %s (%s data set, total %d; they stand for %d raw samples; "
                 "descriptors with %d non-zero entries most often)", len(data["lmd"]), data["pages"], dataset_key,
                 "raw" if a.raw else "merged", data["total"], int(data["merged"].sum()), data_k)
        if data["dropped"]:
            log.warning("dropped %d unusable samples: %s", sum(data["dropped"].values()), data["dropped"])
        if data["shift_ok"] != data["received"]:
            log.warning("%d of %d samples have a shift that is not floor(phi/30 + 0.5) mod 12: the frame convention differs",
                        data["received"] - data["shift_ok"], data["received"])

        # 2. the model
        model = fit(data, iters=a.iters, lr=a.lr, l2=a.l2, holdout=a.holdout, seed=a.seed, weighting=a.weighting,
                    mask_unsafe=not a.no_mask, max_seconds=a.train_seconds, stop=stop)
        if stop.is_set():
            log.info("signal %d during training: stopping", signals[0])
            return 0

        # 3. serve (the name checked again: training took a while)
        if any(r.ok is not None for r in session.liveliness().get(
                KEY_ALIVE.format(prefix=a.prefix, service="student", instance=a.name), timeout=2.0)):
            raise Fatal(f"a student named {a.name!r} came up on {a.prefix}/alive/student/{a.name} while this one trained: "
                        "choose another --name")
        student = Student(session, a.prefix, a.name, a.workspace, model, embed_timeout=a.timeout, k=a.k, data_k=data_k)
        student.start()
        log.info("serving %s (health %s, token %s)%s", student.act_key, student.health_key, student.alive_key,
                 f" for {a.max_seconds:g} s" if a.max_seconds > 0 else "")
        try:
            end = time.monotonic() + a.max_seconds if a.max_seconds > 0 else math.inf
            while not stop.wait(min(0.5, max(0.0, end - time.monotonic()))):
                if time.monotonic() >= end:
                    log.info("--max-seconds %g reached", a.max_seconds)
                    break
            if signals:
                log.info("signal %d: stopping", signals[0])
        finally:
            student.close()
            log.info("stopped after %d requests (%d errors)", student.requests, student.errors)
        return 0
    except Fatal as exc:
        log.error("%s", exc)
        return 2
    finally:
        if session is not None:
            session.close()


if __name__ == "__main__":
    sys.exit(main())
