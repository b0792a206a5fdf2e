"""Every key expression of the mesh, and the one registry of endpoints.

Keys are ``{prefix}/{template}`` with the template's ``{parameters}`` filled in. The prefix
defaults to ``lmdpgn`` and is overridden by the ``LMDPGN_PREFIX`` environment variable or the
``prefix`` argument. Parameters are validated so that no wildcard (``*``, ``**``), selector
(``$``, ``?``, ``#``) or separator (``/``) can be smuggled into a key.
"""

from __future__ import annotations

import functools
import os
import re
import string
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel

from protocol import distill, embedding, evaluate, mesh, oracle, sim, student, teacher
from protocol.limits import MAX_BATCH

DEFAULT_PREFIX = "lmdpgn"
_PARAM = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_PREFIX = re.compile(r"^[A-Za-z0-9_.-]{1,64}(/[A-Za-z0-9_.-]{1,64}){0,3}$")

Kind = Literal["query", "publish", "liveliness"]


def prefix(explicit: str | None = None) -> str:
    """The key prefix in force: the argument, else ``LMDPGN_PREFIX``, else ``lmdpgn``."""
    p = explicit or os.environ.get("LMDPGN_PREFIX") or DEFAULT_PREFIX
    if not _PREFIX.fullmatch(p):
        raise ValueError(f"key prefix {p!r} must be 1-4 chunks of letters, digits, '_', '.', '-' separated by '/'")
    return p


