"""A robot of unknown make joining from outside: zenoh, msgpack, numpy and the standard library,
no import of lmd-pgn; the wire contract is read at run time (``../foreign_student/wire.py``).

Body: a disk of ``--radius`` metres (default 0.22; the paper's robot has 0.18), a unicycle
(x m, y m, psi counter-clockwise from +x) in the world frame of ``sim/{ws}/info``'s grid (cell
(0, 0)'s outer corner at ``origin``, row 0 the lowest y). Any cell that is not free (occupied,
unknown, outside the grid) is an obstacle; the disk fits where it overlaps no such cell's square.
Controller, at 20 Hz: toward a subgoal at distance d and bearing error e, it turns on the spot
(|omega| <= 2 rad/s, never past the bearing) while |e| > 15 degrees, else drives with
v = min(0.4 cos e, d / dt) m/s and omega = clip(4 e, +-2) rad/s, until d < 0.02 m or 100 ticks.
Its path bends; it ends near the subgoal at the heading the arc leaves it with.
Safe mask (13 bools, robot frame): subgoal k = 1..12 (``step_m`` away at bearing (k-1)*30 degrees
counter-clockwise) is safe when the disk fits at every tick of the controller's path to it
(checked 1 mm wider: ticks are <= 0.02 m apart, and between two points at distance >= r from a
convex square the chord keeps r - 0.02^2 / (8 r) > r - 1 mm); theta_o (0) is safe when any of 72
bearings, every 5 degrees, is. It is this mask that the student gets, not the simulator's.
An action the robot finds unsafe is refused: it stays (the subgoal counts). theta_o drives to a
bearing drawn uniformly among the safe fine ones.
Sensor: ``sim/{ws}/render`` at its own poses, local map only (raw, 51 px): nothing else is asked
of the simulator, which never steps an episode of this robot.
Episodes: the evaluator's test starts of ``--seed``, i.e. one ``sim/{ws}/reset`` of ``--episodes``
with that seed (tagged, so that nobody's episodes are replaced); a start where its disk does not
fit is skipped and counted. Success: the centre within ``goal_radius_m`` of the goal after at
most ``eval_step_limit`` subgoals. SPL (Anderson et al. 2018, arXiv:1807.06757) = mean of
S l / max(p, l) over the episodes run: l its own shortest path, a Dijkstra over 8-connected cell
centres where its disk fits (no corner cutting), from the goal's cell to the cells within 0.2 m
of the start; p the path driven (0 for an episode whose l is infinite).
Planner: ``student/{name}/{ws}/act`` with the local maps and masks of all live episodes, in
batches of at most 256, each within the contract's planner call deadline (60 s,
``PLANNER_CALL_TIMEOUT_S``, docs/protocol.md section 5); uniform draws from the robot's seeded
generator.

    python robot.py --connect tcp/127.0.0.1:7447 --workspace apartment --student mlp --episodes 200 --seed 0

Prints ``foreign robot r=0.22 m on apartment: success 93.5 % (187/200), SPL 0.712, skipped 0 starts``
(``--json``: an object with those fields and the mask counts). Exit 2 for a usage error (an
argument, an unknown workspace), 1 for a mesh failure (no router, no answer in time, an error
reply), each said in one sentence on stderr.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import sys
import time

import numpy as np
import zenoh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "foreign_student"))  # also under -I
from wire import NoReply, Wire, WireError, array  # noqa: E402

RATE_HZ, MAX_V, MAX_OMEGA, ALIGN, GAIN = 20.0, 0.4, 2.0, math.radians(15.0), 4.0
DT = 1.0 / RATE_HZ
REACHED_M, MAX_TICKS, MARGIN_M = 0.02, 100, 0.001
FIXED = np.radians(np.arange(12) * 30.0)  # bearings of actions 1..12, counter-clockwise
FINE = np.radians(np.arange(72) * 5.0)  # theta_o's bearings
ACT_TIMEOUT_S, TIMEOUT_S, BATCH, MAP_SIZE = 60.0, 30.0, 256, 51


class Usage(Exception):
    """A usage error: exit 2."""


class Body:
    """The disk, its controller and the grid it collides with."""

    def __init__(self, info: dict, radius: float):
        grid = array(info["grid"], "grid", "uint8", 2)
        self.res, self.origin, self.radius = info["resolution_m"], info["origin"], radius
        self.pad = int(math.ceil(radius / self.res)) + 2
        self.blocked = np.pad(grid != 0, self.pad, constant_values=True)  # 0 free; 1 occupied, 2 unknown, outside: obstacles

    def fits(self, x, y, radius: float) -> np.ndarray:
        """bool, the shape of x: the disk overlaps no blocked cell's square (touching allowed)."""
        x, y, k = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), int(math.ceil(radius / self.res)) + 1
        d = np.arange(-k, k + 1)
        col = np.floor((x - self.origin[0]) / self.res).astype(np.int64)[..., None, None] + d[None, :]
        row = np.floor((y - self.origin[1]) / self.res).astype(np.int64)[..., None, None] + d[:, None]
        h, w = self.blocked.shape
        hit = self.blocked[np.clip(row + self.pad, 0, h - 1), np.clip(col + self.pad, 0, w - 1)]
        x0, y0 = self.origin[0] + col * self.res, self.origin[1] + row * self.res
        gx = np.maximum(0.0, np.maximum(x0 - x[..., None, None], x[..., None, None] - x0 - self.res))
        gy = np.maximum(0.0, np.maximum(y0 - y[..., None, None], y[..., None, None] - y0 - self.res))
        return ~(hit & (gx * gx + gy * gy < radius * radius)).any(axis=(-2, -1))

    def drive(self, pose: np.ndarray, goal: np.ndarray):
        """The controller from poses (P, 3: x m, y m, psi rad) to goals (P, 2): (ok, end pose, path m)."""
        x, y, psi = (pose[:, i].copy() for i in range(3))
        ok, length = np.ones(len(x), dtype=bool), np.zeros(len(x))
        for _ in range(MAX_TICKS):
            dx, dy = goal[:, 0] - x, goal[:, 1] - y
            d = np.hypot(dx, dy)
            live = d >= REACHED_M
            if not live.any():
                break
            err = np.angle(np.exp(1j * (np.arctan2(dy, dx) - psi)))
            turning = np.abs(err) > ALIGN
            omega = np.where(live, np.clip(np.where(turning, err / DT, GAIN * err), -MAX_OMEGA, MAX_OMEGA), 0.0)
            v = np.where(live & ~turning, np.minimum(MAX_V * np.cos(err), d / DT), 0.0)
            mid = psi + omega * DT / 2
            x, y, psi = x + v * DT * np.cos(mid), y + v * DT * np.sin(mid), psi + omega * DT
            length += v * DT
            ok &= (v == 0) | self.fits(x, y, self.radius + MARGIN_M)
        return ok, np.stack([x, y, psi], axis=1), length

    def safe(self, pose: np.ndarray, bearings: np.ndarray, step: float) -> np.ndarray:
        """(N, B) bool: the path to each subgoal ``step`` m away at each bearing (rad) keeps the disk free."""
        heading = pose[:, 2:3] + bearings[None, :]
        goal = np.stack([pose[:, :1] + step * np.cos(heading), pose[:, 1:2] + step * np.sin(heading)], axis=-1)
        ok, _, _ = self.drive(np.repeat(pose, len(bearings), axis=0), goal.reshape(-1, 2))
        return ok.reshape(len(pose), len(bearings))

    def mask(self, pose: np.ndarray, step: float) -> np.ndarray:
        """(N, 13) bool, robot frame: 1..12 the fixed subgoals, 0 theta_o (any of the 72 bearings)."""
        out = np.zeros((len(pose), 13), dtype=bool)
        out[:, 1:] = self.safe(pose, FIXED, step)
        out[:, 0] = out[:, 1:].any(axis=1)  # the 12 fixed bearings are among the 72
        if not out[:, 0].all():
            out[~out[:, 0], 0] = self.safe(pose[~out[:, 0]], FINE, step).any(axis=1)
        return out


