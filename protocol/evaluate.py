"""Evaluation messages: score a planner on a workspace (the paper's Table I row).

The test episodes are the simulator's seeded starts (episode k of seed s is the same start for
every planner), ``step_limit`` steps each, success within 0.25 m of the goal (DESIGN section 8).
"""

from __future__ import annotations

from pydantic import Field

from protocol.common import FloatPair, Message, NDArray
from protocol.limits import (
    MAX_EPISODES,
    MAX_EVAL_EPISODE_STEPS,
    MAX_EVAL_STEP_LIMIT,
    MAX_TRAJECTORIES,
)


class ScoreRequest(Message):
    planner: str = Field(description="random | oracle | teacher | student:<name> (any student that answers "
                                     "student/<name>/{ws}/act, a foreign one included)")
    episodes: int = Field(100, ge=1, le=MAX_EPISODES, description="test episodes (one reset of the simulator starts them "
                          f"all); also episodes x step_limit is at most {MAX_EVAL_EPISODE_STEPS}")
    seed: int = Field(0, ge=0, description="seed of the starts (and of the random planner)")
    step_limit: int = Field(50, ge=1, le=MAX_EVAL_STEP_LIMIT, description="steps per episode (the paper's 50)")
    fpv_size: int = Field(64, ge=16, le=224, description="side of the first-person images given to the teacher, pixels "
                                                          "(the size it was trained on: 64, or 224 in the paper profile)")
    trajectories: int = Field(0, ge=0, le=MAX_TRAJECTORIES, description="answer the poses of the first this many episodes")


class ScoreReply(Message):
    workspace: str
    planner: str
    episodes: int
    success_rate: float = Field(description="0..1")
    success_ci95: FloatPair = Field(description="Wilson 95% interval")
    spl: float = Field(description="success weighted by path length, Anderson et al. 2018")
    mean_final_distance_m: float
    collisions_per_episode: float
    seed: int
    picture: str | None = Field(None, description="path, on the evaluator's host, of a PNG of the first episodes' "
                                                  "trajectories on the workspace map (start red, path blue, goal green)")
    trajectories: list[NDArray] | None = Field(None, max_length=MAX_TRAJECTORIES, description="float64 (T, 3) per episode, the first "
                                               "ScoreRequest.trajectories episodes: x m, y m, psi deg, world frame, "
                                               "from the start to the last pose")
