"""Labelled data sets for the place classifiers, built through a render callable.

Nothing here imports the simulator: in production the lead wires ``render`` to the
simulator's batched render queryable (``lmdpgn/sim/{ws}/render``); benchmarks and tests wire it
in-process. Labels come from the sampled poses (offline training only, docs/design.md §3).

The render callable (:class:`RenderFn`)
---------------------------------------
``render(poses, kind, *, size, noise, seed) -> uint8 (N, size, size, 3)`` with ``poses`` float64
(N, 3) = (x m, y m, psi deg) world frame, ``kind`` "fpv" (first-person images) or
"local_map" (egocentric local maps, heading up, black = unknown), ``noise`` the simulator's
observation noise on/off (FpvNoise / LocalMapNoise) and ``seed`` the seed of that noise. It is
called with at most ``batch`` (256) poses at a time.

Caching
-------
Each set is an ``.npz`` under ``data_dir`` (default ``./data``), named by workspace, kind,
size, per_class, seed and noise (plus an optional ``tag``, e.g. a fingerprint of the
workspace's generator); it also records the place grid and is rebuilt when that differs.
Files are written atomically (temp file in the same folder, fsync, ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
from tqdm import tqdm

from services.core.atomic import write_atomic
from services.embedding.lmd import DEFAULT_REGION, CompassFn, ReferenceRegion, canonicalise
from services.embedding.places import FitsFn, PlaceGrid, sample_poses_per_class

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

RENDER_BATCH = 256
"""Poses per render request."""
HELD_OUT_SEED_OFFSET = 1_000_003
"""Held-out poses use ``seed + HELD_OUT_SEED_OFFSET``: disjoint draws from the training ones."""


class RenderFn(Protocol):
    def __call__(self, poses: np.ndarray, kind: str, *, size: int, noise: bool = False,
                 seed: int = 0) -> np.ndarray: ...


class PlaceData(NamedTuple):
    images: np.ndarray
    """uint8 (N, S, S, 3): FPV images, or canonical local maps."""
    labels: np.ndarray
    """int64 (N,): FPV class (0..599) or cell (0..49)."""
    poses: np.ndarray
    """float64 (N, 3): x m, y m, psi deg, world frame."""
    phi: np.ndarray
    """float64 (N,): the canonical rotation of each local map, degrees (zeros for FPV)."""
    empty: list[int]
    """Classes with no room for the robot (no samples)."""


def render_batched(render: RenderFn, poses: np.ndarray, kind: str, size: int, noise: bool, seed: int,
                   batch: int = RENDER_BATCH, desc: str = "render") -> np.ndarray:
    """Render ``poses`` in requests of ``batch``; the noise seed of batch b is derived from (seed, b)."""
    out = []
    n = len(poses)
    for b, lo in enumerate(tqdm(range(0, n, batch), desc=desc, unit="batch", leave=False,
                                disable=None, total=(n + batch - 1) // batch)):
        bseed = int(np.random.SeedSequence([seed, b]).generate_state(1)[0])
        imgs = np.asarray(render(poses[lo:lo + batch], kind, size=size, noise=noise, seed=bseed))
        if imgs.dtype != np.uint8 or imgs.shape != (min(batch, n - lo), size, size, 3):
            raise ValueError(f"render returned {imgs.dtype} {imgs.shape}, expected uint8 "
                             f"({min(batch, n - lo)}, {size}, {size}, 3)")
        out.append(imgs)
    return np.concatenate(out) if out else np.zeros((0, size, size, 3), np.uint8)


def _cache_path(data_dir, workspace: str, kind: str, size: int, per_class: int, seed: int, noise: bool,
                tag: str = "", extra: str = "") -> Path:
    name = f"{workspace}_{kind}_s{size}_pc{per_class}_seed{seed}_{'noise' if noise else 'clean'}"
    if tag:
        name += f"_{tag}"
    if extra:
        name += f"_{extra}"
    return Path(data_dir) / f"{name}.npz"


def region_key(region: ReferenceRegion) -> str:
    """A short stable hash of the reference-region settings (part of the LMD cache key)."""
    return hashlib.sha1(json.dumps(region.to_dict(), sort_keys=True).encode()).hexdigest()[:8]


def save_npz_atomic(path: Path, **arrays) -> None:
    """Write an ``.npz`` atomically: temp file in the same folder, fsync, ``os.replace``."""
    write_atomic(path, lambda f: np.savez(f, **arrays))


def _load_cached(path: Path, grid: PlaceGrid) -> PlaceData | None:
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            if not np.allclose(z["bbox"], np.asarray(grid.bbox)) or tuple(z["shape"]) != (grid.n_cols, grid.n_rows):
                log.info("cache %s is for another place grid: rebuilding", path)
                return None
            return PlaceData(z["images"], z["labels"], z["poses"], z["phi"], [int(v) for v in z["empty"]])
    except (OSError, KeyError, ValueError) as e:
        log.warning("cache %s unreadable (%s): rebuilding", path, e)
        return None


def _save(path: Path, grid: PlaceGrid, d: PlaceData) -> None:
    save_npz_atomic(path, images=d.images, labels=d.labels, poses=d.poses, phi=d.phi,
                    empty=np.asarray(d.empty, dtype=np.int64), bbox=np.asarray(grid.bbox),
                    shape=np.asarray([grid.n_cols, grid.n_rows]))


def build_fpv_dataset(render: RenderFn, grid: PlaceGrid, fits: FitsFn, per_class: int, seed: int,
                      image_size: int = 64, *, workspace: str, noise: bool = False,
                      data_dir: str | os.PathLike | None = "data", tag: str = "",
                      batch: int = RENDER_BATCH) -> PlaceData:
    """FPV images labelled with their place class (600): ``per_class`` poses per class.

    ``fits(x, y)`` says where the robot disk fits (see :mod:`places`); ``seed`` seeds the poses
    and the render noise. ``data_dir=None`` disables the cache.
    """
    path = _cache_path(data_dir or ".", workspace, "fpv", image_size, per_class, seed, noise, tag)
    if data_dir is not None and (hit := _load_cached(path, grid)) is not None:
        log.info("loaded %s (%d images)", path, len(hit.labels))
        return hit
    rng = np.random.default_rng(seed)
    s = sample_poses_per_class(fits, grid, per_class, rng, classes="fpv")
    imgs = render_batched(render, s.poses, "fpv", image_size, noise, seed, batch, desc=f"fpv {workspace}")
    d = PlaceData(imgs, s.labels, s.poses, np.zeros(len(s.labels)), s.empty)
    if data_dir is not None:
        _save(path, grid, d)
    return d


def build_lmd_dataset(render: RenderFn, grid: PlaceGrid, fits: FitsFn, per_class: int, seed: int,
                      map_size: int = 51, *, workspace: str, noise: bool = False,
                      region: ReferenceRegion = DEFAULT_REGION, compass: CompassFn | None = None,
                      compass_key: str = "", data_dir: str | os.PathLike | None = "data", tag: str = "",
                      batch: int = RENDER_BATCH) -> PlaceData:
    """Canonical local maps labelled with their cell (50): ``per_class`` poses per cell.

    Headings are uniform over [0, 360) (the class has no heading). Maps are canonicalised with
    ``region`` (:func:`lmd.canonicalise`; ``compass`` for a learned criterion); ``phi`` is
    returned alongside. The cache key holds a hash of the region settings and, with a compass,
    ``compass_key`` (:func:`services.embedding.compass.fingerprint`): maps canonicalised by one
    compass are never served to another.
    """
    if compass is not None and data_dir is not None and not compass_key:
        raise ValueError("a data set canonicalised by a compass is cached only under its compass_key")
    extra = region_key(region) + (f"_c{compass_key}" if compass is not None else "")
    path = _cache_path(data_dir or ".", workspace, "lmd", map_size, per_class, seed, noise, tag, extra)
    if data_dir is not None and (hit := _load_cached(path, grid)) is not None:
        log.info("loaded %s (%d maps)", path, len(hit.labels))
        return hit
    raw = build_raw_local_maps(render, grid, fits, per_class, seed, map_size, workspace=workspace, noise=noise,
                               batch=batch, desc=f"local maps {workspace}")
    phi, canon = canonicalise(raw.images, region, compass)
    d = raw._replace(images=canon, phi=phi)
    if data_dir is not None:
        _save(path, grid, d)
    return d


def build_raw_local_maps(render: RenderFn, grid: PlaceGrid, fits: FitsFn, per_class: int, seed: int,
                         map_size: int = 51, *, workspace: str, noise: bool = False,
                         batch: int = RENDER_BATCH, desc: str = "") -> PlaceData:
    """Egocentric local maps as rendered (not canonicalised, ``phi`` zeros), ``per_class`` poses per
    cell, headings uniform: what :func:`build_lmd_dataset` canonicalises, and the training maps of a
    learned frame (services/embedding/compass.py). Not cached (30,000 maps are 230 MB; the
    artefact that they train is kept instead)."""
    rng = np.random.default_rng(seed)
    s = sample_poses_per_class(fits, grid, per_class, rng, classes="lmd")
    raw = render_batched(render, s.poses, "local_map", map_size, noise, seed, batch, desc=desc or f"raw local maps {workspace}")
    return PlaceData(raw, s.labels, s.poses, np.zeros(len(s.labels)), s.empty)


def epoch_seed(seed: int, epoch: int) -> int:
    """The seed of the fresh training poses of ``epoch`` >= 1 (epoch 0 uses ``seed`` itself)."""
    return int(np.random.SeedSequence([seed, epoch, 0x5EED]).generate_state(1)[0])


def held_out_seed(seed: int) -> int:
    """The seed of the held-out (validation) poses that go with training seed ``seed``."""
    return seed + HELD_OUT_SEED_OFFSET
