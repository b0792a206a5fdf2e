"""Topics and pure conversions from this project's data to Foxglove messages (no Zenoh, no files).

Everything here returns a message of ``foxglove.messages`` (Foxglove's well-known schemas, encoded
by foxglove-sdk) or a plain dict for a JSON channel whose JSON Schema is stated here
(``CHOICE_SCHEMA``, ``EPISODE_SCHEMA``). The recorder (``recorder.py``) and the live view
(``live.py``) both use it, so that a recording and the live mesh look the same in Foxglove.

Frames (docs/design.md §1): ``world`` is the workspace's world frame (metres, x right, y up, z up);
``base_link`` is the robot's (x ahead, y left), placed by a ``FrameTransform`` world -> base_link
whose rotation is the heading psi (degrees counter-clockwise from +x) about z. The occupancy grid
sits in ``world`` with its cell (0, 0) corner at the workspace's origin, row 0 at the lowest y.

Time (``STEP_PERIOD_S``): a recording's log times are not wall-clock times. Simulator step t of
the episode with index i is logged at ``episode_start_ns(i, step_limit) + t x STEP_PERIOD_S``,
where an episode starts at ``i x (step_limit + 2) x STEP_PERIOD_S`` after the epoch (1970), so
that episodes never overlap and a gap of at least two periods separates them. The per-episode
JSON message is logged at the episode's last step time + one period (its end).

Per step t = 0 .. T-1 of an episode that took T steps, one message on each per-step topic: the
pose where step t was chosen (``TF_TOPIC``, ``POSE_TOPIC``), the images the robot saw there
(``FPV_TOPIC``, ``LOCAL_MAP_TOPIC``), the planner's choice (``CHOICE_TOPIC`` as a 3D arrow,
``DECISION_TOPIC`` as JSON) and the path so far including where step t took it (``PATH_TOPIC``,
t + 2 poses), so that every per-step topic holds exactly T messages per episode.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CompressedImage,
    CylinderPrimitive,
    FrameTransform,
    Grid,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from protocol.actions import NUM_ACTIONS, subgoals_m

STEP_PERIOD_S = 1.0
"""seconds of log time per simulator step (a fixed period: the simulator has no clock)"""
STEP_PERIOD_NS = int(STEP_PERIOD_S * 1e9)

WORLD_FRAME = "world"
"""the workspace's world frame (docs/design.md §1)"""
BASE_FRAME = "base_link"
"""the robot's frame: x ahead, y left"""

GRID_TOPIC = "/map"
"""foxglove.Grid, once per recording: the occupancy grid (0 free, 1 occupied, 2 unknown) and its colours"""
GOAL_TOPIC = "/goal"
"""foxglove.SceneUpdate, once: the goal point and the success disk (its radius: goal_radius_m)"""
TF_TOPIC = "/tf"
"""foxglove.FrameTransform world -> base_link, per step"""
POSE_TOPIC = "/robot/pose"
"""foxglove.PoseInFrame in world, per step"""
PATH_TOPIC = "/robot/path"
"""foxglove.PosesInFrame in world, per step: the episode's poses so far, start first"""
FPV_TOPIC = "/robot/fpv"
"""foxglove.RawImage rgb8 (or CompressedImage png), per step: the first-person image, row 0 at the top"""
LOCAL_MAP_TOPIC = "/robot/local_map"
"""foxglove.RawImage rgb8 (or CompressedImage png), per step: the egocentric local map, heading up"""
CHOICE_TOPIC = "/planner/choice"
"""foxglove.SceneUpdate, per step: an arrow from the robot to the chosen subgoal, and the body's disk"""
DECISION_TOPIC = "/planner/decision"
"""JSON (``CHOICE_SCHEMA``), per step: the action, its subgoal, the safe mask and the planner's probabilities"""
EPISODE_TOPIC = "/episode"
"""JSON (``EPISODE_SCHEMA``), once per episode at its end: id, seed, robot, body radius, success, SPL, steps"""

STEP_TOPICS = (TF_TOPIC, POSE_TOPIC, PATH_TOPIC, FPV_TOPIC, LOCAL_MAP_TOPIC, CHOICE_TOPIC, DECISION_TOPIC)
"""the topics with exactly one message per simulator step"""

