"""Small synthetic workspaces for unit tests (no world generator needed).

``from_ascii`` reads a picture with north up (the first line is the highest y):
``#`` occupied, ``?`` unknown, ``.`` free, ``G`` free with the goal at its centre.
Each character is ``scale`` x ``scale`` grid cells of 0.1 m.

``write_workspace`` writes a workspace file and its ROS map to a folder, as a person gives one;
``rewrite_yaml`` edits such a file.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from services.core.grid import FREE, OCCUPIED, UNKNOWN, Workspace, cell_to_world


def make_workspace(occupancy: np.ndarray, goal: tuple[float, float], name: str = "synthetic",
                   origin: tuple[float, float] = (0.0, 0.0),
                   start_distance: tuple[float, float] = (1.0, 8.0)) -> Workspace:
    occ = np.asarray(occupancy, dtype=np.uint8)
    h, w = occ.shape
    region = np.where(occ == FREE, 0, -1).astype(np.int16)
    return Workspace(
        name=name,
        occupancy=occ,
        region=region,
        floor_rgb=np.array([[200, 180, 150]], dtype=np.uint8),
        ceiling_rgb=np.array([[240, 240, 240]], dtype=np.uint8),
        wall_rgb=np.full((h, w, 3), 128, dtype=np.uint8),
        goal=goal,
        start_distance=start_distance,
        origin=origin,
        source="tests.unit.worlds",
    )


def from_ascii(picture: str, scale: int = 1, name: str = "ascii", origin=(0.0, 0.0),
               start_distance=(1.0, 8.0)) -> Workspace:
    lines = [ln for ln in picture.strip("\n").splitlines() if ln.strip()]
    width = max(len(ln) for ln in lines)
    chars = np.array([list(ln.ljust(width, "#")) for ln in lines])[::-1]  # row 0 = lowest y
    occ = np.full(chars.shape, OCCUPIED, dtype=np.uint8)
    occ[(chars == ".") | (chars == "G")] = FREE
    occ[chars == "?"] = UNKNOWN
    occ = np.kron(occ, np.ones((scale, scale), dtype=np.uint8))
    gr, gc = np.argwhere(chars == "G")[0] if (chars == "G").any() else np.argwhere(chars == ".")[0]
    probe = make_workspace(occ, (0.0, 0.0), name, origin)
    gx, gy = cell_to_world(probe, gr * scale + (scale - 1) / 2.0, gc * scale + (scale - 1) / 2.0)
    return make_workspace(occ, (float(gx), float(gy)), name, origin, start_distance)


def rooms_world(name: str = "rooms") -> Workspace:
    """A 10 m x 8 m flat: four rooms and a corridor, 0.1 m walls, 0.8-1.0 m doors, furniture.

    The goal sits in the top-right room; starts 1-8 m away cross one to three doors.
    """
    h, w = 80, 100
    occ = np.zeros((h, w), dtype=np.uint8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = OCCUPIED
    occ[:, 40] = OCCUPIED          # west/east split (x = 4.0 m)
    occ[40, :] = OCCUPIED          # south/north split (y = 4.0 m)
    occ[:, 70] = OCCUPIED          # corridor / east rooms (x = 7.0 m)
    # doors
    occ[15:25, 40] = FREE          # SW <-> SE, 1.0 m
    occ[40, 10:19] = FREE          # SW <-> NW, 0.9 m
    occ[55:63, 70] = FREE          # NE(mid) <-> east-north, 0.8 m
    occ[40, 50:60] = FREE          # SE <-> NE(mid), 1.0 m
    occ[20:28, 70] = FREE          # SE <-> east-south, 0.8 m
    occ[40, 80:90] = FREE          # east-south <-> east-north, 1.0 m
    # furniture
    occ[60:66, 15:25] = OCCUPIED   # table in NW
    occ[8:12, 50:62] = OCCUPIED    # sofa in SE
    occ[50:53, 45:48] = OCCUPIED   # box in NE(mid)
    occ[70:79, 90:99] = OCCUPIED   # wardrobe in the goal room corner
    occ[30:33, 5:8] = UNKNOWN      # an unmapped patch
    return make_workspace(occ, (8.55, 6.05), name)


def write_workspace(folder: Path, resolution="0.05", start_distance="[0.5, 1.5]", goal="[1.5, 1.5]",
                    image: bytes | None = None) -> Path:
    """A 3 m x 3 m walled room as a ROS map (PGM, 0.05 m) and its workspace file; returns the latter."""
    folder.mkdir(parents=True, exist_ok=True)
    if image is None:
        px = np.full((60, 60), 254, np.uint8)
        px[:2, :], px[-2:, :], px[:, :2], px[:, -2:] = 0, 0, 0, 0
        _, buf = cv2.imencode(".pgm", px)
        image = buf.tobytes()
    (folder / "room.pgm").write_bytes(image)
    (folder / "map.yaml").write_text(f"image: room.pgm\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\n"
                                     "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    path = folder / "room.yaml"
    path.write_text(f"map: map.yaml\ngoal: {goal}\nstart_distance: {start_distance}\n")
    return path


def rewrite_yaml(path: Path, change) -> None:
    """Rewrite a YAML file through ``change(doc)`` (a dict it may edit in place)."""
    doc = yaml.safe_load(path.read_text())
    change(doc)
    path.write_text(yaml.safe_dump(doc))
