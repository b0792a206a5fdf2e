"""Simulator messages: workspace facts, episodes, batched rendering, live poses.

Frames: poses are world frame (metres; psi in degrees counter-clockwise from +x). The safe mask
and actions are in the robot's own frame (action k >= 1 turns by (k-1)*30 degrees, then moves
0.5 m). First-person images: uint8 RGB, row 0 at the top. Local maps: uint8 RGB, egocentric,
robot at the centre pixel, heading up (row 0 is ahead), 0.1 m per pixel at 51 x 51, black =
unknown.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from protocol.actions import NUM_ACTIONS
from protocol.common import FloatPair, FloatQuad, Image, Message, NDArray, Pose, RobotName, Value
from protocol.limits import (
    MAX_BATCH,
    MAX_COORDINATE_M,
    MAX_EPISODES,
    MAX_IMAGE_BATCH_BYTES,
    MAX_SEED,
    MAX_STEP_LIMIT,
)

ActionIndex = Annotated[int, Field(ge=0, le=NUM_ACTIONS - 1)]
EpisodeId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]


class InfoRequest(Message):
    """Ask a simulator for the facts of one workspace."""

    include_grid: bool = Field(True, description="send the occupancy grid (uint8 H x W) too")


class RobotInfo(Value):
    """One robot profile the simulator ships (services/sim/robots/*.yaml, docs/design.md §13)."""

    name: RobotName
    radius_m: float = Field(description="the body's disk, metres: its bumper")
    motion: Literal["turn_then_move", "holonomic", "diff_drive"] = Field(
        description="how it reaches a subgoal: turn on the spot then 0.5 m straight (the paper's); straight without turning, "
                    "tick_m per tick; or a differential drive at rate_hz under max_v_mps and max_omega_radps")
    tick_m: float
    rate_hz: float
    max_v_mps: float
    max_omega_radps: float
    camera_height_m: float = Field(description="first-person camera above the floor, metres")
    camera_hfov_deg: float = Field(description="its horizontal field of view, degrees")
    local_map_fov_deg: float = Field(description="the local-map sensor's field of view, centred on the heading, degrees")
    local_map_range_m: float = Field(description="its range, metres: farther pixels are unknown")
    local_map_resolution_m: float | None = Field(description="metres per pixel of its maps; null: 2.5 m over the asked size")
    local_map_size: int | None = Field(description="pixels per side of its maps; null: ObserveSpec.local_map_size")
    slam_noise: bool = Field(description="its local maps carry the SLAM noise model at every step")
    rolling_map: bool = Field(False, description="its local map keeps what its sensor saw during the episode (a rolling map, "
                              "as a ROS local costmap keeps its marks), drawn around its pose; a render shows the current view alone")


class InfoReply(Message):
    workspace: str
    kind: Literal["builtin", "map"]
    source: str = Field(description="generator and seed, or map file and crop")
    resolution_m: float = Field(description="metres per grid cell")
    origin: FloatPair = Field(description="world (x, y) metres of the outer corner of cell (0, 0)")
    grid: NDArray | None = Field(None, description="uint8 (H, W): 0 free, 1 occupied, 2 unknown; row 0 = lowest y")
    goal: FloatPair = Field(description="goal point, world frame, metres")
    goal_radius_m: float = Field(description="success when the robot's centre is this close to the goal")
    start_distance_m: FloatPair = Field(description="geodesic range of episode starts, metres")
    free_bbox: FloatQuad = Field(description="bounding box of free space (x_min, y_min, x_max, y_max), metres")
    robot_radius_m: float
    step_m: float = Field(description="length of every move, metres")
    eval_step_limit: int = Field(description="steps per evaluation episode (50)")
    train_step_limit: int = Field(description="steps per teacher training episode (4)")
    local_map_radius_m: float
    robots: list[RobotInfo] = Field(default_factory=list, description="the robot profiles a reset may name (ResetRequest.robot)")


class ObserveSpec(Value):
    """What to render with each observation."""

    fpv: bool = Field(True, description="first-person image")
    fpv_size: int = Field(64, ge=16, le=224, description="first-person image side, pixels")
    local_map: bool = Field(True, description="egocentric local map")
    local_map_size: int = Field(51, ge=11, le=255, description="local map side, pixels (51 = 0.1 m per pixel over the 2.5 m "
                                "disk); a robot whose sensor has its own size and resolution (lidar_270: 101 at 0.05 m) "
                                "renders that instead")
    noise: bool = Field(False, description="lighting and pixel noise on images, SLAM error on local maps")
    image_format: Literal["raw", "png"] = Field("raw", description="raw arrays (fast) or PNG")


class ResetRequest(Message):
    """Start ``count`` episodes, k = first .. first + count - 1. Episode k of seed s has id '{s}-{k}'
    ('{tag}-{s}-{k}' with a tag) and its own generator, seeded by (s, k) alone, so that simulator
    replicas can each start a part of one seeded set (services/mesh/replicas.py)."""

    count: int = Field(1, ge=1, le=MAX_EPISODES, description="episodes to start; also count x side^2 x 3 bytes of each "
                       f"kind of image observed is at most {MAX_IMAGE_BATCH_BYTES} (protocol/limits.py)")
    seed: int = Field(0, ge=0, le=MAX_SEED)
    step_limit: int = Field(50, ge=1, le=MAX_STEP_LIMIT, description="steps before the episode ends unsuccessful")
    starts: list[Pose] | None = Field(None, max_length=MAX_EPISODES,
                                      description="explicit start poses (world frame); else drawn from the start-distance range")
    start_distance: list[Annotated[float, Field(ge=0.0, le=MAX_COORDINATE_M)]] | None = Field(
        None, min_length=2, max_length=2,
        description="[low, high] geodesic metres from the goal for the drawn starts, in place of the workspace's "
                    "start_distance_m (a trainer's starts near the goal); a range with no reachable start is bad_request")
    observe: ObserveSpec = Field(default_factory=ObserveSpec)
    tag: str | None = Field(None, min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_.]+$",
                            description="namespaces the episode ids, so that clients using the same seed do not replace "
                                        "each other's episodes")
    first: int = Field(0, ge=0, le=2**31 - 1, description="index k of the first episode started (its id and its generator)")
    robot: RobotName = Field("paper", description="the robot of these episodes: its body collides and moves them, its sensors "
                             "render their observations (a step's episodes must share one robot). A drawn start where its body "
                             "does not fit, or from which its body cannot reach the goal, is drawn again from the episode's "
                             "own generator (Observations.starts_redrawn); paper: none ever is")

    @model_validator(mode="after")
    def _starts_match(self) -> "ResetRequest":
        if self.starts is not None and len(self.starts) != self.count:
            raise ValueError(f"starts has {len(self.starts)} poses but count is {self.count}")
        if self.start_distance is not None:
            if self.starts is not None:
                raise ValueError("give starts or start_distance, not both")
            if self.start_distance[0] > self.start_distance[1]:
                raise ValueError(f"start_distance {self.start_distance} must be [low, high] with low <= high")
        return self


class EpisodeState(Value):
    episode: EpisodeId
    step: int = Field(description="steps taken so far")
    pose: Pose
    safe: list[bool] = Field(min_length=NUM_ACTIONS, max_length=NUM_ACTIONS, description="safe mask over the 13 actions, robot frame")
    collided: bool = Field(description="the last move stopped at contact")
    done: bool
    success: bool = Field(description="within goal_radius_m of the goal")
    path_length_m: float = Field(description="distance travelled so far, metres")
    collisions: int = Field(description="collisions so far")


class Observations(Message):
    """Episode states and, batched in the same order, their images."""

    workspace: str
    states: list[EpisodeState]
    fpv: Image | None = Field(None, description="raw: uint8 (N, S, S, 3); png: only when N == 1")
    local_map: Image | None = Field(None, description="raw: uint8 (N, S, S, 3); png: only when N == 1")
    starts_redrawn: int = Field(0, ge=0, description="a reset's drawn starts that did not fit the robot's body (or could not "
                                "reach the goal with it) and were drawn again; 0 after a step")


class StepRequest(Message):
    """Apply one action to each of several running episodes."""

    episodes: list[EpisodeId] = Field(min_length=1, max_length=MAX_EPISODES, description="episodes to move; also their "
                                      f"number x side^2 x 3 bytes of each kind of image observed is at most {MAX_IMAGE_BATCH_BYTES}")
    actions: list[ActionIndex] = Field(min_length=1, max_length=MAX_EPISODES, description="robot frame, 0..12")
    observe: ObserveSpec = Field(default_factory=ObserveSpec)

    @model_validator(mode="after")
    def _lengths_match(self) -> "StepRequest":
        if len(self.episodes) != len(self.actions):
            raise ValueError(f"{len(self.episodes)} episodes but {len(self.actions)} actions")
        return self


class RenderRequest(Message):
    """Render many poses at once (for data sets). No episode is touched."""

    poses: NDArray = Field(description=f"float64 (N, 3): x m, y m, psi deg, world frame; N <= {MAX_BATCH}, and N x side^2 x 3 "
                                       f"bytes of each kind of image asked for is at most {MAX_IMAGE_BATCH_BYTES}")
    observe: ObserveSpec = Field(default_factory=ObserveSpec)
    seed: int = Field(0, ge=0, le=MAX_SEED, description="seeds the noise when observe.noise (and the robot's SLAM noise)")
    robot: RobotName = Field("paper", description="whose sensors render and whose body the safe mask is of")

    @model_validator(mode="after")
    def _poses_shape(self) -> "RenderRequest":
        shape = self.poses.shape
        if self.poses.dtype not in ("float64", "float32") or len(shape) != 2 or shape[1] != 3 or not 1 <= shape[0] <= MAX_BATCH:
            raise ValueError(f"poses must be float64 (N, 3) with 1 <= N <= {MAX_BATCH}, got {self.poses.dtype} {shape}")
        return self


class RenderReply(Message):
    fpv: Image | None = None
    local_map: Image | None = None
    safe: NDArray = Field(description="bool (N, 13): safe mask at each pose, robot frame, of the request's robot")


class PoseUpdate(Message):
    """Published on every step of every episode, for monitoring."""

    workspace: str
    episode: str
    step: int
    pose: Pose
    done: bool
    success: bool