CHOICE_SCHEMA: dict[str, Any] = {
    "title": "lmdpgn.Choice",
    "description": "A planner's choice at one simulator step (robot frame: forward x, left y, metres).",
    "type": "object",
    "properties": {
        "episode": {"type": "string", "description": "episode id"},
        "step": {"type": "integer", "minimum": 0, "description": "the step this choice was made at (0 = at the start)"},
        "action": {"type": "integer", "minimum": 0, "maximum": NUM_ACTIONS - 1,
                   "description": "0 theta_o (a random safe heading), k = 1..12 turn (k-1) x 30 degrees then 0.5 m"},
        "subgoal_forward_m": {"type": ["number", "null"], "description": "the subgoal ahead of the robot, metres; null for theta_o"},
        "subgoal_left_m": {"type": ["number", "null"], "description": "the subgoal left of the robot, metres; null for theta_o"},
        "safe": {"type": "array", "items": {"type": "boolean"}, "minItems": NUM_ACTIONS, "maxItems": NUM_ACTIONS,
                 "description": "the safe mask over the 13 actions, robot frame"},
        "probs": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": NUM_ACTIONS, "maxItems": NUM_ACTIONS,
                  "description": "the planner's probabilities of the 13 actions, robot frame (a student: its reply's "
                                 "probs, renormalised over the safe actions); null where the planner gives none (random, "
                                 "oracle, teacher: its act reply carries no Q values)"},
    },
    "required": ["episode", "step", "action", "subgoal_forward_m", "subgoal_left_m", "safe", "probs"],
}
"""JSON Schema of ``DECISION_TOPIC``"""

EPISODE_SCHEMA: dict[str, Any] = {
    "title": "lmdpgn.Episode",
    "description": "One scored test episode (docs/design.md §8).",
    "type": "object",
    "properties": {
        "id": {"type": "string", "description": "episode id"},
        "index": {"type": "integer", "minimum": 0, "description": "k: the episode's index in its seeded set"},
        "seed": {"type": "integer", "minimum": 0, "description": "seed of the starts"},
        "workspace": {"type": "string"},
        "planner": {"type": "string"},
        "robot": {"type": "string", "description": "the robot profile that ran it (docs/design.md §13)"},
        "radius_m": {"type": "number", "description": "the robot's body radius, metres"},
        "success": {"type": "boolean", "description": "ended within the goal radius"},
        "spl": {"type": "number", "description": "S x l / max(p, l) of this episode (Anderson et al. 2018)"},
        "steps": {"type": "integer", "minimum": 0, "description": "simulator steps taken"},
        "path_length_m": {"type": "number"},
        "shortest_path_m": {"type": ["number", "null"], "description": "geodesic at the start; null where unreachable"},
        "final_distance_m": {"type": ["number", "null"], "description": "geodesic at the end; null where unreachable"},
        "collisions": {"type": "integer", "minimum": 0},
    },
    "required": ["id", "index", "seed", "workspace", "planner", "robot", "radius_m", "success", "spl", "steps"],
}
"""JSON Schema of ``EPISODE_TOPIC``"""

FREE_RGBA = (255, 255, 255, 255)
OCCUPIED_RGBA = (40, 40, 40, 255)
UNKNOWN_RGBA = (150, 150, 150, 255)
GOAL_COLOR = Color(r=0.1, g=0.8, b=0.2, a=0.5)
ARROW_COLOR = Color(r=0.1, g=0.3, b=1.0, a=1.0)
THETA_O_COLOR = Color(r=1.0, g=0.5, b=0.0, a=1.0)
BODY_COLOR = Color(r=0.9, g=0.1, b=0.1, a=0.4)


# -- time ------------------------------------------------------------------------------------

def episode_start_ns(index: int, step_limit: int) -> int:
    """Log time of episode ``index``'s step 0, nanoseconds: index x (step_limit + 2) x STEP_PERIOD_S."""
    return int(index) * (int(step_limit) + 2) * STEP_PERIOD_NS


def log_time_ns(index: int, step: int, step_limit: int) -> int:
    """Log time of step ``step`` of episode ``index``, nanoseconds."""
    return episode_start_ns(index, step_limit) + int(step) * STEP_PERIOD_NS


