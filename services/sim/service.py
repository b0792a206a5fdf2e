"""The simulator on the mesh: ``info``, ``reset``, ``step``, ``render`` per workspace, poses
published for monitoring. Wiring only: the logic is in episodes.py, render.py, localmap.py and
services/core."""

from __future__ import annotations

import dataclasses
import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from protocol import keys
from protocol.actions import STEP_M
from protocol.codec import encode
from protocol.common import Image, NDArray, Pose
from protocol.limits import MAX_ABS_PSI_DEG, MAX_IMAGE_BATCH_BYTES, POSE_MARGIN_M
from protocol.sim import (
    EpisodeState,
    InfoReply,
    InfoRequest,
    Observations,
    ObserveSpec,
    PoseUpdate,
    RenderReply,
    RenderRequest,
    ResetRequest,
    RobotInfo,
    StepRequest,
)
from services.core import body as bodies
from services.core import geodesic, motion
from services.core.grid import ROBOT_RADIUS_M, Workspace, first_outside
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, ServiceError, wait_for_signal
from services.sim import episodes, localmap, render, rolling
from services.sim.noise import FpvNoise, LocalMapNoise
from services.sim.robot import DEFAULT_ROBOT, RobotProfile, load_robot, robot_names
from services.sim.workspaces import load_workspace

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

EVAL_STEP_LIMIT = 50
TRAIN_STEP_LIMIT = 4
LOCAL_MAP_RADIUS_M = 2.5


@dataclass
class Hosted:
    """One workspace hosted by this process, with its episodes. ``lock`` guards the episode
    table alone (it is not thread-safe); rendering needs no lock (scratch buffers are per thread),
    so that a big render or the images of a big reset never hold up a step."""

    ws: Workspace
    field: np.ndarray
    table: episodes.EpisodeTable
    lock: threading.Lock = field(default_factory=threading.Lock)
    publisher: object | None = None


def host(ws: Workspace, cache_dir: str | None = "data/geodesic") -> Hosted:
    dist = geodesic.distance_field(ws, cache_dir=cache_dir)
    table = episodes.EpisodeTable(ws, dist, field_for=lambda r: geodesic.distance_field(ws, cache_dir=cache_dir, radius_m=r))
    return Hosted(ws=ws, field=dist, table=table)


def shipped_robots() -> dict[str, RobotProfile]:
    """Every shipped robot profile by name, loaded once when a simulator starts: a profile file that
    is wrong stops the start with its one sentence (``RobotError``), never a request later."""
    return {name: load_robot(name) for name in robot_names()}


def robot_infos(robots: dict[str, RobotProfile]) -> list[RobotInfo]:
    """The profiles as ``InfoReply.robots`` describes them."""
    out = []
    for name, r in robots.items():
        b, c, m = r.body, r.camera, r.local_map
        out.append(RobotInfo(name=name, radius_m=b.radius_m, motion=b.motion, tick_m=b.tick_m, rate_hz=b.rate_hz,
                             max_v_mps=b.max_v_mps, max_omega_radps=b.max_omega_radps, camera_height_m=c.height_m,
                             camera_hfov_deg=c.hfov_deg, local_map_fov_deg=m.fov_deg, local_map_range_m=m.range_m,
                             local_map_resolution_m=m.resolution_m, local_map_size=m.size, slam_noise=r.slam_noise is not None,
                             rolling_map=r.rolling_map))
    return out


def local_map_side(robot: RobotProfile | None, spec: ObserveSpec) -> int:
    """Side in pixels of the local maps rendered for this robot and spec."""
    return spec.local_map_size if robot is None else localmap.sensor_side(robot.local_map, spec.local_map_size)


def images(kind: str, ws: Workspace, poses: np.ndarray, spec: ObserveSpec, rng: np.random.Generator,
           robot: RobotProfile | None = None, memories: list | None = None) -> Image:
    """Render one kind of observation for a batch of poses (world frame) as a wire Image, with the
    robot's own camera, local-map sensor and SLAM noise (the paper's when ``robot`` is None or paper).
    ``memories``: the episodes' rolling maps for a robot that keeps one (updated here with what its
    sensor sees now; the map is then drawn from them, exact)."""
    own = robot is not None and robot.name != DEFAULT_ROBOT
    if kind == "fpv":
        cam = {"camera_height_m": robot.camera.height_m, "hfov_deg": robot.camera.hfov_deg} if own else {}
        arr = render.render_fpv(ws, poses, size=spec.fpv_size, noise=FpvNoise() if spec.noise else None, rng=rng, **cam)
    else:
        noise = LocalMapNoise() if spec.noise else None
        if own and robot.slam_noise is not None:
            noise = robot.slam_noise
        arr = localmap.render_local_map(ws, poses, size=spec.local_map_size, noise=None if memories else noise, rng=rng,
                                        sensor=robot.local_map if own else None)
        if memories:
            sensor, size = robot.local_map, spec.local_map_size
            pitch = localmap.sensor_pitch_m(sensor, size)
            rolling.mark(ws, memories, poses, arr, pitch)
            around = dataclasses.replace(sensor, fov_deg=360.0)
            arr = rolling.draw(ws, memories, poses, localmap.render_local_map(ws, poses, size=size, sensor=around), pitch)
    if spec.image_format == "png":
        import cv2

        ok, buf = cv2.imencode(".png", cv2.cvtColor(arr[0], cv2.COLOR_RGB2BGR))
        return Image(format="png", png=buf.tobytes())
    return Image(format="raw", array=NDArray.of(arr))


