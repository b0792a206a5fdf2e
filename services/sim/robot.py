"""Robot profiles: a body, a camera and a local-map sensor, by name (docs/design.md §13).

- ``robot_names()``: the shipped profiles (``services/sim/robots/*.yaml``), ``DEFAULT_ROBOT``
  first, then the others by name.
- ``load_robot(name_or_path)``: a shipped name or the path of a robot yaml. Loads are cached per
  resolved path, so every caller in a process shares one (frozen) ``RobotProfile``.

Robot yaml (a profile's name is its file's stem; every section but ``description`` may be left
out, and then is the paper's robot's)::

    description: the paper's robot              # one line
    body: {radius_m: 0.18}                      # the bumper's disk, metres, 0.05..1.0
    motion: {kind: turn_then_move}              # or {kind: holonomic, tick_m: 0.25}
                                                # or {kind: diff_drive, rate_hz: 10, max_v_mps: 0.5, max_omega_radps: 1.5}
    camera: {height_m: 0.9, hfov_deg: 90}       # metres above the floor (0 < h < 2.5), degrees (10..170)
    local_map: {fov_deg: 360, range_m: 2.7}     # degrees (10..360), metres (0.5..10); optional
                                                # resolution_m (0.02..0.2 m per pixel) and size (8..512 pixels), both or neither
    slam_noise: false                           # or true (LocalMapNoise's defaults) or a mapping of its fields
    rolling_map: false                          # true: its local map keeps what its sensor saw this episode

Whatever is wrong in a file is one sentence naming the file and the field (``RobotError``, a
ValueError), e.g. ``robot file services/sim/robots/x.yaml: camera.height_m must be a number with
0 < height_m < 2.5 m, got 3``. A body too small or too slow to make sense of the 0.5 m subgoal is
allowed as long as its numbers are in range: the ranges guard against typos, not against designs.
"""

from __future__ import annotations

import difflib
import math
import os
import threading
from dataclasses import dataclass, fields
from pathlib import Path

from protocol.actions import STEP_M
from services.core.body import MOTIONS, Body
from services.sim import maps
from services.sim.localmap import LocalMapSensor
from services.sim.noise import LocalMapNoise
from services.sim.render import CAMERA_HEIGHT_M, HFOV_DEG, WALL_HEIGHT_M

ROBOT_DIR = Path(__file__).resolve().parent / "robots"
"""Shipped robot profiles, one ``<name>.yaml`` each."""
DEFAULT_ROBOT = "paper"
"""The paper's robot: ``Body()``, the camera of ``services.sim.render``, ``LocalMapSensor()``, no noise."""


class RobotError(ValueError):
    """A robot name that names none, or a robot file that cannot be loaded: one sentence naming the
    file (as given, never the absolute path of a server's files) and the field."""


# ---- the ranges of every number, (lo, hi, lo_open, hi_open, unit, whole) ----

_LIMITS: dict[str, tuple[float, float | None, bool, bool, str, bool]] = {
    "body.radius_m": (0.05, 1.0, False, False, "m", False),
    # a tick longer than the 0.5 m subgoal is the subgoal in one tick
    "motion.tick_m": (0.0, STEP_M, True, False, "m", False),
    "motion.rate_hz": (0.0, None, True, False, "Hz", False),
    "motion.max_v_mps": (0.0, None, True, False, "m/s", False),
    "motion.max_omega_radps": (0.0, None, True, False, "rad/s", False),
    # at the walls' height the camera would look along the ceiling
    "camera.height_m": (0.0, WALL_HEIGHT_M, True, True, "m", False),
    "camera.hfov_deg": (10.0, 170.0, False, False, "deg", False),
    "local_map.fov_deg": (10.0, 360.0, False, False, "deg", False),
    "local_map.range_m": (0.5, 10.0, False, False, "m", False),
    "local_map.resolution_m": (0.02, 0.2, False, False, "m per pixel", False),
    "local_map.size": (8, 512, False, False, "pixels", True),
    "slam_noise.pose_jitter_deg": (0.0, None, False, False, "deg", False),
    "slam_noise.pose_jitter_m": (0.0, None, False, False, "m", False),
    "slam_noise.dropout": (0.0, 1.0, False, True, "", False),
}


def _wanted(field: str) -> str:
    """What ``field`` must be, as a message says it: "a number in 0.05..1 m"."""
    lo, hi, lo_open, hi_open, unit, whole = _LIMITS[field]
    kind = "a whole number" if whole else "a number"
    key = field.split(".")[-1]
    unit = f" {unit}" if unit else ""
    if hi is None:
        return f"{kind} {'>' if lo_open else '>='} {lo:g}{unit}"
    if not (lo_open or hi_open):
        return f"{kind} in {lo:g}..{hi:g}{unit}"
    return f"{kind} with {lo:g} {'<' if lo_open else '<='} {key} {'<' if hi_open else '<='} {hi:g}{unit}"


