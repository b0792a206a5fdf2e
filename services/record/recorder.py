"""Scored episodes to an MCAP file, one per planner and workspace, with foxglove-sdk's writer.

``EpisodeRecorder`` is fed by hooks of ``services.evaluate.episodes.run_episodes`` (``recorder=``):
``begin`` once, ``step`` for every simulator step of each recorded episode (the first
``episodes`` of the seeded set), ``flush`` every few steps with a render function for the images
the planner did not see (rendered then in one call for many steps, not one call per step:
bench_record.py), ``end`` with each recorded episode's record. What goes on which
topic, in which frame and at which log time is ``channels.py``'s docstring. The file also holds
a metadata record ``lmdpgn`` (workspace, planner, robot, its body radius, seed, step limit, step
period, episodes recorded), so that recordings of several robot profiles can be put side by side.

The recorder writes through its own ``foxglove.Context``: two recorders at once (two evaluations
in one process) never see each other's channels, and nothing reaches the SDK's global context (a
live view's server). A recorder that was never given to ``run_episodes`` opens no file.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformChannel,
    GridChannel,
    PoseInFrameChannel,
    PosesInFrameChannel,
    RawImageChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPWriteOptions

from protocol.limits import MAX_IMAGE_BATCH_BYTES
from protocol.sim import ObserveSpec
from services.evaluate.metrics import spl_term
from services.record import channels as ch

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

DEFAULT_EPISODES = 5
"""episodes recorded when nobody says (``lmdpgn eval --record-episodes``)"""
RENDER_BATCH = 256
"""poses per render call at most for the images a planner did not see (and at most
``MAX_IMAGE_BATCH_BYTES`` of each kind)"""


def recording_name(workspace: str, planner: str, robot: str = "paper") -> str:
    """``<workspace>__<planner>[__<robot>].mcap``, the planner's ``:`` and other odd characters as ``_``."""
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", planner)
    return f"{workspace}__{slug}{'' if robot == 'paper' else '__' + robot}.mcap"


def robot_radius(info, robot: str = "paper") -> float:
    """The body radius (metres) of ``robot`` by the simulator's ``InfoReply``: its ``robots`` entry,
    else (a simulator that lists none) the paper robot's ``robot_radius_m``."""
    for r in getattr(info, "robots", None) or ():
        if r.name == robot:
            return float(r.radius_m)
    if robot != "paper":
        raise ValueError(f"robot {robot!r} is not one the simulator of {info.workspace!r} ships")
    return float(info.robot_radius_m)