def timestamp(ns: int) -> Timestamp:
    """A foxglove Timestamp of ``ns`` nanoseconds after the epoch."""
    return Timestamp(int(ns) // 1_000_000_000, int(ns) % 1_000_000_000)


def _stamp(ns: int | None) -> Timestamp | None:
    return None if ns is None else timestamp(ns)


# -- geometry --------------------------------------------------------------------------------

def _xyp(pose) -> tuple[float, float, float]:
    """(x m, y m, psi deg) of a protocol Pose, a mapping or a 3-sequence."""
    if hasattr(pose, "psi"):
        return float(pose.x), float(pose.y), float(pose.psi)
    if isinstance(pose, dict):
        return float(pose["x"]), float(pose["y"]), float(pose["psi"])
    x, y, psi = pose
    return float(x), float(y), float(psi)


def yaw_quaternion(psi_deg: float) -> Quaternion:
    """The rotation by ``psi_deg`` degrees counter-clockwise about z."""
    half = math.radians(psi_deg) / 2.0
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _pose(x: float, y: float, psi_deg: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=yaw_quaternion(psi_deg))


def pose_messages(pose, ns: int | None = None, world: str = WORLD_FRAME, base: str = BASE_FRAME) -> tuple[FrameTransform, PoseInFrame]:
    """The robot's pose (world frame, metres, psi degrees) as the transform ``world`` -> ``base``
    and as a PoseInFrame in ``world``."""
    x, y, psi = _xyp(pose)
    stamp = _stamp(ns)
    tf = FrameTransform(timestamp=stamp, parent_frame_id=world, child_frame_id=base,
                        translation=Vector3(x=x, y=y, z=0.0), rotation=yaw_quaternion(psi))
    return tf, PoseInFrame(timestamp=stamp, frame_id=world, pose=_pose(x, y, psi))


def path_message(poses: Iterable, ns: int | None = None, world: str = WORLD_FRAME) -> PosesInFrame:
    """The poses so far (world frame), start first."""
    return PosesInFrame(timestamp=_stamp(ns), frame_id=world, poses=[_pose(*_xyp(p)) for p in poses])


# -- the workspace ----------------------------------------------------------------------------

def grid_message(info, ns: int | None = 0, world: str = WORLD_FRAME) -> Grid:
    """The workspace's occupancy grid (an ``InfoReply`` with its grid, or anything with ``grid``
    (uint8 (H, W) or an NDArray), ``origin`` (x, y) m and ``resolution_m``) as a foxglove Grid in
    ``world``: cell (0, 0)'s outer corner at the origin, row 0 at the lowest y. Each cell packs
    ``occupancy`` (0 free, 1 occupied, 2 unknown) and ``red``, ``green``, ``blue``, ``alpha``, so
    that the 3D panel draws it in its colours ("RGBA (separate fields)")."""
    grid = info.grid
    if grid is None:
        raise ValueError("the workspace info carries no grid (InfoRequest.include_grid)")
    cells = np.asarray(grid.to_numpy() if hasattr(grid, "to_numpy") else grid, dtype=np.uint8)
    if cells.ndim != 2:
        raise ValueError(f"the grid must be (H, W), got shape {cells.shape}")
    h, w = cells.shape
    palette = np.array([FREE_RGBA, OCCUPIED_RGBA, UNKNOWN_RGBA], dtype=np.uint8)
    packed = np.empty((h, w, 5), dtype=np.uint8)
    packed[..., 0] = cells
    packed[..., 1:] = palette[np.clip(cells, 0, 2)]
    u8 = PackedElementFieldNumericType.Uint8
    fields = [PackedElementField(name=n, offset=i, type=u8) for i, n in enumerate(("occupancy", "red", "green", "blue", "alpha"))]
    ox, oy = (float(v) for v in info.origin)
    res = float(info.resolution_m)
    return Grid(timestamp=_stamp(ns), frame_id=world, pose=_pose(ox, oy, 0.0), column_count=w,
                cell_size=Vector2(x=res, y=res), row_stride=5 * w, cell_stride=5, fields=fields, data=packed.tobytes())


def grid_cells(data: bytes, column_count: int) -> np.ndarray:
    """The occupancy (0 free, 1 occupied, 2 unknown) of a decoded Grid written by ``grid_message``,
    from its ``data`` bytes and ``column_count`` (for readers): uint8 (H, W), row 0 at the lowest y."""
    cells = np.frombuffer(bytes(data), dtype=np.uint8).reshape(-1, 5)[:, 0]
    return cells.reshape(-1, int(column_count))


def goal_message(info, ns: int | None = 0, world: str = WORLD_FRAME) -> SceneUpdate:
    """The goal (``info.goal``, world frame, metres) and its success disk of radius
    ``info.goal_radius_m``, as a SceneUpdate entity ``goal`` in ``world``."""
    gx, gy = (float(v) for v in info.goal)
    r = float(info.goal_radius_m)
    disk = CylinderPrimitive(pose=_pose(gx, gy, 0.0, z=0.01), size=Vector3(x=2 * r, y=2 * r, z=0.02),
                             bottom_scale=1.0, top_scale=1.0, color=GOAL_COLOR)
    label = TextPrimitive(pose=_pose(gx, gy, 0.0, z=0.3), billboard=True, font_size=14.0, scale_invariant=True,
                          color=Color(r=0.0, g=0.5, b=0.0, a=1.0), text=f"goal (r = {r:g} m)")
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(ns), frame_id=world, id="goal", cylinders=[disk], texts=[label])])