def _problem(field: str, value) -> str | None:
    """Why ``value`` cannot be ``field`` (one clause), or None when it can."""
    lo, hi, lo_open, hi_open, _unit, whole = _LIMITS[field]
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (not whole or isinstance(value, int))
    ok = ok and (value > lo if lo_open else value >= lo)
    ok = ok and (hi is None or (value < hi if hi_open else value <= hi))
    return None if ok else f"{field} must be {_wanted(field)}, got {value!r}"


@dataclass(frozen=True)
class Camera:
    """The first-person camera: a pinhole looking along the heading, no roll or pitch."""

    height_m: float = CAMERA_HEIGHT_M
    """the optical centre above the floor, metres (0 < height_m < 2.5, the walls' height)"""
    hfov_deg: float = HFOV_DEG
    """horizontal field of view, degrees (10..170)"""

    def __post_init__(self):
        for name in ("height_m", "hfov_deg"):
            problem = _problem(f"camera.{name}", getattr(self, name))
            if problem:
                raise ValueError(problem)


@dataclass(frozen=True)
class RobotProfile:
    """A robot: its body (disk and motion), camera, local-map sensor and SLAM error."""

    name: str
    """the file's stem"""
    description: str
    """one line, for people"""
    body: Body
    camera: Camera
    local_map: LocalMapSensor
    slam_noise: LocalMapNoise | None
    """None: local maps are exact"""
    rolling_map: bool = False
    """its local map is a rolling map of everything its sensor saw during the episode (as a ROS local
    costmap keeps its marks), drawn around its pose: services/sim/rolling.py"""

    def summary(self) -> str:
        """One line: radius, motion, camera, local map (and SLAM noise if any), as `lmdpgn sim robots` prints it."""
        b = self.body
        if b.motion == "holonomic":
            motion = f"holonomic {b.tick_m:g} m/tick"
        elif b.motion == "diff_drive":
            motion = f"diff_drive {b.rate_hz:g} Hz v<={b.max_v_mps:g} m/s w<={b.max_omega_radps:g} rad/s"
        else:
            motion = b.motion
        lm = self.local_map
        local = f"local map {lm.fov_deg:g} deg {lm.range_m:g} m"
        if lm.size is not None:
            local += f" {lm.size} px at {lm.resolution_m:g} m"
        parts = [f"radius {b.radius_m:.2f} m", motion, f"camera {self.camera.height_m:g} m {self.camera.hfov_deg:g} deg",
                 local]
        if self.slam_noise is not None:
            n = self.slam_noise
            parts.append(f"slam noise +-{n.pose_jitter_deg:g} deg +-{n.pose_jitter_m:g} m dropout {n.dropout:g}")
        if self.rolling_map:
            parts.append("rolling map")
        return ", ".join(parts)


# ---- reading a file ----

_KEYS = ("description", "body", "motion", "camera", "local_map", "slam_noise", "rolling_map")
_MOTION_KEYS = {"turn_then_move": (), "holonomic": ("tick_m",), "diff_drive": ("rate_hz", "max_v_mps", "max_omega_radps")}
_SECTION_KEYS = {
    "body": ("radius_m",),
    "camera": ("height_m", "hfov_deg"),
    "local_map": ("fov_deg", "range_m", "resolution_m", "size"),
    "slam_noise": tuple(f.name for f in fields(LocalMapNoise)),
}


class _File:
    """One robot file being read: every problem becomes ``RobotError`` naming it as given."""

    def __init__(self, given: str | os.PathLike):
        self.shown = maps.shown(given)

    def fail(self, problem: str) -> RobotError:
        return RobotError(f"robot file {self.shown}: {problem}")

    def section(self, doc: dict, name: str, known: tuple[str, ...]) -> dict:
        """``doc[name]`` (a mapping of known keys; ``{}`` when absent), its numbers checked."""
        value = doc.get(name, {})
        if not isinstance(value, dict):
            raise self.fail(f"{name} must be a mapping of {', '.join(known)}, got {value!r}")
        unknown = sorted(str(k) for k in value if k not in known)
        if unknown:
            raise self.fail(f"unknown key(s) {', '.join(f'{name}.{k}' for k in unknown)}; known: "
                            f"{', '.join(f'{name}.{k}' for k in known) or 'none'}")
        out = {}
        for key, v in value.items():
            v = _as_number(v)
            problem = _problem(f"{name}.{key}", v)
            if problem:
                raise self.fail(problem)
            out[key] = float(v) if not _LIMITS[f"{name}.{key}"][5] else v
        return out


