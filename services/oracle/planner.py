"""The oracle's planner (docs/design.md §6): rewards, the best action, and start poses.

Training only: everything here reads the geodesic distance field (``services.core.geodesic``),
which no planner under evaluation may see.

Reward
------
``r = d(x_t) - d(x_{t+1})`` metres of geodesic progress (docs/design.md §5), so an episode's
rewards add up to ``d(start) - d(end)``. No bonus or penalty here; a trainer adds its own.

Best action (the rule, since theta_o cannot be aimed)
-----------------------------------------------------
Only safe actions are considered (``motion.safe_mask``). A safe fixed action's end point is the
full 0.5 m move (the bumper does not stop a safe move). Fixed actions 1..12 are ranked by
tiers, best first:

1. the move ends within ``SUCCESS_RADIUS_M`` (0.25 m) of the goal -> the nearest such end;
2. some safe second fixed action from that end reaches the goal -> the nearest such second end;
3. otherwise a two-step look-ahead: the smallest geodesic distance over the safe second moves
   from that end (an end with no safe fixed action after it scores its own distance + 1 m, so
   dead ends are avoided).

In tier 3 the look-ahead alone can loop between two poses in clutter (the 0.1 m inflated grid
passes gaps that 0.5 m moves on a 30-degree lattice cannot follow). So when the pose is
cramped (at most ``CRAMPED_SAFE`` = 6 safe fixed actions) or the best two-step gain is below
``STALL_M`` (0.5 m), ``escape_action`` decides instead: a best-first search (budget 512 poses)
for the fewest safe fixed moves to the goal or to the absolute level
``d <= ESCAPE_M * (floor(d0 / ESCAPE_M) - 1)`` (absolute levels keep neighbouring poses'
plans consistent, which relative targets did not). If it finds nothing, theta_o (random)
is taken when safe, else the look-ahead's choice.

theta_o, which the simulator aims at a *random* safe fine heading, is otherwise chosen only
when it is the sole way forward: no fixed action is safe, or, in the last metre (geodesic
distance <= 1 m), no fixed action reaches the goal within two steps while some safe fine
heading (every 5 degrees) ends within 0.25 m of it, so that theta_o succeeds at once with
probability (hits / safe fine headings). Ties (within 1e-9 m) are broken by ``rng``.

Measured (``python -m services.oracle.planner --episodes 1000 --seed 1``, starts from each
workspace's ``start_distance``, 50 steps): success 1.000 on apartment, office, house,
nav2_warehouse and tb3_world, 0.998 on willow_garage, 0.992 on intel_lab; SPL 0.96-0.995;
no collisions (the oracle only takes safe actions). Without the escape search: 0.984 on
intel_lab, 0.980 on willow_garage. ``tests/unit/oracle/test_planner.py`` checks >= 95% on a
synthetic flat.

Start poses
-----------
``sample_starts`` wraps ``services.core.geodesic.StartSampler`` (which lives in core so that
the simulator can draw starts without importing the oracle service).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from protocol.actions import NUM_ACTIONS, STEP_M
from services.core import body as bodies
from services.core import geodesic, motion
from services.core.body import PAPER, Body
from services.core.geodesic import StartSampler
from services.core.grid import Workspace

LAST_METRE_M = 1.0
"""Geodesic distance below which theta_o's fine headings are considered (docs/design.md §6)."""
DEAD_END_PENALTY_M = 1.0
STALL_M = 0.5
"""A two-step look-ahead that gains less than this (metres) triggers the escape search."""
CRAMPED_SAFE = 6
"""A pose with at most this many safe fixed actions is cramped: the search decides there."""
ESCAPE_M = 1.0
"""The escape search looks for a pose this much closer to the goal (metres)."""
ESCAPE_BUDGET = 512
"""Poses the escape search may expand."""
_TIER = 1.0e4


def distances(ws: Workspace, field: np.ndarray, poses) -> np.ndarray:
    """Geodesic distance (N,) metres of poses (N, 2|3) to the goal."""
    return geodesic.geodesic_distance(ws, field, poses)


def reward(ws: Workspace, field: np.ndarray, before, after) -> np.ndarray:
    """Geodesic progress d(before) - d(after), (N,) metres (positive = closer to the goal);
    NaN where both poses are unreachable (inf - inf), which the service answers as 0."""
    with np.errstate(invalid="ignore"):
        return distances(ws, field, before) - distances(ws, field, after)