def snapshot(eps: list[episodes.Episode], results) -> tuple[np.ndarray, list[tuple]]:
    """Poses (N, 3) and each episode's progress, copied under the table's lock so that safe
    masks, states and images can be made after it is released. ``results``: a step's (they carry
    the bumper), or None after a reset."""
    poses = np.stack([e.pose for e in eps])
    rows = [(e.id, e.steps, bool(results[j].collided) if results is not None else False, e.done, e.success,
             e.path_length_m, e.collisions) for j, e in enumerate(eps)]
    return poses, rows


def states_of(poses: np.ndarray, rows: list[tuple], safe: np.ndarray) -> list[EpisodeState]:
    """Wire states of a snapshot, with the safe mask (N, 13) at each pose."""
    return [EpisodeState(episode=eid, step=steps, pose=Pose(x=float(p[0]), y=float(p[1]), psi=float(p[2])),
                         safe=m.tolist(), collided=collided, done=done, success=success, path_length_m=length,
                         collisions=collisions)
            for p, m, (eid, steps, collided, done, success, length, collisions) in zip(poses, safe, rows)]


def observe(h: Hosted, name: str, poses: np.ndarray, states: list[EpisodeState], spec: ObserveSpec,
            noise_seed: list[int], robot: RobotProfile | None = None, redrawn: int = 0,
            memories: list | None = None) -> Observations:
    """The observations of a snapshot: its states and their images (rendered without the lock)."""
    rng = np.random.default_rng(noise_seed)
    if memories and not spec.local_map:
        # a rolling map remembers every pose's scan, also those whose map nobody asked to see (the
        # evaluator resets big batches without images and renders their first maps apart)
        sensor = robot.local_map
        scans = localmap.render_local_map(h.ws, poses, size=spec.local_map_size, sensor=sensor)
        rolling.mark(h.ws, memories, poses, scans, localmap.sensor_pitch_m(sensor, spec.local_map_size))
    return Observations(
        workspace=name,
        states=states,
        fpv=images("fpv", h.ws, poses, spec, rng, robot) if spec.fpv else None,
        local_map=images("local_map", h.ws, poses, spec, rng, robot, memories) if spec.local_map else None,
        starts_redrawn=redrawn,
    )


def check_images(spec: ObserveSpec, n: int, field: str, robot: RobotProfile | None = None) -> None:
    """Refuse a batch whose images of one kind would exceed ``MAX_IMAGE_BATCH_BYTES`` (the reply
    must fit a message), before anything is rendered or moved."""
    for kind, on, side, name in (("first-person images", spec.fpv, spec.fpv_size, "fpv_size"),
                                 ("local maps", spec.local_map, local_map_side(robot, spec), "local_map_size")):
        size = n * side * side * 3
        if on and size > MAX_IMAGE_BATCH_BYTES:
            most = MAX_IMAGE_BATCH_BYTES // (side * side * 3)
            raise ServiceError("bad_request", f"{n} {kind} of {side} x {side} px are {size} bytes, over the limit of "
                               f"{MAX_IMAGE_BATCH_BYTES} bytes per reply: ask for at most {most} at observe.{name} = {side}, "
                               "or smaller images", field)


def check_within(ws: Workspace, poses: np.ndarray, field: str) -> None:
    """Refuse poses far outside the workspace (``POSE_MARGIN_M``) or with a huge heading."""
    out = first_outside(ws, poses, POSE_MARGIN_M)
    if out is not None:
        i, axis, sentence = out
        raise ServiceError("bad_request", sentence, f"{field}.{i}.{axis}")
    psi = np.abs(poses[:, 2])
    if (psi > MAX_ABS_PSI_DEG).any():
        i = int(np.argmax(psi > MAX_ABS_PSI_DEG))
        raise ServiceError("bad_request", f"pose {i} has psi = {poses[i, 2]:g} degrees, beyond +-{MAX_ABS_PSI_DEG:g}",
                           f"{field}.{i}.psi")


