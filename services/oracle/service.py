"""The oracle on the mesh (training and evaluation only): distances, rewards, best actions.

It serves every workspace: on the first request for a workspace it asks the simulator for the
grid, goal and robot profiles (``sim/{ws}/info``) and computes the Dijkstra field once (once per
body radius for other robots: the oracle plans for the body that runs the episode). Wiring only: the logic
is services/core/geodesic.py and services/oracle/planner.py.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from protocol import keys
from protocol.limits import POSE_MARGIN_M
from protocol.oracle import (
    BestActionReply,
    BestActionRequest,
    DistanceReply,
    DistanceRequest,
    RewardReply,
    RewardRequest,
)
from protocol.sim import InfoRequest
from services.core import geodesic
from services.core.body import PAPER, Body, fit_raster, of_info
from services.core.grid import Workspace, first_outside, from_info
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import (
    NoReply,
    RemoteError,
    Service,
    ServiceError,
    ask,
    wait_for_signal,
)
from services.oracle import planner

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

WORKERS = 4
"""requests each oracle endpoint answers at once"""


def _poses(ws: Workspace, items, field: str, part: str = "") -> np.ndarray:
    """(N, 3) world-frame poses of wire ``Pose`` items, refused (``bad_request`` naming e.g.
    ``poses.3.x``) when one lies farther than ``POSE_MARGIN_M`` outside the workspace: its cost
    is then checked before any work (4,096 poses at 1e300 took 15 s and 3.3 GB). ``part``: the
    pose's name inside each item (``transitions.3.before.x``)."""
    p = np.array([[q.x, q.y, q.psi] for q in items], dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(p).all():
        raise ServiceError("bad_request", "poses must be finite numbers", field)
    out = first_outside(ws, p, POSE_MARGIN_M)
    if out is not None:
        i, axis, sentence = out
        raise ServiceError("bad_request", sentence, ".".join(filter(None, (field, str(i), part, axis))))
    return p


def _opt(d: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in d]


class Oracle:
    """The oracle's handlers. Each workspace is learnt once, under a lock of its own: a simulator
    that does not answer ``info`` for one workspace holds up requests for that workspace alone
    (one global lock made every oracle endpoint wait 10 s)."""

    def __init__(self, session, prefix: str | None, cache_dir: str | None = "data/geodesic"):
        self.session = session
        self.prefix = prefix
        self.cache_dir = cache_dir
        self.known: dict[str, tuple[Workspace, np.ndarray]] = {}
        self.robots: dict[str, dict[str, Body]] = {}
        """per workspace: the bodies of the simulator's robot profiles (InfoReply.robots)"""
        self._learning: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        """guards ``_learning`` alone: held for a dictionary look-up, never across a wait"""
        self.on_new_workspace = lambda name: None

    def _get(self, workspace: str) -> tuple[Workspace, np.ndarray]:
        hit = self.known.get(workspace)
        if hit is not None:
            return hit
        with self._guard:
            lock = self._learning.setdefault(workspace, threading.Lock())
        with lock:
            hit = self.known.get(workspace)  # learnt while this request waited for the lock
            if hit is not None:
                return hit
            try:
                info = ask(self.session, keys.SIM_INFO, InfoRequest(), timeout=10.0, prefix=self.prefix, workspace=workspace)
            except NoReply:
                self._forget(workspace)
                raise ServiceError("not_ready", f"the oracle needs the simulator for {workspace!r}, and none answered; "
                                                f"start `lmdpgn serve sim --workspace {workspace}`") from None
            except RemoteError as exc:
                self._forget(workspace)
                raise ServiceError("not_found", f"simulator: {exc.error.message}") from None
            ws = from_info(info)
            field = geodesic.distance_field(ws, cache_dir=self.cache_dir)
            self.robots[workspace] = {r.name: of_info(r) for r in info.robots}
            self.known[workspace] = (ws, field)
            self.on_new_workspace(workspace)
            log.info("oracle ready for %s", workspace)
            return ws, field

    def _forget(self, workspace: str) -> None:
        # a workspace nobody serves keeps no lock (names from the wire would pile up)
        with self._guard:
            self._learning.pop(workspace, None)

    def _body(self, workspace: str, ws: Workspace, field: np.ndarray, robot: str) -> tuple[Body, np.ndarray]:
        """The body of robot profile ``robot`` and its distance field, or bad_request naming ``robot``."""
        if robot == "paper":
            return PAPER, field
        body = self.robots.get(workspace, {}).get(robot)
        if body is None:
            names = ", ".join(sorted(self.robots.get(workspace, {}))) or "paper"
            raise ServiceError("bad_request", f"robot {robot!r} is not one the simulator of {workspace!r} ships: {names}", "robot")
        if body.radius_m == PAPER.radius_m:
            return body, field
        # the body's bumper raster is built with its field, on the first request (the evaluator's distances,
        # before its first step): building it inside a planner's first best_action cost that call a second
        fit_raster(ws, body.radius_m)
        return body, geodesic.distance_field(ws, cache_dir=self.cache_dir, radius_m=body.radius_m)

    def distance(self, req: DistanceRequest, workspace: str) -> DistanceReply:
        ws, field = self._get(workspace)
        _, field = self._body(workspace, ws, field, req.robot)
        return DistanceReply(distances_m=_opt(planner.distances(ws, field, _poses(ws, req.poses, "poses"))))

    def reward(self, req: RewardRequest, workspace: str) -> RewardReply:
        ws, field = self._get(workspace)
        before = _poses(ws, [t.before for t in req.transitions], "transitions", "before")
        after = _poses(ws, [t.after for t in req.transitions], "transitions", "after")
        r = planner.reward(ws, field, before, after)
        return RewardReply(rewards_m=[float(v) if np.isfinite(v) else 0.0 for v in r],
                           distances_m=_opt(planner.distances(ws, field, after)))

    def best_action(self, req: BestActionRequest, workspace: str) -> BestActionReply:
        ws, field = self._get(workspace)
        body, field = self._body(workspace, ws, field, req.robot)
        p = _poses(ws, req.poses, "poses")
        # seeded by the poses, so the same question gets the same answer
        rng = np.random.default_rng(np.frombuffer(np.round(p, 6).tobytes(), dtype=np.uint32))
        acts = planner.best_actions(ws, field, p, rng, body)
        return BestActionReply(actions=[int(a) for a in acts], distances_m=_opt(planner.distances(ws, field, p)))


def serve_oracle(svc: Service, oracle: Oracle) -> None:
    """Declare the oracle's endpoints (every workspace) on ``svc``."""
    oracle.on_new_workspace = lambda name: svc.workspaces.append(name)
    # several workers per endpoint: a request that waits for the simulator to describe a new
    # workspace must not hold up the same endpoint's requests for the workspaces already learnt
    svc.serve(keys.ORACLE_DISTANCE, oracle.distance, workers=WORKERS)
    svc.serve(keys.ORACLE_REWARD, oracle.reward, workers=WORKERS)
    svc.serve(keys.ORACLE_BEST_ACTION, oracle.best_action, workers=WORKERS)
    svc.ready()


def main(cfg: MeshConfig) -> int:
    session = open_session(cfg)
    oracle = Oracle(session, cfg.prefix)
    with Service(session, "oracle", prefix=cfg.prefix) as svc:
        serve_oracle(svc, oracle)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve oracle`` (services/mesh/table.py)."""
    return main(cfg)
