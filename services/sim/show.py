"""A picture for people (``lmdpgn sim show``): the map with the goal and the robot, the
first-person view and the local map side by side, a scale bar under each map and a legend.

Markers keep a least size in pixels, so that the robot, its heading and the goal stay visible on
a large map drawn at 2 pixels per cell, and are outlined, so that they stay visible on any floor
colour. World frame: x right, y up (north up), psi degrees counter-clockwise from +x.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.core import motion
from services.core.grid import FREE, OCCUPIED, ROBOT_RADIUS_M, Workspace
from services.sim import localmap, render

ROBOT = (220, 30, 30)
GOAL = (20, 200, 60)
INK = (0, 0, 0)
PAPER = (255, 255, 255)
MIN_ROBOT_PX = 5
"""radius of the robot's disk on a map, pixels at least"""
MIN_ARROW_PX = 22
"""length of the heading arrow, pixels at least"""
MIN_GOAL_PX = 7
"""radius of the goal's ring, pixels at least"""
LOCAL_MAP_PX = 224
"""side of the local map panel, pixels"""


def map_picture(ws: Workspace, scale: int = 4) -> np.ndarray:
    """RGB picture of the workspace, north up: floor colours, walls, unknown black."""
    rgb = np.zeros(ws.shape + (3,), dtype=np.uint8)
    free = ws.occupancy == FREE
    rgb[free] = ws.floor_rgb[np.clip(ws.region[free], 0, len(ws.floor_rgb) - 1)]
    occ = ws.occupancy == OCCUPIED
    rgb[occ] = ws.wall_rgb[occ]
    rgb = np.flipud(rgb)
    return cv2.resize(rgb, (ws.shape[1] * scale, ws.shape[0] * scale), interpolation=cv2.INTER_NEAREST)


def to_pixel(ws: Workspace, x: float, y: float, scale: int) -> tuple[int, int]:
    """World metres -> (u, v) pixel of ``map_picture`` (v from the top)."""
    fr = (y - ws.origin[1]) / ws.resolution
    fc = (x - ws.origin[0]) / ws.resolution
    return int(round(fc * scale)), int(round((ws.shape[0] - fr) * scale))


