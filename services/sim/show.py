"""A picture for people: the map (goal, pose), the first-person view and the local map."""

from __future__ import annotations

import cv2
import numpy as np

from services.core import motion
from services.core.grid import FREE, OCCUPIED, Workspace
from services.sim import localmap, render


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


def draw_pose(img: np.ndarray, ws: Workspace, pose, scale: int, colour=(220, 30, 30)) -> None:
    x, y, psi = pose
    u, v = to_pixel(ws, x, y, scale)
    r = max(2, int(round(0.18 / ws.resolution * scale)))
    cv2.circle(img, (u, v), r, colour, -1, lineType=cv2.LINE_AA)
    tip = to_pixel(ws, x + 0.4 * np.cos(np.radians(psi)), y + 0.4 * np.sin(np.radians(psi)), scale)
    cv2.line(img, (u, v), tip, colour, max(1, scale // 2), lineType=cv2.LINE_AA)


def draw_goal(img: np.ndarray, ws: Workspace, scale: int) -> None:
    u, v = to_pixel(ws, ws.goal[0], ws.goal[1], scale)
    cv2.circle(img, (u, v), int(round(motion.SUCCESS_RADIUS_M / ws.resolution * scale)), (30, 200, 60), max(1, scale // 2), lineType=cv2.LINE_AA)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, img.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, text, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def show(ws: Workspace, pose, fpv_size: int = 224, scale: int | None = None) -> np.ndarray:
    """Map, first-person view and local map side by side (RGB)."""
    scale = scale or max(2, int(600 / max(ws.shape)))
    m = map_picture(ws, scale)
    draw_goal(m, ws, scale)
    draw_pose(m, ws, pose, scale)
    p = np.asarray(pose, dtype=np.float64)[None, :]
    fpv = render.render_fpv(ws, p, size=fpv_size)[0]
    lm = localmap.render_local_map(ws, p)[0]
    lm = cv2.resize(lm, (fpv_size, fpv_size), interpolation=cv2.INTER_NEAREST)
    h = max(m.shape[0], fpv_size)
    pad = lambda a: np.vstack([a, np.full((h - a.shape[0], a.shape[1], 3), 255, np.uint8)])  # noqa: E731
    gap = np.full((h + 22, 8, 3), 255, np.uint8)
    title = f"{ws.name}: pose ({pose[0]:.2f} m, {pose[1]:.2f} m, {pose[2]:.0f} deg)"
    return np.hstack([_label(pad(m), title), gap, _label(pad(fpv), "first-person view"), gap, _label(pad(lm), "local map (heading up)")])


def default_pose(ws: Workspace, seed: int = 0) -> np.ndarray:
    """A random start pose of the workspace (for pictures)."""
    from services.core import geodesic

    field = geodesic.distance_field(ws)
    return geodesic.StartSampler(ws, field).sample(1, np.random.default_rng(seed))[0]


def write_png(path: str, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