def check_png(spec: ObserveSpec, n: int) -> None:
    """Refuse png for batches before anything moves (a refused request changes nothing)."""
    if spec.image_format == "png" and n > 1 and (spec.fpv or spec.local_map):
        raise ServiceError("bad_request", f"image_format png carries one image, but {n} are asked for: use raw for batches",
                           "observe.image_format")


def _episode_error(exc: episodes.EpisodeError) -> ServiceError:
    code = {episodes.EpisodeNotFound: "not_found", episodes.EpisodeFinished: "bad_request"}.get(type(exc), "bad_request")
    fld = {episodes.EpisodeNotFound: "episodes", episodes.EpisodeFinished: "episodes"}.get(type(exc))
    return ServiceError(code, str(exc), fld)


class Simulator:
    """Handlers for every hosted workspace."""

    def __init__(self, hosted: dict[str, Hosted], robots: dict[str, RobotProfile] | None = None):
        self.hosted = hosted
        self.robots = shipped_robots() if robots is None else robots
        self._robot_infos = robot_infos(self.robots)

    def robot_of(self, name: str, field: str = "robot") -> RobotProfile:
        """A profile this simulator ships, by name (a path is not taken over the wire), or bad_request naming ``field``."""
        robot = self.robots.get(name)
        if robot is None:
            raise ServiceError("bad_request", f"robot {name!r} is not one of the shipped profiles: {', '.join(self.robots)}", field)
        return robot

    def _get(self, workspace: str) -> Hosted:
        h = self.hosted.get(workspace)
        if h is None:
            raise ServiceError("not_found", f"this simulator hosts {sorted(self.hosted)}, not {workspace!r}")
        return h

    def info(self, req: InfoRequest, workspace: str) -> InfoReply:
        ws = self._get(workspace).ws
        return InfoReply(
            workspace=workspace, kind=ws.kind, source=ws.source, resolution_m=ws.resolution, origin=ws.origin,
            grid=NDArray.of(ws.occupancy) if req.include_grid else None, goal=ws.goal,
            goal_radius_m=motion.SUCCESS_RADIUS_M, start_distance_m=ws.start_distance, free_bbox=ws.free_bbox(),
            robot_radius_m=ROBOT_RADIUS_M, step_m=STEP_M, eval_step_limit=EVAL_STEP_LIMIT,
            train_step_limit=TRAIN_STEP_LIMIT, local_map_radius_m=LOCAL_MAP_RADIUS_M, robots=self._robot_infos,
        )

    def reset(self, req: ResetRequest, workspace: str) -> Observations:
        h = self._get(workspace)
        robot = self.robot_of(req.robot)
        check_png(req.observe, req.count)
        check_images(req.observe, req.count, "count", robot)
        start = None if req.starts is None else np.array([[p.x, p.y, p.psi] for p in req.starts])
        if start is not None:
            check_within(h.ws, start, "starts")
        with h.lock:
            try:
                eps = h.table.reset(req.count, req.seed, req.step_limit, start=start, tag=req.tag, first=req.first,
                                    body=robot.body, robot=robot.name,
                                    dist_range=None if req.start_distance is None else tuple(req.start_distance))
                redrawn = h.table.last_redrawn
                if robot.rolling_map:
                    for e in eps:
                        e.memory = rolling.new_memory(h.ws)
            except episodes.InvalidRequest as exc:
                field = "starts" if start is not None else "start_distance" if req.start_distance else None
                raise ServiceError("bad_request", str(exc), field) from None
            except episodes.EpisodeError as exc:
                raise _episode_error(exc) from None
            except ValueError as exc:  # an empty start-distance range
                raise ServiceError("bad_request", str(exc), "start_distance" if req.start_distance else None) from None
            poses, rows = snapshot(eps, None)
        # masks and images depend on the poses alone: made after the lock, so that steps go on
        states = states_of(poses, rows, bodies.safe_mask(h.ws, robot.body, poses))
        self._publish(h, workspace, states)
        memories = [e.memory for e in eps] if robot.rolling_map else None
        return observe(h, workspace, poses, states, req.observe, [req.seed, req.first, 1], robot, redrawn, memories)

    def step(self, req: StepRequest, workspace: str) -> Observations:
        h = self._get(workspace)
        check_png(req.observe, len(req.episodes))
        with h.lock:
            try:
                first = h.table.get(req.episodes[0])
            except episodes.EpisodeError as exc:
                raise _episode_error(exc) from None
        robot = self.robots[first.robot]
        check_images(req.observe, len(req.episodes), "episodes", robot)
        with h.lock:
            try:
                results = h.table.step(req.episodes, req.actions)
            except episodes.EpisodeError as exc:
                raise _episode_error(exc) from None
            eps = [h.table.get(i) for i in req.episodes]
            poses, rows = snapshot(eps, results)
            noise_seed = [eps[0].seed, eps[0].index, eps[0].steps, 2]
        # a step already reports the safe mask at the new pose
        states = states_of(poses, rows, np.array([r.safe for r in results]))
        self._publish(h, workspace, states)
        memories = [e.memory for e in eps] if robot.rolling_map else None
        return observe(h, workspace, poses, states, req.observe, noise_seed, robot, memories=memories)

    def render(self, req: RenderRequest, workspace: str) -> RenderReply:
        h = self._get(workspace)
        poses = req.poses.to_numpy().astype(np.float64)
        if not np.isfinite(poses).all():
            raise ServiceError("bad_request", "poses must be finite", "poses")
        spec = req.observe
        robot = self.robot_of(req.robot)
        check_png(spec, poses.shape[0])
        check_images(spec, poses.shape[0], "poses", robot)
        check_within(h.ws, poses, "poses")
        rng = np.random.default_rng([req.seed, 3])
        # no lock: rendering touches no episode, and its scratch buffers are per thread
        return RenderReply(
            fpv=images("fpv", h.ws, poses, spec, rng, robot) if spec.fpv else None,
            local_map=images("local_map", h.ws, poses, spec, rng, robot) if spec.local_map else None,
            safe=NDArray.of(bodies.safe_mask(h.ws, robot.body, poses)),
        )

    def _publish(self, h: Hosted, workspace: str, states: list[EpisodeState]) -> None:
        pub = h.publisher
        if pub is None or not pub.matching_status.matching:  # nobody listens: skip the encoding
            return
        for st in states:
            msg = PoseUpdate(workspace=workspace, episode=st.episode, step=st.step, pose=st.pose, done=st.done,
                             success=st.success)
            pub.session_put(keys.SIM_POSE.key(pub.prefix, workspace=workspace, episode=st.episode), encode(msg))