# -- observations ----------------------------------------------------------------------------

def image_message(image, ns: int | None = None, frame_id: str = BASE_FRAME, compress: bool = False) -> RawImage | CompressedImage:
    """An RGB image (uint8 (H, W, 3), row 0 at the top; or a protocol ``Image``, raw of one image
    or png) as a RawImage ``rgb8``, or, with ``compress`` (or a png ``Image``), a CompressedImage
    ``png`` (the same pixels: PNG is lossless)."""
    png = getattr(image, "png", None) if getattr(image, "format", None) == "png" else None
    if png is not None:
        return CompressedImage(timestamp=_stamp(ns), frame_id=frame_id, data=bytes(png), format="png")
    array = image.array.to_numpy() if hasattr(image, "array") else image
    a = np.ascontiguousarray(array, dtype=np.uint8)
    if a.ndim == 4 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"an image must be uint8 (H, W, 3), got shape {a.shape}")
    if compress:
        import cv2

        ok, buf = cv2.imencode(".png", a[..., ::-1])
        if not ok:
            raise ValueError("OpenCV could not encode the image as PNG")
        return CompressedImage(timestamp=_stamp(ns), frame_id=frame_id, data=buf.tobytes(), format="png")
    h, w, _ = a.shape
    return RawImage(timestamp=_stamp(ns), frame_id=frame_id, width=w, height=h, encoding="rgb8", step=3 * w, data=a.tobytes())


def raw_image_array(data: bytes, width: int, height: int) -> np.ndarray:
    """uint8 (H, W, 3) of a RawImage rgb8's ``data`` (for readers)."""
    return np.frombuffer(bytes(data), dtype=np.uint8).reshape(int(height), int(width), 3)


# -- the planner's choice ---------------------------------------------------------------------

def subgoal_of(action: int, subgoal: Sequence[float] | None = None) -> tuple[float, float] | None:
    """(forward, left) metres, robot frame, of a choice: ``subgoal`` when given and finite, else the
    action's (protocol/actions.py ``subgoals_m``); None for theta_o, whose bearing the robot draws."""
    if subgoal is not None and all(math.isfinite(float(v)) for v in subgoal):
        return float(subgoal[0]), float(subgoal[1])
    if int(action) == 0:
        return None
    f, left = subgoals_m([int(action)])[0]
    return float(f), float(left)


def choice_message(pose, action: int, subgoal: Sequence[float] | None = None, ns: int | None = None,
                   next_pose=None, radius_m: float | None = None, world: str = WORLD_FRAME) -> SceneUpdate:
    """The planner's choice at ``pose`` (world frame) as a SceneUpdate in ``world``: entity
    ``choice``, an arrow from the robot's centre to the subgoal (``subgoal_of``; blue), or for
    theta_o, to ``next_pose`` where the step took it (orange; no arrow without one); and, with
    ``radius_m``, entity ``body``, the robot's disk."""
    x, y, psi = _xyp(pose)
    stamp = _stamp(ns)
    entities = []
    goal = subgoal_of(action, subgoal)
    arrows = []
    if goal is not None:
        f, left = goal
        bearing, length, color = psi + math.degrees(math.atan2(left, f)), math.hypot(f, left), ARROW_COLOR
    elif next_pose is not None:
        nx, ny, _ = _xyp(next_pose)
        bearing, length, color = math.degrees(math.atan2(ny - y, nx - x)), math.hypot(nx - x, ny - y), THETA_O_COLOR
    else:
        length = 0.0
    if length > 0.0:
        head = min(0.12, 0.4 * length)
        arrows.append(ArrowPrimitive(pose=_pose(x, y, bearing, z=0.05), shaft_length=length - head, shaft_diameter=0.03,
                                     head_length=head, head_diameter=0.08, color=color))
    entities.append(SceneEntity(timestamp=stamp, frame_id=world, id="choice", arrows=arrows))
    if radius_m is not None:
        r = float(radius_m)
        disk = CylinderPrimitive(pose=_pose(x, y, psi, z=0.02), size=Vector3(x=2 * r, y=2 * r, z=0.04), bottom_scale=1.0,
                                 top_scale=1.0, color=BODY_COLOR)
        entities.append(SceneEntity(timestamp=stamp, frame_id=world, id="body", cylinders=[disk]))
    return SceneUpdate(entities=entities)