class KeyParamError(ValueError):
    """A key, or one of its parameters, that is not one concrete key of an endpoint. ``field`` names
    the parameter at fault (``workspace``), or is ``key`` when the key is not of the endpoint's form."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def check_param(name: str, value: str) -> str:
    """Return ``value`` if it is safe inside a key expression and a file name, else raise
    ``KeyParamError`` (a ValueError) naming ``name``.

    Safe: 1-64 ASCII letters, digits, '_', '.', '-', and not '.' or '..' (services build paths
    such as ``models/{workspace}/fpv.pt`` from a workspace).
    """
    if not isinstance(value, str) or not _PARAM.fullmatch(value) or value in (".", ".."):
        raise KeyParamError(
            name,
            f"{name} {value!r} cannot go into a key expression: use 1-64 letters, digits, '_', '.' or '-', "
            "not '.' or '..' (no '/', '*', '$', '?', '#', spaces)",
        )
    return value


@dataclass(frozen=True)
class Endpoint:
    """One place on the mesh: a key template, its kind, and its messages."""

    template: str
    kind: Kind
    request: type[BaseModel] | None
    reply: type[BaseModel] | None
    doc: str
    planned: bool = False
    """defined for the later steps (teacher, transfer module, student, evaluator); no service
    of this version answers it yet"""

    @property
    def params(self) -> list[str]:
        return [f for _, f, _, _ in string.Formatter().parse(self.template) if f]

    def key(self, prefix_: str | None = None, **params: str) -> str:
        """The concrete key, every parameter checked."""
        missing = set(self.params) - set(params)
        extra = set(params) - set(self.params)
        if missing or extra:
            raise TypeError(f"{self.template} takes {self.params}; missing {sorted(missing)}, unexpected {sorted(extra)}")
        checked = {k: check_param(k, v) for k, v in params.items()}
        return f"{prefix(prefix_)}/{self.template.format(**checked)}"

    def pattern(self, prefix_: str | None = None, **params: str) -> str:
        """A key expression with ``*`` for every parameter not given (for serving all workspaces)."""
        filled = {p: check_param(p, params[p]) if p in params else "*" for p in self.params}
        return f"{prefix(prefix_)}/{self.template.format(**filled)}"

    def parse(self, key: str, prefix_: str | None = None) -> dict[str, str]:
        """The parameters of a concrete key of this endpoint, each checked as ``key`` checks it.

        Raises ``KeyParamError``: on ``key`` when the key is not of this endpoint's form (a query on
        ``lmdpgn/**`` reaches every queryable), on the parameter when it is a wildcard (``*``,
        ``a$*``) or cannot go into a key.
        """
        p = prefix(prefix_)
        m = _key_regex(self.template, p).fullmatch(str(key))
        if not m:
            raise KeyParamError("key", f"key {str(key)!r} is not one key of {p}/{self.template}: ask one concrete key, "
                                "without wildcards")
        return {k: check_param(k, v) for k, v in m.groupdict().items()}


@functools.lru_cache(maxsize=256)
def _key_regex(template: str, prefix_: str) -> re.Pattern:
    rx = re.escape(f"{prefix_}/{template}")
    for _, p, _, _ in string.Formatter().parse(template):
        if p:
            rx = rx.replace(re.escape("{" + p + "}"), f"(?P<{p}>[^/]+)")
    return re.compile(rx)


ALIVE = Endpoint("alive/{service}/{instance}", "liveliness", None, None,
                 "liveliness token: the service instance is up, declared after its queryables (a student: alive/student/{name})")
HEALTH = Endpoint("{service}/{instance}/health", "query", mesh.HealthRequest, mesh.HealthReply,
                  "version, uptime, workspaces, requests served, errors")

SIM_INFO = Endpoint("sim/{workspace}/info", "query", sim.InfoRequest, sim.InfoReply,
                    "workspace facts: grid, goal, start range, free-space box")
SIM_RESET = Endpoint("sim/{workspace}/reset", "query", sim.ResetRequest, sim.Observations, "start episodes; first observations")
SIM_STEP = Endpoint("sim/{workspace}/step", "query", sim.StepRequest, sim.Observations, "apply one action to each of several episodes")
SIM_RENDER = Endpoint("sim/{workspace}/render", "query", sim.RenderRequest, sim.RenderReply,
                      "batched rendering of arbitrary poses, for data sets")
SIM_POSE = Endpoint("sim/{workspace}/pose/{episode}", "publish", None, sim.PoseUpdate, "live pose of a running episode")
# One simulator replica by its instance (the name in its token alive/sim/{instance}): an episode lives in the replica
# that started it, so a client that spreads episodes over replicas asks each one its own (services/mesh/replicas.py).
# A literal 'at' chunk, not '@{instance}': Zenoh's '@' chunks are verbatim, which no '*' of an ACL rule matches.
SIM_AT_INFO = Endpoint("sim/{workspace}/at/{instance}/info", "query", sim.InfoRequest, sim.InfoReply,
                       "workspace facts, from one simulator replica")
SIM_AT_RESET = Endpoint("sim/{workspace}/at/{instance}/reset", "query", sim.ResetRequest, sim.Observations,
                        "start episodes on one simulator replica")
SIM_AT_STEP = Endpoint("sim/{workspace}/at/{instance}/step", "query", sim.StepRequest, sim.Observations,
                       "step episodes of one simulator replica")

ORACLE_DISTANCE = Endpoint("oracle/{workspace}/distance", "query", oracle.DistanceRequest, oracle.DistanceReply,
                           "geodesic distances to the goal (training only)")
ORACLE_REWARD = Endpoint("oracle/{workspace}/reward", "query", oracle.RewardRequest, oracle.RewardReply,
                         "geodesic progress of transitions (training only)")
ORACLE_BEST_ACTION = Endpoint("oracle/{workspace}/best_action", "query", oracle.BestActionRequest, oracle.BestActionReply,
                              "the safe action geodesically closest to the goal")

EMBED_FPV = Endpoint("embed/{workspace}/fpv", "query", embedding.FpvEmbedRequest, embedding.FpvEmbedReply,
                     "first-person images to 600-dim RRE")
EMBED_LMD = Endpoint("embed/{workspace}/lmd", "query", embedding.LmdEmbedRequest, embedding.LmdEmbedReply,
                     "local maps to phi and the LMD RRE over the artefact's C classes (600 to 2,400 with the defaults: "
                     "cells x 12 frame bins)")

TEACHER_RANKS = Endpoint("teacher/{workspace}/ranks", "query", teacher.RanksRequest, teacher.RanksReply,
                         "Q values, ranks and reciprocal-rank targets")
TEACHER_ACT = Endpoint("teacher/{workspace}/act", "query", teacher.ActRequest, teacher.ActReply,
                       "the teacher's safe action, drawn from its rank targets (greedy at T = 0)")

KD_SAMPLES = Endpoint("kd/{workspace}/samples", "publish", None, distill.KdSample, "distillation samples as they are made")
KD_DATASET = Endpoint("kd/{workspace}/dataset", "query", distill.DatasetRequest, distill.DatasetReply, "the distillation data set, paged")

STUDENT_ACT = Endpoint("student/{name}/{workspace}/act", "query", student.StudentActRequest, student.StudentActReply,
                       f"any student, any language: 1 to {MAX_BATCH} local maps (MAX_BATCH) to actions, drawn at the request's "
                       f"temperature ({student.ACT_TEMPERATURE} when it names none; the most probable at 0); the student "
                       "declares alive/student/{name}")

EVAL_SCORE = Endpoint("eval/{workspace}/score", "query", evaluate.ScoreRequest, evaluate.ScoreReply,
                      "score a planner on the fixed, seeded test episodes of a workspace")

ENDPOINTS: list[Endpoint] = [
    ALIVE, HEALTH,
    SIM_INFO, SIM_RESET, SIM_STEP, SIM_RENDER, SIM_POSE,
    SIM_AT_INFO, SIM_AT_RESET, SIM_AT_STEP,
    ORACLE_DISTANCE, ORACLE_REWARD, ORACLE_BEST_ACTION,
    EMBED_FPV, EMBED_LMD,
    TEACHER_RANKS, TEACHER_ACT,
    KD_SAMPLES, KD_DATASET,
    STUDENT_ACT,
    EVAL_SCORE,
]  # fmt: skip


def alive_pattern(prefix_: str | None = None, service: str | None = None) -> str:
    """Liveliness key expression matching every instance (of one service, if given)."""
    if service:
        return f"{prefix(prefix_)}/alive/{check_param('service', service)}/*"
    return f"{prefix(prefix_)}/alive/*/*"
