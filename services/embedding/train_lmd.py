"""Train the local-map place classifier (cells x 12 frame bins; docs/design.md §4), CleanRL style.

``train(config, render, grid, fits) -> metrics``: pick the cells (:func:`lmd_grid`: the paper's
10 x 5, each cut in up to 2 x 2 where a side exceeds 1.25 m), sample ``per_class`` poses in each
cell (headings uniform), render their local maps through ``render`` (see :mod:`dataset`),
canonicalise them (:mod:`lmd`, the reference region below), train the CNN on the canonical
maps with cross-entropy, score a held-out set drawn with another seed, save the artefact.
Metrics: ``lmd_top1`` (the classes, held out), ``lmd_cell_top1`` (their cells) and
``train_seconds`` (data and training). Measured accuracy and time: docs/decisions.md.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import torch

from services.embedding import compass, nets
from services.embedding.artefacts import artefact_path, save_artefact
from services.embedding.dataset import (
    PlaceData,
    RenderFn,
    build_lmd_dataset,
    build_raw_local_maps,
    epoch_seed,
    held_out_seed,
)
from services.embedding.lmd import DEFAULT_REGION, LEARNED_CRITERIA, ReferenceRegion
from services.embedding.places import FitsFn, PlaceGrid

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace to train on (its name keys the data cache and the artefact)"""
    seed: int = 0
    """seed of the training poses, the render noise, the batch order and the weight init"""
    epochs: int = 15
    """passes over the training data (with ``fresh_epochs``, each over a newly drawn set)"""
    batch_size: int = 128
    """local maps per gradient step"""
    lr: float = 3e-3
    """peak learning rate of AdamW's one-cycle schedule"""
    weight_decay: float = 1e-4
    """AdamW weight decay"""
    backbone: str = "small"
    """"small" (CPU default) or "vgg16" (the paper profile)"""
    map_size: int = 51
    """side of the square local maps, pixels (51 = 0.1 m per pixel over the 2.5 m radius)"""
    per_class: int = 100
    """training local maps per cell and epoch, headings uniform over 360 degrees"""
    fresh_epochs: bool = False
    """draw, render and canonicalise new training poses every epoch instead of reusing one set"""
    width: int = 32
    """channels of the small CNN's first stage (later stages 2x, 4x, 8x)"""
    val_per_class: int = 20
    """held-out local maps per cell, drawn with another seed"""
    data_dir: str = "data"
    """folder of the cached data sets (.npz)"""
    noise: bool = False
    """render the training maps with the simulator's SLAM noise (pose jitter, dropout)"""
    augment: bool = True
    """random small rotation (+-5 deg), shift (+-1 px) and 5 % pixel dropout on every batch of
    canonical maps (the SLAM noise model), for robustness to noisy maps (docs/decisions.md)"""
    sector_deg: float = DEFAULT_REGION.sector_deg
    """reference region: width of the forward sector of the canonical map, degrees"""
    r_min: float = DEFAULT_REGION.r_min
    """reference region: inner radius, fraction of the map's radius"""
    r_max: float = DEFAULT_REGION.r_max
    """reference region: outer radius, fraction of the map's radius"""
    step_deg: float = DEFAULT_REGION.step_deg
    """spacing of the candidate canonical rotations, degrees"""
    smooth_deg: float = DEFAULT_REGION.smooth_deg
    """half-width of the smoothing of the entropy over angle, degrees"""
    criterion: Literal["entropy", "walls_entropy", "walls_dipole", "walls_compass"] = "entropy"
    """how the canonical frame is chosen: "entropy" (the paper's) or, on the wall axes,
    "walls_entropy", "walls_dipole" or "walls_compass" (services/embedding/lmd.py);
    "walls_compass" first trains the compass on raw local maps and stores it in the artefact (not the
    default: it holds only where walls are square; docs/decisions.md)"""
    compass_maps: int = 30_000
    """walls_compass: local maps that train the compass, compass_maps / cells in every cell with
    room for the robot, at uniform positions and headings of a seed of their own"""
    compass_epochs: int = 10
    """walls_compass: passes of the compass over its maps"""
    cell_max_m: float = 1.25
    """the longest side an LMD cell may have, metres: each side of the paper's 10 x 5 cells (which
    the FPV classes keep, docs/design.md §3) is cut into the fewest equal parts, at most
    ``max_split``, that bring it to this or below, so the cells follow the building (half the
    local map's 2.5 m radius: a descriptor that changes within the last metres before the goal;
    docs/decisions.md); 0 keeps the paper's cells. The grid is recorded in the artefact"""
    max_split: int = 2
    """the most parts one side of a paper cell is cut into (2: at most 200 cells, 2,400 classes,
    four times the training maps of the paper's grid)"""
    grid_long: int = 0
    """place cells along the longer side of the free-space box, with ``grid_short``: this layout
    instead of the one ``cell_max_m`` picks; 0 (default): picked by ``cell_max_m``"""
    grid_short: int = 0
    """place cells along the shorter side (see grid_long)"""
    frame_bins: int = 12
    """classes per cell by the world direction of the canonical axis (psi + phi), in bins of
    360/frame_bins degrees: class = cell * frame_bins + bin, labelled from the training poses; 1 is the paper's (a class is a cell;
    why 12: docs/decisions.md)"""
    rre_k: int = 20
    """default top-K of the reciprocal-rank embedding, stored in the artefact (docs/decisions.md)"""
    threads: int = 2
    """torch CPU threads"""
    tag: str = ""
    """extra key of the data cache (e.g. a fingerprint of the workspace generator)"""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "seed": (0, 2**63 - 1), "epochs": (1, 10_000), "batch_size": (1, 4096), "lr": (1e-8, 1), "weight_decay": (0, 1),
        "map_size": (11, 255), "per_class": (1, 10_000), "width": (1, 1024), "val_per_class": (1, 10_000),
        "sector_deg": (1, 360), "r_min": (0, 1), "r_max": (0, 1), "step_deg": (0.1, 90), "smooth_deg": (0, 180),
        "cell_max_m": (0, 100), "max_split": (1, 10), "grid_long": (0, 100), "grid_short": (0, 100),
        "frame_bins": (1, 36), "rre_k": (1, 4096), "threads": (1, 256),
        "compass_maps": (10, 1_000_000), "compass_epochs": (1, 1000)}
    """the range of each number on the command line (services/core/configs.py)"""

    @property
    def models_dir(self) -> str:
        """where the artefact goes, ``{data_dir}/models/{workspace}/lmd.pt``: the folder the
        embedding service reads (``lmdpgn serve embedding --data-dir``)"""
        return f"{self.data_dir}/models"

    @property
    def region(self) -> ReferenceRegion:
        return ReferenceRegion(sector_deg=self.sector_deg, r_min=self.r_min, r_max=self.r_max,
                               step_deg=self.step_deg, smooth_deg=self.smooth_deg, tol=DEFAULT_REGION.tol,
                               criterion=self.criterion)