def _finite_or_none(v) -> float | None:
    return float(v) if v is not None and math.isfinite(float(v)) else None


def choice_record(episode: str, step: int, action: int, safe: Sequence[bool], probs: Sequence[float] | None = None,
                  subgoal: Sequence[float] | None = None) -> dict:
    """A ``DECISION_TOPIC`` message (``CHOICE_SCHEMA``): JSON has no NaN, so an unknown subgoal is null."""
    goal = subgoal_of(action, subgoal)
    if len(safe) != NUM_ACTIONS:
        raise ValueError(f"the safe mask has {len(safe)} entries, not {NUM_ACTIONS}")
    if probs is not None and len(probs) != NUM_ACTIONS:
        raise ValueError(f"probs has {len(probs)} entries, not {NUM_ACTIONS}")
    return {"episode": str(episode), "step": int(step), "action": int(action),
            "subgoal_forward_m": None if goal is None else goal[0], "subgoal_left_m": None if goal is None else goal[1],
            "safe": [bool(s) for s in safe], "probs": None if probs is None else [float(p) for p in probs]}


def episode_record(record: dict, index: int, seed: int, workspace: str, planner: str, robot: str, radius_m: float,
                   spl: float) -> dict:
    """An ``EPISODE_TOPIC`` message (``EPISODE_SCHEMA``) from one of ``run_episodes``' records."""
    return {"id": str(record["id"]), "index": int(index), "seed": int(seed), "workspace": workspace, "planner": planner,
            "robot": robot, "radius_m": float(radius_m), "success": bool(record["success"]), "spl": float(spl),
            "steps": int(record["steps"]), "path_length_m": float(record["path_length_m"]),
            "shortest_path_m": _finite_or_none(record.get("shortest_path_m")),
            "final_distance_m": _finite_or_none(record.get("final_distance_m")), "collisions": int(record["collisions"])}


# -- the live view ----------------------------------------------------------------------------

def _topic_part(text: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in str(text))


def pose_topic(workspace: str, episode: str) -> str:
    """The live view's topic of one running episode's pose (``/live/{workspace}/{episode}/pose``)."""
    return f"/live/{_topic_part(workspace)}/{_topic_part(episode)}/pose"


def path_topic(workspace: str, episode: str) -> str:
    """The live view's topic of one running episode's path so far."""
    return f"/live/{_topic_part(workspace)}/{_topic_part(episode)}/path"


def live_grid_topic(workspace: str) -> str:
    """The live view's topic of one workspace's occupancy grid (``grid_message``)."""
    return f"/live/{_topic_part(workspace)}/map"


def live_goal_topic(workspace: str) -> str:
    """The live view's topic of one workspace's goal (``goal_message``)."""
    return f"/live/{_topic_part(workspace)}/goal"


def world_frame(workspace: str | None = None) -> str:
    """The world frame: ``world`` in a recording (one workspace per file); ``world/{ws}`` in the
    live view, where several workspaces share one scene."""
    return WORLD_FRAME if workspace is None else f"{WORLD_FRAME}/{_topic_part(workspace)}"


def base_frame(episode: str | None = None) -> str:
    """The robot's frame: ``base_link`` in a recording (one robot at a time), ``base_link/{episode}`` live."""
    return BASE_FRAME if episode is None else f"{BASE_FRAME}/{_topic_part(episode)}"