def _as_number(value):
    """PyYAML reads 1e-2 (no dot) as a string; yaml-cpp, as ROS, as a number (as maps._number)."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _checked_name(stem: str, f: _File) -> str:
    """The profile's name, the file's stem, if it can go into a key and a file name."""
    from protocol import keys

    try:
        return keys.check_param("robot", stem)
    except ValueError:
        raise f.fail(f"its file name's stem {stem!r} cannot name a robot: use 1-64 letters, digits, '_', '.' "
                     "or '-' (no spaces)") from None


def load_robot_file(path: str | os.PathLike) -> RobotProfile:
    """Load a robot yaml (see the module docstring); not cached. Raises ``RobotError``."""
    f = _File(path)
    try:
        doc = maps._yaml_file(path, "robot file")
    except maps.MapError as exc:
        raise RobotError(str(exc)) from None
    if not isinstance(doc, dict):
        raise RobotError(f"robot file {f.shown} is not a YAML mapping of {', '.join(_KEYS)}")
    unknown = sorted(str(k) for k in doc if k not in _KEYS)
    if unknown:
        hint = " (a profile's name is its file's stem)" if "name" in unknown else ""
        raise f.fail(f"unknown key(s) {', '.join(unknown)}{hint}; known: {', '.join(_KEYS)}")
    name = _checked_name(Path(path).stem, f)
    desc = doc.get("description")
    if not isinstance(desc, str) or not desc.strip() or "\n" in desc.strip():
        raise f.fail(f"description must be one line of text, got {desc!r}")

    body = f.section(doc, "body", _SECTION_KEYS["body"])
    motion_doc = doc.get("motion", {})
    if not isinstance(motion_doc, dict):
        raise f.fail(f"motion must be a mapping with kind {', '.join(MOTIONS)}, got {motion_doc!r}")
    kind = motion_doc.get("kind", "turn_then_move")
    if kind not in MOTIONS:
        raise f.fail(f"motion.kind must be one of {', '.join(MOTIONS)}, got {kind!r}")
    known = _MOTION_KEYS[kind]
    unknown = sorted(str(k) for k in motion_doc if k != "kind" and k not in known)
    if unknown:
        raise f.fail(f"unknown key(s) {', '.join(f'motion.{k}' for k in unknown)} for motion.kind {kind}; known: "
                     f"{', '.join(f'motion.{k}' for k in ('kind', *known))}")
    motion = f.section({"motion": {k: v for k, v in motion_doc.items() if k != "kind"}}, "motion", known)
    try:
        body_ = Body(**body, motion=kind, **motion)
    except ValueError as exc:  # what Body checks beyond the ranges: a diff-drive tick too long for the bumper
        fields_ = "motion.max_v_mps and motion.rate_hz" if kind == "diff_drive" else "body and motion"
        raise f.fail(f"{fields_} do not go together: {exc}") from None

    camera = Camera(**f.section(doc, "camera", _SECTION_KEYS["camera"]))
    local = f.section(doc, "local_map", _SECTION_KEYS["local_map"])
    if ("resolution_m" in local) != ("size" in local):
        raise f.fail("local_map.resolution_m and local_map.size go together: give both or neither")
    try:
        local_map = LocalMapSensor(**local)
    except ValueError as exc:
        raise f.fail(f"local_map: {exc}") from None

    noise_doc = doc.get("slam_noise", False)
    if isinstance(noise_doc, bool):
        slam_noise = LocalMapNoise() if noise_doc else None
    elif isinstance(noise_doc, dict):
        slam_noise = LocalMapNoise(**f.section(doc, "slam_noise", _SECTION_KEYS["slam_noise"]))
    else:
        raise f.fail(f"slam_noise must be true, false or a mapping of {', '.join(_SECTION_KEYS['slam_noise'])}, "
                     f"got {noise_doc!r}")
    rolling = doc.get("rolling_map", False)
    if not isinstance(rolling, bool):
        raise f.fail(f"rolling_map must be true or false, got {rolling!r}")
    return RobotProfile(name=name, description=desc.strip(), body=body_, camera=camera, local_map=local_map,
                        slam_noise=slam_noise, rolling_map=rolling)


# ---- by name ----

_CACHE: dict[str, RobotProfile] = {}
_LOCK = threading.Lock()


def shipped_name(text: str) -> str:
    """``text`` when it names a shipped profile; else ``RobotError``, one sentence listing them."""
    names = robot_names()
    if text not in names:
        raise RobotError(f"{text!r} is not a shipped robot profile: {', '.join(names)} (`lmdpgn sim robots`)")
    return text


def robot_names() -> list[str]:
    """The shipped profiles' names, ``DEFAULT_ROBOT`` first, then the others by name."""
    names = sorted(p.stem for p in ROBOT_DIR.glob("*.yaml"))
    return sorted(names, key=lambda n: n != DEFAULT_ROBOT)


def load_robot(name_or_path: str) -> RobotProfile:
    """A robot by shipped name or path to a robot yaml (cached per resolved path).

    Raises ``RobotError`` (a ValueError) naming the shipped robots when ``name_or_path`` is
    neither, and saying what is wrong with a file that is one.
    """
    key = str(name_or_path)
    shipped = ROBOT_DIR / f"{key}.yaml"
    if "/" not in key and os.sep not in key and shipped.is_file():
        path: str | Path = shipped
    elif key.endswith((".yaml", ".yml")):
        path = key
    else:
        close = difflib.get_close_matches(key, robot_names(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RobotError(f"unknown robot {key!r}{hint}; known robots: {', '.join(robot_names())} "
                         "(or the path of a robot .yaml)")
    resolved = str(Path(path).resolve())
    hit = _CACHE.get(resolved)
    if hit is None:
        hit = load_robot_file(path)
        with _LOCK:
            hit = _CACHE.setdefault(resolved, hit)
    return hit