def lmd_grid(config: Config, grid: PlaceGrid) -> PlaceGrid:
    """The LMD cells over ``grid``'s bbox (``grid``: the 10 x 5 layout shared with the FPV classes).

    ``grid_long x grid_short`` when both are given; else each cell side of ``grid`` (metres) cut
    into ``ceil(side / cell_max_m)`` equal parts, clipped to 1..``max_split`` (equal to ``grid``
    when no side is cut); ``grid`` when ``cell_max_m`` is 0."""
    if config.grid_long or config.grid_short:
        if not (config.grid_long and config.grid_short):
            raise ValueError(f"grid_long and grid_short go together, got {config.grid_long} x {config.grid_short}")
        return PlaceGrid.from_bbox(grid.bbox, config.grid_long, config.grid_short)
    if config.cell_max_m <= 0:
        return grid
    kx, ky = (min(config.max_split, max(1, math.ceil(side / config.cell_max_m - 1e-9))) for side in grid.cell_size)
    return PlaceGrid(grid.bbox, grid.n_cols * kx, grid.n_rows * ky)


def frame_bin(psi_deg: np.ndarray, phi_deg: np.ndarray, bins: int) -> np.ndarray:
    """The bin (0..bins-1) of the canonical axis's world direction psi + phi (degrees, counter-
    clockwise from world +x), bins of 360/bins degrees centred on multiples of 360/bins."""
    width = 360.0 / bins
    return (np.floor(((psi_deg + phi_deg) % 360.0) / width + 0.5).astype(np.int64)) % bins


def with_frame_bins(d: PlaceData, bins: int) -> PlaceData:
    """``d`` with its cell labels refined to cell * bins + frame bin."""
    return d._replace(labels=d.labels * bins + frame_bin(d.poses[:, 2], d.phi, bins))


def compass_seed(seed: int) -> int:
    """The seed of the compass's training poses (disjoint from the classifier's draws)."""
    return int(np.random.SeedSequence([seed, 0xC0A55]).generate_state(1)[0])