def draw_robot(img: np.ndarray, centre: tuple[int, int], radius_px: float, heading_deg: float, screen_up: bool = False) -> None:
    """The robot's disk (at least ``MIN_ROBOT_PX``), a dot at its centre and an arrow along its
    heading (at least ``MIN_ARROW_PX``), outlined. ``heading_deg`` is counter-clockwise from the
    picture's +u axis (its y axis points down, hence the minus below); ``screen_up`` draws it up."""
    r = max(MIN_ROBOT_PX, int(round(radius_px)))
    length = max(MIN_ARROW_PX, int(round(2.5 * r)))
    a = np.radians(90.0 if screen_up else heading_deg)
    tip = (int(round(centre[0] + length * np.cos(a))), int(round(centre[1] - length * np.sin(a))))
    cv2.arrowedLine(img, centre, tip, PAPER, 5, cv2.LINE_AA, tipLength=0.35)
    cv2.arrowedLine(img, centre, tip, INK, 2, cv2.LINE_AA, tipLength=0.35)
    cv2.circle(img, centre, r + 1, PAPER, 2, cv2.LINE_AA)
    cv2.circle(img, centre, r, ROBOT, -1, cv2.LINE_AA)
    cv2.circle(img, centre, max(1, r // 3), PAPER, -1, cv2.LINE_AA)  # the centre, where position is measured


def draw_pose(img: np.ndarray, ws: Workspace, pose, scale: int) -> None:
    x, y, psi = pose
    draw_robot(img, to_pixel(ws, x, y, scale), ROBOT_RADIUS_M / ws.resolution * scale, psi)


def draw_goal(img: np.ndarray, ws: Workspace, scale: int) -> None:
    """The success disk's rim (0.25 m, at least ``MIN_GOAL_PX``) and a cross at the goal point."""
    u, v = to_pixel(ws, ws.goal[0], ws.goal[1], scale)
    r = max(MIN_GOAL_PX, int(round(motion.SUCCESS_RADIUS_M / ws.resolution * scale)))
    cv2.circle(img, (u, v), r, INK, 4, cv2.LINE_AA)
    cv2.circle(img, (u, v), r, GOAL, 2, cv2.LINE_AA)
    k = max(3, r // 2)
    for d in ((k, k), (k, -k)):
        cv2.line(img, (u - d[0], v - d[1]), (u + d[0], v + d[1]), GOAL, 2, cv2.LINE_AA)


def scale_bar_m(metres_per_px: float, target_px: int = 100) -> float:
    """A round length (1, 2 or 5 times a power of ten metres) near ``target_px`` pixels."""
    want = target_px * metres_per_px
    base = 10.0 ** np.floor(np.log10(want))
    return float(min((k * base for k in (1, 2, 5, 10)), key=lambda m: abs(m - want)))


def draw_scale_bar(img: np.ndarray, metres_per_px: float, target_px: int = 100) -> None:
    """A scale bar at the bottom left, on a white box, labelled in metres."""
    m = scale_bar_m(metres_per_px, min(target_px, img.shape[1] // 3))
    n = int(round(m / metres_per_px))
    label = f"{m:g} m"
    (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    x0, y1 = 6, img.shape[0] - 6
    cv2.rectangle(img, (x0 - 4, y1 - th - 14), (x0 + max(n, tw) + 4, y1 + 3), PAPER, -1)
    cv2.line(img, (x0, y1 - 2), (x0 + n, y1 - 2), INK, 2)
    for u in (x0, x0 + n):
        cv2.line(img, (u, y1 - 6), (u, y1 + 1), INK, 1)
    cv2.putText(img, label, (x0, y1 - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.4, INK, 1, cv2.LINE_AA)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, img.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, text, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def legend(width: int) -> np.ndarray:
    """A strip that says what the marks and colours mean."""
    h = 30
    img = np.full((h, width, 3), 255, np.uint8)
    y = h // 2
    x = 10

    def text(s: str) -> None:
        nonlocal x
        cv2.putText(img, s, (x, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42, INK, 1, cv2.LINE_AA)
        x += cv2.getTextSize(s, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)[0][0] + 22

    draw_robot(img, (x + 6, y + 4), MIN_ROBOT_PX, 0.0)
    x += 36
    text("robot: centre and heading")
    cv2.circle(img, (x + 7, y), MIN_GOAL_PX, INK, 4, cv2.LINE_AA)
    cv2.circle(img, (x + 7, y), MIN_GOAL_PX, GOAL, 2, cv2.LINE_AA)
    x += 22
    text(f"goal: success within {motion.SUCCESS_RADIUS_M:g} m")
    for colour, what in (((150, 150, 150), "walls (own colours)"), ((0, 0, 0), "unknown"),
                         ((200, 180, 140), "floor: a colour per room")):
        cv2.rectangle(img, (x, y - 6), (x + 12, y + 6), colour, -1)
        cv2.rectangle(img, (x, y - 6), (x + 12, y + 6), INK, 1)
        x += 18
        text(what)
    return img


def show(ws: Workspace, pose, fpv_size: int = 224, scale: int | None = None) -> np.ndarray:
    """Map, first-person view and local map side by side (RGB), with scale bars and a legend."""
    scale = scale or max(2, int(600 / max(ws.shape)))
    m = map_picture(ws, scale)
    draw_goal(m, ws, scale)
    draw_pose(m, ws, pose, scale)
    draw_scale_bar(m, ws.resolution / scale)
    p = np.asarray(pose, dtype=np.float64)[None, :]
    fpv = render.render_fpv(ws, p, size=fpv_size)[0]
    raw = localmap.render_local_map(ws, p)[0]
    lm = cv2.resize(raw, (LOCAL_MAP_PX, LOCAL_MAP_PX), interpolation=cv2.INTER_NEAREST)
    px_m = localmap.pixel_pitch_m(raw.shape[0]) * raw.shape[0] / LOCAL_MAP_PX  # metres per panel pixel
    c = LOCAL_MAP_PX // 2
    draw_robot(lm, (c, c), ROBOT_RADIUS_M / px_m, 0.0, screen_up=True)
    draw_scale_bar(lm, px_m, 60)
    h = max(m.shape[0], fpv_size, LOCAL_MAP_PX)
    pad = lambda a: np.vstack([a, np.full((h - a.shape[0], a.shape[1], 3), 255, np.uint8)])  # noqa: E731
    gap = np.full((h + 22, 8, 3), 255, np.uint8)
    title = f"{ws.name}: pose ({pose[0]:.2f} m, {pose[1]:.2f} m, {pose[2]:.0f} deg), north up"
    top = np.hstack([_label(pad(m), title), gap, _label(pad(fpv), "first-person view"), gap,
                     _label(pad(lm), f"local map: {localmap.RADIUS_M:g} m, heading up")])
    return np.vstack([top, legend(top.shape[1])])


def pose_problem(ws: Workspace, pose) -> str | None:
    """Why the robot cannot stand at ``pose`` (x m, y m, psi deg), or None when it can."""
    x, y, _ = (float(v) for v in pose)
    x0, y0 = ws.origin
    x1, y1 = x0 + ws.shape[1] * ws.resolution, y0 + ws.shape[0] * ws.resolution
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        return f"({x:g}, {y:g}) is outside {ws.name!r}, which spans x {x0:g}..{x1:g} m and y {y0:g}..{y1:g} m"
    if not bool(motion.disk_fits(ws, np.array([x]), np.array([y]))[0]):
        return (f"the robot (radius {ROBOT_RADIUS_M:g} m) does not fit at ({x:g}, {y:g}) in {ws.name!r}: that is in a wall "
                "or too close to one")
    return None


def default_pose(ws: Workspace, seed: int = 0) -> np.ndarray:
    """A random start pose of the workspace (for pictures)."""
    from services.core import geodesic

    field = geodesic.distance_field(ws)
    return geodesic.StartSampler(ws, field).sample(1, np.random.default_rng(seed))[0]


def write_png(path: str, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