def _ends(poses: np.ndarray, turns_deg: np.ndarray, body: Body = PAPER) -> np.ndarray:
    """Poses (N, K, 3) after a full 0.5 m move from poses (N, 3) with turns (K,) degrees (the
    end of the body's unobstructed path to that subgoal)."""
    if not body.is_paper:
        return bodies.ends(body, poses, turns_deg)
    head = poses[:, 2, None] + turns_deg[None, :]
    rad = np.deg2rad(head)
    out = np.empty(head.shape + (3,))
    out[..., 0] = poses[:, 0, None] + STEP_M * np.cos(rad)
    out[..., 1] = poses[:, 1, None] + STEP_M * np.sin(rad)
    out[..., 2] = motion.normalise_deg(head)
    return out


def action_scores(ws: Workspace, field: np.ndarray, poses, body: Body = PAPER) -> tuple[np.ndarray, np.ndarray]:
    """Scores (N, 13), lower is better (inf = unsafe; column 0 is theta_o), and safe (N, 13).

    Tier 1 scores are ``end distance``, tier 2 ``1e4 + distance``, tier 3 ``2e4 + distance``
    (see the module docstring). theta_o's column is ``3e4`` when it is only a last resort and
    ``-1`` when the last-metre rule picks it.
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    gx, gy = float(ws.goal[0]), float(ws.goal[1])
    safe = bodies.safe_mask(ws, body, p)
    ends1 = _ends(p, motion.FIXED_TURNS_DEG, body)  # (N, 12, 3)
    e1 = np.hypot(ends1[..., 0] - gx, ends1[..., 1] - gy)
    ends2 = _ends(ends1.reshape(-1, 3), motion.FIXED_TURNS_DEG, body).reshape(n, 12, 12, 3)
    safe2 = bodies.safe_mask(ws, body, ends1.reshape(-1, 3))[:, 1:].reshape(n, 12, 12)
    d2 = geodesic.geodesic_distance(ws, field, ends2.reshape(-1, 3)).reshape(n, 12, 12)
    e2 = np.hypot(ends2[..., 0] - gx, ends2[..., 1] - gy)
    d1 = geodesic.geodesic_distance(ws, field, ends1.reshape(-1, 3)).reshape(n, 12)

    hit1 = e1 <= motion.SUCCESS_RADIUS_M
    hit2 = np.where(safe2 & (e2 <= motion.SUCCESS_RADIUS_M), e2, np.inf).min(axis=2)
    look = np.where(safe2, d2, np.inf).min(axis=2)
    look = np.where(np.isfinite(look), look, d1 + DEAD_END_PENALTY_M)
    score = np.where(hit1, e1, np.where(np.isfinite(hit2), _TIER + hit2, 2 * _TIER + look))
    scores = np.full((n, NUM_ACTIONS), np.inf)
    scores[:, 1:] = np.where(safe[:, 1:], score, np.inf)

    # theta_o: a last resort, or the last-metre rule
    scores[:, 0] = np.where(safe[:, 0], 3 * _TIER, np.inf)
    d0 = geodesic.geodesic_distance(ws, field, p)
    best_fixed = scores[:, 1:].min(axis=1)
    near = np.flatnonzero(safe[:, 0] & (d0 <= LAST_METRE_M) & (best_fixed >= 2 * _TIER))
    if near.size:
        fine_ok = bodies.fine_safe(ws, body, p[near])
        ends_f = _ends(p[near], motion.FINE_TURNS_DEG, body)
        ef = np.hypot(ends_f[..., 0] - gx, ends_f[..., 1] - gy)
        hits = (fine_ok & (ef <= motion.SUCCESS_RADIUS_M)).any(axis=1)
        scores[near[hits], 0] = -1.0
    return scores, safe


def escape_action(ws: Workspace, field: np.ndarray, pose, target_m: float,
                  budget: int = ESCAPE_BUDGET, batch: int = 32, body: Body = PAPER) -> int | None:
    """First action of the fewest-step plan of safe fixed actions that reaches the goal or a
    pose with geodesic distance <= ``target_m``; None when ``budget`` expansions find none.

    Best-first search over positions (f = 0.5 m per step + geodesic distance), positions
    merged on a 5 cm lattice. Headings need no state: from any heading the 12 fixed actions
    reach the same 12 absolute directions of the pose's 30-degree lattice.
    """
    gx, gy = float(ws.goal[0]), float(ws.goal[1])
    root = np.asarray(pose, dtype=np.float64).reshape(3)
    poses = [root]
    first = [0]
    steps = [0]
    seen = {(round(root[0] / 0.05), round(root[1] / 0.05))}
    heap = [(float(distances(ws, field, root[None])[0]), 0)]
    expanded = 0
    while heap and expanded < budget:
        take = [heapq.heappop(heap)[1] for _ in range(min(batch, len(heap)))]
        expanded += len(take)
        parents = np.stack([poses[i] for i in take])
        safe = bodies.safe_mask(ws, body, parents)[:, 1:]
        ends = _ends(parents, motion.FIXED_TURNS_DEG, body)
        d = geodesic.geodesic_distance(ws, field, ends.reshape(-1, 3)).reshape(ends.shape[:2])
        e = np.hypot(ends[..., 0] - gx, ends[..., 1] - gy)
        kx = np.round(ends[..., 0] / 0.05).astype(np.int64)
        ky = np.round(ends[..., 1] / 0.05).astype(np.int64)
        found: list[tuple[int, float, int]] = []
        for b, k in zip(*np.nonzero(safe & np.isfinite(d))):
            key = (int(kx[b, k]), int(ky[b, k]))
            if key in seen:
                continue
            seen.add(key)
            parent = take[b]
            act = int(k) + 1 if steps[parent] == 0 else first[parent]
            n_steps = steps[parent] + 1
            if e[b, k] <= motion.SUCCESS_RADIUS_M or d[b, k] <= target_m:
                found.append((n_steps, float(d[b, k]), act))
                continue
            poses.append(ends[b, k])
            first.append(act)
            steps.append(n_steps)
            heapq.heappush(heap, (STEP_M * n_steps + float(d[b, k]), len(poses) - 1))
        if found:
            return min(found)[2]
    return None


def best_actions(ws: Workspace, field: np.ndarray, poses, rng: np.random.Generator, body: Body = PAPER) -> np.ndarray:
    """The oracle's action (N,) int for each pose (N, 3); see the module docstring.

    A pose where nothing is safe gets theta_o (the simulator then turns it randomly in place).
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    scores, _ = action_scores(ws, field, p, body)
    d0 = distances(ws, field, p)
    n = scores.shape[0]
    out = np.zeros(n, dtype=np.int64)
    for i in range(n):
        row = scores[i]
        m = row.min()
        if not math.isfinite(m):
            continue  # nothing safe: theta_o
        cramped = np.isfinite(row[1:]).sum() <= CRAMPED_SAFE
        if 2 * _TIER <= m < 3 * _TIER and (cramped or m - 2 * _TIER > d0[i] - STALL_M):
            act = escape_action(ws, field, p[i], ESCAPE_M * math.floor(d0[i] / ESCAPE_M - 1.0), body=body)
            if act is not None:
                out[i] = act
                continue
            if math.isfinite(row[0]):
                out[i] = 0  # no plan found: a random safe heading
                continue
        ties = np.flatnonzero(row <= m + 1e-9)
        out[i] = ties[0] if ties.size == 1 else ties[int(rng.integers(ties.size))]
    return out