def train_frame_compass(config: Config, render: RenderFn, grid: PlaceGrid, fits: FitsFn):
    """The learned frame of criterion "walls_compass": ``(model, metrics)`` (compass.py)."""
    per_cell = max(1, -(-config.compass_maps // max(1, grid.n_cells)))
    raw = build_raw_local_maps(render, grid, fits, per_cell, compass_seed(config.seed), config.map_size,
                               workspace=config.workspace, noise=config.noise, desc=f"compass maps {config.workspace}")
    log.info("compass: %d maps", len(raw.labels))
    model, metrics = compass.train_compass(
        raw.images, raw.poses[:, 2], compass.Config(epochs=config.compass_epochs, seed=config.seed, threads=config.threads),
        progress=lambda e, acc: log.info("compass epoch %d/%d: held-out quadrant accuracy %.3f", e + 1, config.compass_epochs, acc))
    return model, {**metrics, "maps": int(len(raw.labels)), "fingerprint": compass.fingerprint(model)}


def run_name(config: Config) -> str:
    return f"{config.workspace}__lmd_{config.backbone}__{config.seed}__{int(time.time())}"


def train(config: Config, render: RenderFn, grid: PlaceGrid, fits: FitsFn) -> dict:
    """Build the data, train, evaluate held out, save the artefact; returns the metrics."""
    if not 1 <= config.frame_bins <= 36:
        raise ValueError(f"frame_bins must be 1..36 (bins of 360/frame_bins degrees), got {config.frame_bins}")
    t_start = time.perf_counter()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    name = run_name(config)
    log.info("run %s", name)
    log.info("config %s", dataclasses.asdict(config))
    region = config.region
    fine = lmd_grid(config, grid)
    tag = config.tag if fine == grid else f"{config.tag}_g{fine.n_cols}x{fine.n_rows}".lstrip("_")  # own data cache
    grid = fine
    frame, frame_metrics = (train_frame_compass(config, render, grid, fits) if region.criterion in LEARNED_CRITERIA
                            else (None, {}))
    chooser = compass.phi_fn(frame) if frame is not None else None
    common = dict(workspace=config.workspace, data_dir=config.data_dir, tag=tag, region=region, compass=chooser,
                  compass_key=frame_metrics.get("fingerprint", ""))
    train_set = build_lmd_dataset(render, grid, fits, config.per_class, config.seed, config.map_size,
                                  noise=config.noise, **common)

    def binned(d: PlaceData) -> PlaceData:
        return with_frame_bins(d, config.frame_bins) if config.frame_bins > 1 else d

    train_set = binned(train_set)

    def epoch_data(ep: int):
        if ep == 0 or not config.fresh_epochs:
            return train_set.images, train_set.labels
        d = binned(build_lmd_dataset(render, grid, fits, config.per_class, epoch_seed(config.seed, ep), config.map_size,
                                     noise=config.noise, workspace=config.workspace, region=region, compass=chooser,
                                     data_dir=None))
        return d.images, d.labels

    val_set = binned(build_lmd_dataset(render, grid, fits, config.val_per_class, held_out_seed(config.seed),
                                       config.map_size, noise=False, **common))
    t_data = time.perf_counter() - t_start
    log.info("data: %d train, %d held-out maps, %d empty cells, %.1f s",
             len(train_set.labels), len(val_set.labels), len(train_set.empty), t_data)

    net_kwargs: dict = {"width": config.width} if config.backbone == "small" else {}
    n_classes = grid.n_cells * config.frame_bins
    model = nets.build(config.backbone, n_classes, config.map_size, "lmd", **net_kwargs)
    history = nets.fit_classifier(
        model, epoch_data, epochs=config.epochs, batch_size=config.batch_size,
        lr=config.lr, weight_decay=config.weight_decay, seed=config.seed,
        augment=nets.augment_lmd if config.augment else None,
        val=(val_set.images, val_set.labels), logger=log)
    pred = nets.predict(model, val_set.images)
    metrics = {
        "lmd_top1": float(np.mean(pred == val_set.labels)),
        "lmd_cell_top1": float(np.mean(pred // config.frame_bins == val_set.labels // config.frame_bins)),
        "train_top1": history[-1]["train_top1"] if history else float("nan"),
        "n_train": int(len(train_set.labels)) * (config.epochs if config.fresh_epochs else 1),
        "n_val": int(len(val_set.labels)),
        "empty_classes": len(train_set.empty),
        "data_seconds": t_data,
        "train_seconds": time.perf_counter() - t_start,
    }
    if frame is not None:
        metrics["compass_val_accuracy"] = frame_metrics["val_accuracy"]
        metrics["compass_seconds"] = frame_metrics["train_seconds"]
    path = save_artefact(artefact_path(config.models_dir, config.workspace, "lmd"), model, {
        "kind": "lmd", "workspace": config.workspace, "backbone": config.backbone, "net_kwargs": net_kwargs,
        "n_classes": n_classes, "frame_bins": config.frame_bins, "input_size": config.map_size,
        "place_grid": grid.to_dict(),
        "rre_k": config.rre_k, "lmd_region": region.to_dict(), "seed": config.seed, "run_name": name,
        "metrics": metrics, "history": history, "config": dataclasses.asdict(config),
        **({"compass": frame_metrics} if frame is not None else {})},
        extra={"compass_state_dict": frame.state_dict()} if frame is not None else None)
    metrics["artefact"] = str(path)
    log.info("held out: lmd_top1=%.4f train_seconds=%.1f -> %s", metrics["lmd_top1"], metrics["train_seconds"], path)
    return metrics
