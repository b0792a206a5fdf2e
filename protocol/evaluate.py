"""Evaluation messages: score a planner on a workspace (the paper's Table I row)."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Message


class ScoreRequest(Message):
    planner: str = Field(description="random | oracle | teacher | student:<name>")
    episodes: int = Field(100, ge=1, le=10_000)
    seed: int = Field(0, ge=0)
    step_limit: int = Field(50, ge=1, le=1000)


class ScoreReply(Message):
    workspace: str
    planner: str
    episodes: int
    success_rate: float = Field(description="0..1")
    success_ci95: tuple[float, float] = Field(description="Wilson 95% interval")
    spl: float = Field(description="success weighted by path length, Anderson et al. 2018")
    mean_final_distance_m: float
    collisions_per_episode: float
    seed: int