class EpisodeRecorder:
    """One MCAP file of the first ``episodes`` episodes of one planner on one workspace.

    ``info``: the workspace's ``InfoReply`` with its grid (the map, the goal, the robots' radii).
    ``compress``: images as PNG (``CompressedImage``) instead of ``RawImage`` rgb8 (lossless either
    way; PNG is smaller and slower to write). Use it as a context manager, or ``close`` it.
    """

    def __init__(self, path: str | Path, info, episodes: int = DEFAULT_EPISODES, compress: bool = False):
        if info.grid is None:
            raise ValueError("the recorder needs the workspace's grid: InfoRequest(include_grid=True)")
        self.path = Path(path)
        self.info = info
        self.episodes = max(0, int(episodes))
        self.compress = compress
        self.steps: dict[int, int] = {}
        """steps recorded per episode index"""
        self._writer = None
        self._paths: dict[int, list] = {}
        self._pending: list[tuple] = []
        self.failed: str | None = None
        """why the file could not be opened (then nothing is recorded), or None"""
        self._opened = False

    # -- hooks of run_episodes ------------------------------------------------------------------

    def wants(self, index: int) -> bool:
        """Whether episode ``index`` (k of the seeded set) is recorded."""
        return index < self.episodes

    def begin(self, planner: str, seed: int, step_limit: int, robot: str = "paper",
              observe: ObserveSpec | None = None) -> ObserveSpec:
        """Open the file and write the map, the goal and the metadata; return what ``flush`` renders
        for the recorded steps: both images, at the planner's sizes where it sees them (64 and 51 else)."""
        self.planner, self.seed, self.step_limit, self.robot = planner, int(seed), int(step_limit), robot
        self.radius_m = robot_radius(self.info, robot)
        seen = observe or ObserveSpec()
        self.observe = ObserveSpec(fpv=True, fpv_size=seen.fpv_size, local_map=True, local_map_size=seen.local_map_size,
                                   noise=seen.noise)
        # held for the file's life: a Context that is collected closes its channels
        self._context = ctx = foxglove.Context()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # compression in this thread: the evaluator's machine runs the simulator and the planners too
            self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=ctx,
                                              writer_options=MCAPWriteOptions(compression_threads=0))
        except OSError as exc:  # a recording that cannot be written is logged, not an error: the scores are the answer
            log.warning("could not record to %s: %s", self.path, exc)
            self.failed = str(exc)
            self.episodes = 0
            return self.observe
        image = CompressedImageChannel if self.compress else RawImageChannel
        self._grid = GridChannel(ch.GRID_TOPIC, context=ctx)
        self._goal = SceneUpdateChannel(ch.GOAL_TOPIC, context=ctx)
        self._tf = FrameTransformChannel(ch.TF_TOPIC, context=ctx)
        self._pose = PoseInFrameChannel(ch.POSE_TOPIC, context=ctx)
        self._path = PosesInFrameChannel(ch.PATH_TOPIC, context=ctx)
        self._fpv = image(ch.FPV_TOPIC, context=ctx)
        self._local_map = image(ch.LOCAL_MAP_TOPIC, context=ctx)
        self._choice = SceneUpdateChannel(ch.CHOICE_TOPIC, context=ctx)
        self._decision = foxglove.Channel(ch.DECISION_TOPIC, schema=ch.CHOICE_SCHEMA, context=ctx)
        self._episode = foxglove.Channel(ch.EPISODE_TOPIC, schema=ch.EPISODE_SCHEMA, context=ctx)
        self._opened = True
        ws = self.info.workspace
        self._writer.write_metadata("lmdpgn", {
            "workspace": ws, "planner": planner, "robot": robot, "radius_m": f"{self.radius_m:g}", "seed": str(self.seed),
            "step_limit": str(self.step_limit), "step_period_s": f"{ch.STEP_PERIOD_S:g}", "episodes": str(self.episodes),
            "goal_radius_m": f"{float(self.info.goal_radius_m):g}",
        })
        self._grid.log(ch.grid_message(self.info, 0), log_time=0)
        self._goal.log(ch.goal_message(self.info, 0), log_time=0)
        log.info("recording the first %d episodes of %s on %s (robot %s) to %s", self.episodes, planner, ws, robot, self.path)
        return self.observe

    def step(self, index: int, state, action: int, next_pose, fpv: np.ndarray | None, local_map: np.ndarray | None,
             probs=None) -> None:
        """Step ``state.step`` of episode ``index``: where it was chosen (``state``: pose and safe
        mask), the images seen there (uint8 (H, W, 3) each; None: one the planner did not see, which
        ``flush`` renders), the ``action`` chosen with the planner's ``probs`` (13, or None) and
        ``next_pose``, where the step took the robot. Written at once when both images are given,
        else at the next ``flush``."""
        step = (index, state, int(action), next_pose, fpv, local_map, None if probs is None else np.array(probs, dtype=np.float64))
        if fpv is None or local_map is None:
            self._pending.append(step)
        else:
            self._write(*step)

    def flush(self, render) -> None:
        """Render the images the planner did not see at the poses of the steps waiting for them, in
        as few calls as fit a message, and write those steps. ``render(poses, observe)``: float64
        (N, 3) poses (x m, y m, psi deg, world frame) and what to render -> (fpv, local_map), uint8
        (N, S, S, 3) each or None where not asked (``sim/{ws}/render`` with the episodes' robot)."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        want_fpv = pending[0][4] is None
        want_map = pending[0][5] is None
        observe = self.observe.model_copy(update={"fpv": want_fpv, "local_map": want_map})
        per_pose = 3 * ((observe.fpv_size ** 2 if want_fpv else 0) + (observe.local_map_size ** 2 if want_map else 0))
        chunk = max(1, min(RENDER_BATCH, MAX_IMAGE_BATCH_BYTES // per_pose))
        for lo in range(0, len(pending), chunk):
            part = pending[lo:lo + chunk]
            poses = np.array([[s[1].pose.x, s[1].pose.y, s[1].pose.psi] for s in part], dtype=np.float64)
            fpv, local_map = render(poses, observe)
            for n, (index, state, action, next_pose, own_fpv, own_map, probs) in enumerate(part):
                self._write(index, state, action, next_pose, fpv[n] if want_fpv else own_fpv,
                            local_map[n] if want_map else own_map, probs)

    def _write(self, index: int, state, action: int, next_pose, fpv, local_map, probs) -> None:
        t = int(state.step)
        ns = ch.log_time_ns(index, t, self.step_limit)
        path = self._paths.setdefault(index, [state.pose])
        path.append(next_pose)
        tf, pose = ch.pose_messages(state.pose, ns)
        self._tf.log(tf, log_time=ns)
        self._pose.log(pose, log_time=ns)
        self._path.log(ch.path_message(path, ns), log_time=ns)
        if fpv is not None:
            self._fpv.log(ch.image_message(fpv, ns, compress=self.compress), log_time=ns)
        if local_map is not None:
            self._local_map.log(ch.image_message(local_map, ns, compress=self.compress), log_time=ns)
        self._choice.log(ch.choice_message(state.pose, action, ns=ns, next_pose=next_pose, radius_m=self.radius_m), log_time=ns)
        p = None if probs is None else probs.reshape(-1).tolist()
        self._decision.log(ch.choice_record(state.episode, t, action, state.safe, p), log_time=ns)
        self.steps[index] = self.steps.get(index, 0) + 1

    def end(self, index: int, record: dict) -> None:
        """Record episode ``index``'s outcome (one of ``run_episodes``' records), one period after its last step."""
        ns = ch.log_time_ns(index, int(record["steps"]), self.step_limit)
        spl = spl_term(bool(record["success"]), float(record["shortest_path_m"]), float(record["path_length_m"]))
        self._episode.log(ch.episode_record(record, index, self.seed, self.info.workspace, self.planner, self.robot,
                                            self.radius_m, spl), log_time=ns)

    @property
    def written(self) -> bool:
        """The file was opened (and, once closed, finished)."""
        return self._opened

    def close(self) -> None:
        """Finish the file (its summary and index); nothing if it was never opened. Steps still
        waiting for their images (a run that failed before its last ``flush``) are written without them."""
        if self._pending:
            log.warning("%s: %d recorded steps written without the images nobody rendered", self.path, len(self._pending))
            pending, self._pending = self._pending, []
            for step in pending:
                self._write(*step)
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self._context = None

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
