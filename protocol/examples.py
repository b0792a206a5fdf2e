"""One example of every message, for the golden test vectors and the docs.

The vectors in ``protocol/vectors/`` are these examples encoded: ``<Model>.msgpack`` (the
bytes a conforming encoder produces) and ``<Model>.json`` (the same message as JSON, ``bytes``
fields in base64).
"""

from __future__ import annotations

import copy

import numpy as np
from pydantic import BaseModel

from protocol import distill, embedding, evaluate, mesh, oracle, sim, student, teacher
from protocol.common import ErrorCode, ErrorReply, Image, NDArray, Pose
from protocol.limits import MAX_TEMPERATURE

SAFE = [True, True, False, True, True, True, True, True, True, True, False, True, True]


def _img(n: int, s: int) -> Image:
    a = (np.arange(n * s * s * 3, dtype=np.int64) % 251).astype(np.uint8).reshape(n, s, s, 3)
    return Image(format="raw", array=NDArray.of(a))


def _rre(classes: int, k: int, top: int) -> np.ndarray:
    """float32 (classes,) a reciprocal-rank embedding: 1/1 .. 1/k on k classes, ``top`` the first,
    L1-normalised (what embed/{ws}/fpv and embed/{ws}/lmd answer per image)."""
    a = np.zeros(classes, dtype=np.float64)
    ranked = (top + 7 * np.arange(k)) % classes
    a[ranked] = 1.0 / np.arange(1, k + 1)
    return (a / a.sum()).astype(np.float32)


def _ranked(q: np.ndarray, safe: list[bool]) -> tuple[np.ndarray, np.ndarray]:
    """(int16 ranks, float32 targets) of Q values over the safe actions: rank 1 the best safe, 0
    unsafe; targets 1/rank L1-normalised (protocol/teacher.py RanksReply)."""
    order = sorted((a for a in range(len(q)) if safe[a]), key=lambda a: -q[a])
    ranks = np.zeros(len(q), dtype=np.int16)
    ranks[order] = np.arange(1, len(order) + 1)
    t = np.where(ranks > 0, 1.0 / np.maximum(ranks, 1), 0.0)
    return ranks, (t / t.sum()).astype(np.float32)


STUDENT_P = [0.05, 0.1, 0.0, 0.3, 0.2, 0.1, 0.05, 0.05, 0.05, 0.04, 0.0, 0.03, 0.03]
"""the student example's probabilities over the safe actions of SAFE (0 where unsafe, sum 1): at
temperature 0.2 the draw 0.5 chooses action 3 (protocol/student.py's draw rule)"""

Q = [-abs(a - 5) - 0.01 * a for a in range(13)]
"""the teacher example's Q values: action 5 the best, and safe"""


def examples() -> dict[str, BaseModel]:
    """Model name -> an example instance. Every message model has one."""
    pose = Pose(x=1.25, y=-0.5, psi=90.0)
    state = sim.EpisodeState(episode="7-0", step=3, pose=pose, safe=SAFE, collided=False, done=False,
                             success=False, path_length_m=1.5, collisions=0)
    observe = sim.ObserveSpec(fpv=True, fpv_size=16, local_map=True, local_map_size=11)
    fpv_states = NDArray.of(_rre(600, 20, 37)[None])
    ranks, targets = _ranked(np.array(Q), SAFE)
    sample = distill.KdSample(workspace="apartment", episode="7-0", step=3, lmd=NDArray.of(_rre(600, 20, 3)), phi_deg=-32.5,
                              shift=11, target=NDArray.of(targets), safe=NDArray.of(np.array(SAFE)), merged=2)
    ex: list[BaseModel] = [
        ErrorReply(code=ErrorCode.bad_request, message="StepRequest.actions.0: Input should be less than or equal to 12",
                   field="actions.0"),
        mesh.HealthRequest(),
        mesh.HealthReply(service="sim", instance="host-42", version="0.1.0", uptime_s=12.5, workspaces=["apartment"],
                         requests=10, errors=1, endpoints=["lmdpgn/sim/apartment/step"], host="host", pid=42),
        sim.InfoRequest(include_grid=True),
        sim.InfoReply(workspace="apartment", kind="builtin", source="generate.apartment seed 1", resolution_m=0.1,
                      origin=(0.0, 0.0), grid=NDArray.of(np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.uint8)),
                      goal=(0.15, 0.15), goal_radius_m=0.25, start_distance_m=(1.0, 8.0), free_bbox=(0.1, 0.1, 0.2, 0.2),
                      robot_radius_m=0.18, step_m=0.5, eval_step_limit=50, train_step_limit=4, local_map_radius_m=2.5),
        sim.ObserveSpec(),
        sim.ResetRequest(count=1, seed=7, step_limit=50, starts=[pose], observe=observe),
        sim.StepRequest(episodes=["7-0"], actions=[4], observe=observe),
        sim.Observations(workspace="apartment", states=[state], fpv=_img(1, 16), local_map=_img(1, 11)),
        sim.RenderRequest(poses=NDArray.of(np.array([[1.25, -0.5, 90.0]])), observe=observe, seed=3),
        sim.RenderReply(fpv=_img(1, 16), local_map=_img(1, 11), safe=NDArray.of(np.array([SAFE]))),
        sim.PoseUpdate(workspace="apartment", episode="7-0", step=3, pose=pose, done=False, success=False),
        oracle.DistanceRequest(poses=[pose]),
        oracle.DistanceReply(distances_m=[3.2, None]),
        oracle.RewardRequest(transitions=[oracle.Transition(before=pose, after=Pose(x=1.25, y=0.0, psi=90.0))]),
        oracle.RewardReply(rewards_m=[0.5], distances_m=[2.7]),
        oracle.BestActionRequest(poses=[pose]),
        oracle.BestActionReply(actions=[1], distances_m=[3.2]),
        embedding.FpvEmbedRequest(images=_img(1, 16), k=20),
        embedding.FpvEmbedReply(rre=fpv_states, top1=[37], k=20),
        embedding.LmdEmbedRequest(maps=_img(1, 11), k=5),
        embedding.LmdEmbedReply(phi_deg=[-32.5], rre=NDArray.of(_rre(600, 5, 3)[None]), top1=[3], k=5),
        teacher.RanksRequest(states=fpv_states, safe=NDArray.of(np.array([SAFE]))),
        teacher.RanksReply(q=NDArray.of(np.array([Q], dtype=np.float32)), ranks=NDArray.of(ranks[None]),
                           targets=NDArray.of(targets[None])),
        teacher.ActRequest(states=fpv_states, safe=NDArray.of(np.array([SAFE]))),
        teacher.ActReply(actions=[5]),
        sample,
        distill.DatasetRequest(offset=0, limit=256, merged=True),
        distill.DatasetReply(samples=[sample], total=1, next_offset=None),
        student.StudentActRequest(local_maps=_img(1, 11), safe=NDArray.of(np.array([SAFE])), temperature=0.2,
                                  draws=NDArray.of(np.array([0.5]))),
        student.StudentActReply(actions=[3], probs=NDArray.of(np.array([STUDENT_P], dtype=np.float32))),
        evaluate.ScoreRequest(planner="oracle", episodes=100, seed=0, step_limit=50, fpv_size=64, trajectories=1),
        evaluate.ScoreReply(workspace="apartment", planner="oracle", episodes=100, success_rate=0.98,
                            success_ci95=(0.93, 0.994), spl=0.91, mean_final_distance_m=0.12, collisions_per_episode=0.0, seed=0,
                            picture="data/eval/apartment/oracle__seed0__n100__steps50.png",
                            trajectories=[NDArray.of(np.array([[2.0, 1.5, 90.0], [2.0, 2.0, 90.0]]))]),
    ]
    return {type(m).__name__: m for m in ex}


