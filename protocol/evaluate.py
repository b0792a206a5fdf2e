"""Evaluation messages: score a planner on a workspace (the paper's Table I row).

The test episodes are the simulator's seeded starts (episode k of seed s is the same start for
every planner), ``step_limit`` steps each, success within 0.25 m of the goal (docs/design.md §8).

A planner on the mesh (``oracle``, ``teacher``, ``student:NAME``) is held to its act endpoint's
contract on every call: the evaluator waits at most ``planner_timeout_s`` (at most
``PLANNER_CALL_TIMEOUT_S``, 60 s) for each answer, takes the first reply to each query (later
ones are ignored and counted in ``ScoreReply.ignored_replies``) and needs exactly one action in
0..12 per episode it asked about. A planner that breaks any of these ends the score with
``bad_planner``, in one sentence naming the planner, its key, the step and what was wrong; one
that nothing serves, or that answers an ErrorReply, is ``not_ready``.
"""

from __future__ import annotations

from pydantic import Field

from protocol.common import FloatPair, Message, NDArray, RobotName
from protocol.limits import (
    MAX_EPISODES,
    MAX_EVAL_EPISODE_STEPS,
    MAX_EVAL_STEP_LIMIT,
    MAX_FPV_SIZE,
    MAX_SEED,
    MAX_TRAJECTORIES,
    MIN_FPV_SIZE,
    MIN_PLANNER_CALL_TIMEOUT_S,
    PLANNER_CALL_TIMEOUT_S,
)


class ScoreRequest(Message):
    planner: str = Field(description="random | oracle | teacher | student:<name> (any student that answers "
                                     "student/<name>/{ws}/act, a foreign one included) | ppo:<name> (a PPO "
                                     "baseline, models/{ws}/ppo-<name>.zip of the evaluator's data folder, run in its "
                                     "process)")
    episodes: int = Field(100, ge=1, le=MAX_EPISODES, description="test episodes (one reset of the simulator starts them "
                          f"all); also episodes x step_limit is at most {MAX_EVAL_EPISODE_STEPS}")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="seed of the starts (and of the random planner)")
    step_limit: int = Field(50, ge=1, le=MAX_EVAL_STEP_LIMIT, description="steps per episode (the paper's 50)")
    fpv_size: int = Field(64, ge=MIN_FPV_SIZE, le=MAX_FPV_SIZE, description="side of the first-person images given to the teacher, pixels "
                                                          "(the size it was trained on: 64, or 224 in the paper profile)")
    trajectories: int = Field(0, ge=0, le=MAX_TRAJECTORIES, description="answer the poses of the first this many episodes")
    record: int = Field(0, ge=0, le=MAX_TRAJECTORIES, description="record the first this many episodes to an MCAP file in "
                        "Foxglove's schemas, one message per simulator step (docs/foxglove/README.md); 0: none, at no cost")
    robot: RobotName = Field("paper", description="the robot that runs the episodes (ResetRequest.robot): its body, motion and "
                             "sensors; the planner is not retrained for it, the oracle plans for its body")
    planner_timeout_s: float | None = Field(
        None, ge=MIN_PLANNER_CALL_TIMEOUT_S, le=PLANNER_CALL_TIMEOUT_S,
        description="seconds the evaluator waits for each answer of a planner on the mesh (one act call) before the score "
                    f"ends with bad_planner; omitted: {PLANNER_CALL_TIMEOUT_S:g} s (PLANNER_CALL_TIMEOUT_S), or less where "
                    "the evaluator is configured so")


class ScoreReply(Message):
    workspace: str
    planner: str
    episodes: int
    success_rate: float = Field(description="0..1")
    success_ci95: FloatPair = Field(description="Wilson 95% interval")
    spl: float = Field(description="success weighted by path length, Anderson et al. 2018")
    mean_final_distance_m: float
    collisions_per_episode: float
    seed: int = Field(ge=0, le=MAX_SEED)
    picture: str | None = Field(None, description="path, on the evaluator's host, of a PNG of the first episodes' "
                                                  "trajectories on the workspace map (start red, path blue, goal green)")
    recording: str | None = Field(None, description="path, on the evaluator's host, of the MCAP recording of the first "
                                                    "ScoreRequest.record episodes (beside the picture); null when none was "
                                                    "asked for or it could not be written")
    trajectories: list[NDArray] | None = Field(None, max_length=MAX_TRAJECTORIES, description="float64 (T, 3) per episode, the first "
                                               "ScoreRequest.trajectories episodes: x m, y m, psi deg, world frame, "
                                               "from the start to the last pose")
    robot: RobotName = Field("paper", description="the robot the episodes ran with")
    starts_redrawn: int = Field(0, ge=0, description="test starts drawn again because the robot's body did not fit there")
    ignored_replies: int = Field(0, ge=0, description="replies of the planner beyond the first to one of its queries, seen "
                                                      "while the score ran: ignored (the first reply counts) and logged")