class _PosePublisher:
    """A wildcard publisher only to learn whether anybody listens; puts go to concrete keys."""

    def __init__(self, svc: Service, workspace: str):
        self._matcher = svc.publisher(keys.SIM_POSE.pattern(svc.prefix, workspace=workspace))
        self._session = svc.session
        self.prefix = svc.prefix

    @property
    def matching_status(self):
        return self._matcher.matching_status

    def session_put(self, key: str, payload: bytes) -> None:
        self._session.put(key, payload)


def serve_simulator(svc: Service, sim: Simulator) -> None:
    """Declare every endpoint of every hosted workspace on ``svc``."""
    svc.workspaces = sorted(sim.hosted)
    for name, h in sim.hosted.items():
        h.publisher = _PosePublisher(svc, name)
        svc.serve(keys.SIM_INFO, sim.info, workspace=name)
        svc.serve(keys.SIM_RESET, sim.reset, workspace=name)
        svc.serve(keys.SIM_STEP, sim.step, workspace=name)
        svc.serve(keys.SIM_RENDER, sim.render, workspace=name)
        # the same handlers at this replica's own address (the handler ignores the instance)
        at = {"workspace": name, "instance": svc.instance}
        svc.serve(keys.SIM_AT_INFO, lambda req, workspace, instance: sim.info(req, workspace), **at)
        svc.serve(keys.SIM_AT_RESET, lambda req, workspace, instance: sim.reset(req, workspace), **at)
        svc.serve(keys.SIM_AT_STEP, lambda req, workspace, instance: sim.step(req, workspace), **at)
    svc.ready()


def main(cfg: MeshConfig, workspaces: list[str]) -> int:
    hosted = {}
    for name in workspaces:
        ws = load_workspace(name)
        hosted[ws.name] = host(ws)
        log.info("hosting %s (%s, %d x %d cells)", ws.name, ws.kind, *ws.shape)
    sim = Simulator(hosted)  # a wrong robot profile stops the start here, before the mesh sees it
    session = open_session(cfg)
    with Service(session, "sim", prefix=cfg.prefix) as svc:
        serve_simulator(svc, sim)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve sim [--workspace W ...]`` (services/mesh/table.py)."""
    from services.mesh.table import DEFAULT_WORKSPACES

    return main(cfg, args.workspace or DEFAULT_WORKSPACES)