def shortest(body: Body, info: dict, starts: np.ndarray) -> np.ndarray:
    """(N,) metres from each start to the goal over the cell centres where the disk fits (inf: none)."""
    grid = array(info["grid"], "grid", "uint8", 2)
    h, w = grid.shape
    cx = info["origin"][0] + (np.arange(w) + 0.5) * body.res
    cy = info["origin"][1] + (np.arange(h) + 0.5) * body.res
    nodes = body.fits(*np.meshgrid(cx, cy), body.radius)
    gx, gy = info["goal"]
    gr, gc = int((gy - info["origin"][1]) // body.res), int((gx - info["origin"][0]) // body.res)
    dist = np.full((h, w), np.inf)
    heap = []
    for r in range(max(gr - 1, 0), min(gr + 2, h)):  # the goal's cell and its nodes around, at their distance
        for c in range(max(gc - 1, 0), min(gc + 2, w)):
            if nodes[r, c] or (r, c) == (gr, gc):
                dist[r, c] = math.hypot(cx[c] - gx, cy[r] - gy)
                heap.append((dist[r, c], r, c))
    heapq.heapify(heap)
    steps = [(dr, dc, math.hypot(dr, dc) * body.res) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    while heap:  # each cell is settled once: at most h w pops that expand
        d0, r, c = heapq.heappop(heap)
        if d0 > dist[r, c]:
            continue
        for dr, dc, cost in steps:
            i, j = r + dr, c + dc
            if 0 <= i < h and 0 <= j < w and nodes[i, j] and (not dr or not dc or (nodes[r, j] and nodes[i, c])) \
                    and d0 + cost < dist[i, j]:
                dist[i, j] = d0 + cost
                heapq.heappush(heap, (dist[i, j], i, j))
    out = np.full(len(starts), np.inf)
    for n, (x, y) in enumerate(starts[:, :2]):
        r0, c0 = int((y - info["origin"][1]) // body.res), int((x - info["origin"][0]) // body.res)
        for r in range(max(r0 - 2, 0), min(r0 + 3, h)):
            for c in range(max(c0 - 2, 0), min(c0 + 3, w)):
                off = math.hypot(cx[c] - x, cy[r] - y)
                if off <= 0.2 + 1e-9:
                    out[n] = min(out[n], dist[r, c] + off)
    return out


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", help="router endpoint(s) (default tcp/127.0.0.1:7447)")
    ap.add_argument("--workspace", required=True, help="the workspace whose grid and test starts it uses")
    ap.add_argument("--student", required=True, help="the name of the student it asks for subgoals")
    ap.add_argument("--episodes", type=int, default=200, help="test starts of the seed (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="the evaluator's seed of the test starts (default 0)")
    ap.add_argument("--prefix", default="lmdpgn", help="key prefix (default lmdpgn)")
    ap.add_argument("--radius", type=float, default=0.22, help="its disk's radius, metres (default 0.22)")
    ap.add_argument("--schema", default=None, help="folder of the schema files (default ../../protocol/schema)")
    ap.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the simulator and the student (default 30)")
    ap.add_argument("--json", action="store_true", help="print a JSON object instead of the line")
    a = ap.parse_args(argv)
    if not 0.01 <= a.radius <= 1.0 or a.wait < 0:
        ap.error("--radius must be in [0.01, 1] metres and --wait >= 0")
    a.connect = [e.strip() for v in a.connect or ["tcp/127.0.0.1:7447"] for e in v.split(",") if e.strip()]
    return a


def run(session, wire: Wire, a: argparse.Namespace) -> dict:
    key = {t: wire.key(f"sim/{{workspace}}/{t}", a.prefix, workspace=a.workspace) for t in ("info", "reset", "render")}
    act_key = wire.key("student/{name}/{workspace}/act", a.prefix, name=a.student, workspace=a.workspace)
    alive = wire.key("alive/{service}/{instance}", a.prefix, service="student", instance=a.student)
    reset = wire.encode("ResetRequest", count=a.episodes, seed=a.seed, observe={"fpv": False, "local_map": False},
                        tag=f"frobot.{os.getpid()}")  # first: a usage error before any wait
    deadline = time.monotonic() + a.wait
    while True:  # the simulator and the student's token, within --wait
        try:
            info = wire.ask(session, key["info"], wire.encode("InfoRequest", include_grid=True), "InfoReply", TIMEOUT_S)
            if any(r.ok is not None for r in session.liveliness().get(alive, timeout=2.0)):
                break
            why = f"no student {a.student} ({alive})"
        except NoReply as exc:
            why = str(exc)
        except WireError as exc:
            if exc.code == "not_found":
                raise Usage(exc.message) from None
            raise
        if time.monotonic() >= deadline:
            raise NoReply(f"{why} within --wait {a.wait:g} s")
        time.sleep(0.5)
    if info["grid"] is None:
        raise WireError("internal", f"{key['info']} sent no grid")
    body, rng = Body(info, a.radius), np.random.default_rng([a.seed, 23])
    states = wire.ask(session, key["reset"], reset, "Observations", TIMEOUT_S)["states"]
    pose = np.array([[s["pose"]["x"], s["pose"]["y"], math.radians(s["pose"]["psi"])] for s in states], dtype=np.float64)
    fit = body.fits(pose[:, 0], pose[:, 1], a.radius)
    pose, step, goal = pose[fit], info["step_m"], np.asarray(info["goal"])
    best, path = shortest(body, info, pose), np.zeros(len(pose))
    live, success = np.ones(len(pose), dtype=bool), np.zeros(len(pose), dtype=bool)
    counts = dict(subgoals=0, safe_sent=0, sim_safe=0, sim_safe_unsafe_to_it=0, refused=0)
    for _ in range(info["eval_step_limit"]):
        idx = np.flatnonzero(live)
        if not idx.size:
            break
        for lo in range(0, len(idx), BATCH):  # one render and one act per batch of live episodes
            sub = idx[lo:lo + BATCH]
            deg = np.column_stack([pose[sub, :2], np.degrees(pose[sub, 2]) % 360.0])
            seen = wire.ask(session, key["render"], wire.encode("RenderRequest", poses=deg, observe={
                "fpv": False, "local_map": True, "local_map_size": MAP_SIZE, "image_format": "raw"}), "RenderReply", TIMEOUT_S)
            own, theirs = body.mask(pose[sub], step), array(seen["safe"], "safe", "bool", 2)
            counts["subgoals"] += len(sub)
            counts["safe_sent"] += int(own.sum())
            counts["sim_safe"] += int(theirs.sum())
            counts["sim_safe_unsafe_to_it"] += int((theirs & ~own).sum())
            rep = wire.ask(session, act_key, wire.encode("StudentActRequest", local_maps=seen["local_map"], safe=own,
                                                         draws=rng.random(len(sub))), "StudentActReply", ACT_TIMEOUT_S)
            acts = rep["actions"]
            if len(acts) != len(sub) or not all(isinstance(k, int) and 0 <= k <= 12 for k in acts):
                raise WireError("bad_planner", f"{act_key} answered {len(acts)} actions for {len(sub)} maps, or one outside 0..12")
            acts = np.asarray(acts)
            go = own[np.arange(len(sub)), acts]
            counts["refused"] += int((~go).sum())
            bearing = np.where(acts > 0, FIXED[np.maximum(acts - 1, 0)], 0.0)
            for i in np.flatnonzero(go & (acts == 0)):  # theta_o: a safe fine bearing, drawn
                bearing[i] = rng.choice(FINE[body.safe(pose[sub[i]][None], FINE, step)[0]])
            moving = sub[go]
            heading = pose[moving, 2] + bearing[go]
            target = pose[moving, :2] + step * np.column_stack([np.cos(heading), np.sin(heading)])
            _, pose[moving], driven = body.drive(pose[moving], target)
            path[moving] += driven
        near = np.hypot(*(pose[:, :2] - goal).T) <= info["goal_radius_m"]
        success |= live & near
        live &= ~near
    n, s = len(pose), int(success.sum())
    spl = np.where(success & np.isfinite(best), best / np.maximum(np.maximum(path, best), 1e-12), 0.0)
    return {"robot": "foreign", "radius_m": a.radius, "workspace": a.workspace, "student": a.student, "seed": a.seed,
            "episodes": n, "successes": s, "success_rate": s / max(n, 1), "spl": float(spl.mean()) if n else 0.0,
            "skipped": int((~fit).sum()), **counts}


def main(a: argparse.Namespace) -> int:
    conf = zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": a.connect},
                                               "scouting": {"multicast": {"enabled": False}}}))
    t0, session = time.monotonic(), None
    try:
        wire = Wire(a.schema)
        session = zenoh.open(conf)
        out = run(session, wire, a)
    except (Usage, ValueError) as exc:  # ValueError: a request that would break the schema (--episodes, --seed)
        print(f"foreign robot: {exc}", file=sys.stderr)
        return 2
    except (NoReply, WireError, zenoh.ZError) as exc:
        print(f"foreign robot: {getattr(exc, 'message', None) or str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    finally:
        if session is not None:
            session.close()
    out["seconds"] = round(time.monotonic() - t0, 1)
    print(json.dumps(out) if a.json else
          f"foreign robot r={a.radius:g} m on {a.workspace}: success {100 * out['success_rate']:.1f} % ({out['successes']}/"
          f"{out['episodes']}), SPL {out['spl']:.3f}, skipped {out['skipped']} starts")
    return 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
