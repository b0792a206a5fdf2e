"""Student messages: any student, in any language, answers these.

A student named ``{name}`` answers ``student/{name}/{workspace}/act`` and declares the liveliness
token ``alive/student/{name}`` once it does, after its queryable (protocol/keys.py ALIVE):
``lmdpgn status`` and ``lmdpgn distill --behaviour`` find students by that token, and a client
waits for it before its first request. One request carries 1 to ``MAX_BATCH`` local maps, each
with its safe mask.
"""

from __future__ import annotations

from pydantic import Field

from protocol.common import Image, Message, NDArray
from protocol.limits import MAX_BATCH, MAX_TEMPERATURE

ACT_TEMPERATURE = 0.2
"""The acting temperature of a request that names none, for the students of this repository (a
foreign student may choose its own; ``lmdpgn serve student --temperature`` changes ours).

A memoryless policy on an aliased observation (one descriptor for every pose of a place) repeats
itself: the most probable action (T = 0) sent a robot that reached the goal's cell round the same
loop until the step limit (Singh, Jaakkola & Jordan 1994: a stochastic memoryless policy can do
arbitrarily better than any deterministic one). Measured on the demo's data, five seeds: T in
0.1-0.3 all beat T = 0 by far and 0.5 lost again (docs/decisions.md)."""


class StudentActRequest(Message):
    """Local maps and their safe masks, N of each (1 <= N <= MAX_BATCH, see ``safe``), to one action each.

    The draw rule (services/student/mlp.py ``act``): with p the model's probabilities renormalised
    over the safe actions (0 elsewhere) and T the temperature, T = 0 chooses the most probable safe
    action, ties to the lowest index. T > 0 gives each action the weight w_a = p_a^(1/T) (0 where
    p_a = 0) and chooses the first action a, in index order 0..12, whose cumulative weight
    w_0 + ... + w_a exceeds draw * (w_0 + ... + w_12): the cumulative sum runs over p^(1/T), not
    over p. A draw that rounding carries to the total chooses the last action of non-zero weight.
    A map without a safe action answers action 0 and all-zero probabilities.

    Scored by the evaluator (protocol/evaluate.py), a student answers each request once: the
    evaluator waits at most 60 s per call (protocol/limits.py ``PLANNER_CALL_TIMEOUT_S``; less when
    the ``ScoreRequest`` says ``planner_timeout_s``), takes the first reply (later ones are ignored
    and counted), and ends the score with ``bad_planner`` for no answer in time or for other than
    exactly N actions, each an integer in 0..12.
    """

    local_maps: Image = Field(description=f"uint8 RGB (N, S, S, 3) egocentric local maps, heading up; 1 <= N <= {MAX_BATCH}")
    safe: NDArray = Field(description=f"bool (N, 13) safe mask, robot frame, one row per map; 1 <= N <= {MAX_BATCH}")
    temperature: float | None = Field(
        None, ge=0.0, le=MAX_TEMPERATURE,
        description="T: how the action is chosen from the safe probabilities p: drawn with probability proportional to "
                    "p^(1/T), or the most probable (ties to the lowest index) at 0; omitted: the student's own, "
                    f"{ACT_TEMPERATURE} for this repository's students")
    draws: NDArray | None = Field(
        None, description="float64 (N,) uniform numbers in [0, 1), one per map: the action is the first, in index order "
                          "0..12, whose cumulative weight p^(1/T) exceeds draw times the total weight (the sum runs over "
                          "p^(1/T), not p), so that equal draws give equal actions; unused at T = 0; omitted: the "
                          "student draws its own")


class StudentActReply(Message):
    actions: list[int] = Field(description="chosen safe action per map, robot frame, 0..12 (0 where a map has no safe action)")
    probs: NDArray | None = Field(None, description="float32 (N, 13) the model's action probabilities renormalised over "
                                                    "the safe actions (each row sums to 1, 0 where unsafe), robot frame, "
                                                    "at temperature 1: the p of the draw")
    subgoals: NDArray | None = Field(None, description="float32 (N, 2): where each chosen action sends the robot, (forward, left) "
                                     "metres in its frame at the map's pose: 0.5 m at bearing (k-1)*30 degrees for action k "
                                     "(protocol/actions.py subgoals_m); NaN for theta_o (0), whose bearing the robot draws among "
                                     "its safe ones. A robot of any make drives there with its own controller")