# -- refused payloads: strict wire types -------------------------------------------

NOT_AN_INTEGER = {"true": True, "1.0": 1.0, "str_1": "1"}
"""what an integer field refuses though a lax reader would take it as 1"""
NOT_A_BOOLEAN = {"int_1": 1, "int_0": 0}
"""what a boolean field refuses"""


def _set(wire: dict, path: str, value) -> dict:
    parts = path.split(".")
    node = wire
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return wire


def refused() -> list[dict]:
    """Payloads a service must refuse with ``bad_request`` naming ``field``: an example message with
    one field of the wrong wire type. Each is ``{"name", "model", "field", "wire"}``, ``wire`` the
    msgpack-ready dict (protocol/vectors/refused/)."""
    from protocol.codec import to_wire

    ex = examples()
    integer_fields = [
        ("HealthRequest", "schema_version"),
        ("ResetRequest", "count"),
        ("ResetRequest", "observe.fpv_size"),
        ("StepRequest", "actions.0"),
        ("RenderRequest", "seed"),
        ("RenderRequest", "poses.shape.0"),
        ("FpvEmbedRequest", "k"),
        ("DatasetRequest", "limit"),
        ("ScoreRequest", "episodes"),
    ]
    boolean_fields = [("InfoRequest", "include_grid"), ("DatasetRequest", "merged"), ("ResetRequest", "observe.noise")]
    cases = []
    for fields, values in ((integer_fields, NOT_AN_INTEGER), (boolean_fields, NOT_A_BOOLEAN)):
        for model, field in fields:
            for label, value in values.items():
                wire = _set(to_wire(ex[model]), field, value)
                cases.append({"name": f"{model}__{field.replace('.', '_')}__{label}", "model": model, "field": field, "wire": wire})
    # a student's request, the one message every foreign student decodes: each field
    # wrong in the way another language's encoder is likely to get it wrong
    act = to_wire(ex["StudentActRequest"])
    png = {"format": "png", "array": None, "png": b"\x89PNG\r\n\x1a\n"}
    for field, label, value in [
        ("temperature", "str", "0.2"),
        ("temperature", "true", True),
        ("temperature", "over_the_limit", MAX_TEMPERATURE + 1.0),
        ("temperature", "negative", -0.1),
        ("safe.shape.0", "1.0", 1.0),
        ("safe.dtype", "not_a_dtype", "bool8"),
        ("draws.shape", "not_a_list", 1),
        ("local_maps", "both_bodies", {**act["local_maps"], "png": png["png"]}),
        ("local_maps", "no_body", {**act["local_maps"], "array": None}),
        ("local_maps", "png_without_png", {**png, "png": None}),
    ]:
        cases.append({"name": f"StudentActRequest__{field.replace('.', '_')}__{label}", "model": "StudentActRequest",
                      "field": field, "wire": _set(copy.deepcopy(act), field, value)})
    wire = copy.deepcopy(act)
    del wire["schema_version"]  # required on the wire, though a Python sender may leave it to the default
    cases.append({"name": "StudentActRequest__schema_version__missing", "model": "StudentActRequest",
                  "field": "schema_version", "wire": wire})
    return cases