def best_action(ws: Workspace, field: np.ndarray, pose, rng: np.random.Generator) -> int:
    """The oracle's action for one pose (x m, y m, psi deg)."""
    return int(best_actions(ws, field, np.asarray(pose, dtype=np.float64)[None, :], rng)[0])


def sample_starts(ws: Workspace, field: np.ndarray, n: int, rng: np.random.Generator,
                  dist_range: tuple[float, float] | None = None) -> np.ndarray:
    """(n, 3) random start poses; ``dist_range`` defaults to ``ws.start_distance``."""
    return StartSampler(ws, field, dist_range).sample(n, rng)


def rollout(ws: Workspace, field: np.ndarray, starts, rng: np.random.Generator,
            step_limit: int = 50, body: Body = PAPER) -> dict:
    """Run the oracle from each start (N, 3) for up to ``step_limit`` steps (vectorised).

    Returns arrays: success (N,) bool, steps (N,), path_length_m (N,), collisions (N,),
    final_distance_m (N,), shortest_path_m (N,) (geodesic at the start).
    """
    pose = np.array(starts, dtype=np.float64).reshape(-1, 3)
    n = pose.shape[0]
    start_d = distances(ws, field, pose)
    done = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    length = np.zeros(n)
    coll = np.zeros(n, dtype=np.int64)
    for _ in range(step_limit):
        live = np.flatnonzero(~done)
        if live.size == 0:
            break
        act = best_actions(ws, field, pose[live], rng, body)
        new, hit = bodies.apply_actions(ws, body, pose[live], act, rng)
        length[live] += np.hypot(new[:, 0] - pose[live, 0], new[:, 1] - pose[live, 1])
        pose[live] = new
        steps[live] += 1
        coll[live] += hit
        ok = np.hypot(new[:, 0] - ws.goal[0], new[:, 1] - ws.goal[1]) <= motion.SUCCESS_RADIUS_M
        success[live] = ok
        done[live] = ok | (steps[live] >= step_limit)
    return {
        "success": success, "steps": steps, "path_length_m": length, "collisions": coll,
        "final_distance_m": distances(ws, field, pose), "shortest_path_m": start_d, "final_pose": pose,
    }
