"""Train the first-person place classifier (600 classes; docs/design.md §3), CleanRL style.

``train(config, render, grid, fits) -> metrics``: sample ``per_class`` poses for each of the 600
(cell, heading) classes, render them through ``render`` (see :mod:`dataset`), train the CNN
with cross-entropy, score a held-out set drawn with another seed, and save the artefact
(:mod:`artefacts`). Metrics: ``fpv_top1`` (600 classes), ``fpv_cell_top1`` (the top-1 class's
cell ``i // 12`` against the true cell), ``train_seconds`` (data and training, this process).
Measured accuracy and time: docs/decisions.md.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from services.embedding import nets
from services.embedding.artefacts import artefact_path, save_artefact
from services.embedding.dataset import (
    RenderFn,
    build_fpv_dataset,
    epoch_seed,
    held_out_seed,
)
from services.embedding.places import N_HEADINGS, FitsFn, PlaceGrid

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


@dataclass
class Config:
    workspace: str = "apartment"
    """the workspace to train on (its name keys the data cache and the artefact)"""
    seed: int = 0
    """seed of the training poses, the render noise, the batch order and the weight init"""
    epochs: int = 12
    """passes over the training data (with ``fresh_epochs``, each over a newly drawn set)"""
    batch_size: int = 128
    """images per gradient step"""
    lr: float = 6e-3
    """peak learning rate of AdamW's one-cycle schedule"""
    weight_decay: float = 1e-4
    """AdamW weight decay"""
    cell_loss: float = 1.0
    """weight of the extra cross-entropy over the 50 cells (a cell's probability = the sum over
    its 12 headings), which is what the cell-level accuracy and the 600 -> 50 folding use"""
    width: int = 32
    """channels of the small CNN's first stage (later stages 2x, 4x, 8x)"""
    head_rows: int = 4
    """rows of the small CNN's pooled feature map kept by the head (columns: 4)"""
    backbone: str = "small"
    """"small" (CPU default) or "vgg16" (the paper profile, with image_size 224)"""
    image_size: int = 64
    """side of the square first-person images, pixels"""
    per_class: int = 24
    """training images per place class (600 classes) and epoch"""
    fresh_epochs: bool = True
    """draw (and render) new training poses every epoch instead of reusing one set: rendering
    is cheap next to training, and fresh views are what stops a small net from memorising"""
    val_per_class: int = 2
    """held-out images per place class, drawn with another seed"""
    data_dir: str = "data"
    """folder of the cached data sets (.npz)"""
    noise: bool = False
    """render the training images with the simulator's camera noise"""
    augment: bool = True
    """random lighting gain and pixel noise (the FpvNoise model) on a fraction ``augment_p`` of
    every batch, for robustness to camera noise (docs/decisions.md)"""
    augment_p: float = 0.5
    """with ``augment``, the probability that an image of a batch is augmented"""
    rre_k: int = 20
    """default top-K of the reciprocal-rank embedding, stored in the artefact (docs/decisions.md)"""
    threads: int = 2
    """torch CPU threads"""
    tag: str = ""
    """extra key of the data cache (e.g. a fingerprint of the workspace generator)"""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "seed": (0, 2**63 - 1), "epochs": (1, 10_000), "batch_size": (1, 4096), "lr": (1e-8, 1), "weight_decay": (0, 1),
        "cell_loss": (0, 100), "width": (1, 1024), "head_rows": (1, 16), "image_size": (16, 224), "per_class": (1, 10_000),
        "val_per_class": (1, 10_000), "augment_p": (0, 1), "rre_k": (1, 600), "threads": (1, 256)}
    """the range of each number on the command line (services/core/configs.py)"""

    @property
    def models_dir(self) -> str:
        """where the artefact goes, ``{data_dir}/models/{workspace}/fpv.pt``: the folder the
        embedding service reads (``lmdpgn serve embedding --data-dir``)"""
        return f"{self.data_dir}/models"


def run_name(config: Config, algo: str = "fpv") -> str:
    return f"{config.workspace}__{algo}_{config.backbone}__{config.seed}__{int(time.time())}"


def cell_metrics(pred: np.ndarray, y: np.ndarray) -> dict:
    return {"val_top1": float(np.mean(pred == y)),
            "val_cell_top1": float(np.mean(pred // N_HEADINGS == y // N_HEADINGS))}


def train(config: Config, render: RenderFn, grid: PlaceGrid, fits: FitsFn) -> dict:
    """Build the data, train, evaluate held out, save the artefact; returns the metrics."""
    t_start = time.perf_counter()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    name = run_name(config)
    log.info("run %s", name)
    log.info("config %s", dataclasses.asdict(config))
    common = dict(workspace=config.workspace, data_dir=config.data_dir, tag=config.tag)
    train_set = build_fpv_dataset(render, grid, fits, config.per_class, config.seed, config.image_size,
                                  noise=config.noise, **common)

    def epoch_data(ep: int):
        if ep == 0 or not config.fresh_epochs:
            return train_set.images, train_set.labels
        d = build_fpv_dataset(render, grid, fits, config.per_class, epoch_seed(config.seed, ep), config.image_size,
                              noise=config.noise, workspace=config.workspace, data_dir=None)
        return d.images, d.labels

    val_set = build_fpv_dataset(render, grid, fits, config.val_per_class, held_out_seed(config.seed),
                                config.image_size, noise=False, **common)
    t_data = time.perf_counter() - t_start
    log.info("data: %d train, %d held-out images, %d empty classes, %.1f s",
             len(train_set.labels), len(val_set.labels), len(train_set.empty), t_data)

    net_kwargs: dict = {"width": config.width, "head_h": config.head_rows} if config.backbone == "small" else {}
    model = nets.build(config.backbone, grid.n_fpv_classes, config.image_size, "fpv", **net_kwargs)
    history = nets.fit_classifier(
        model, epoch_data, epochs=config.epochs, batch_size=config.batch_size,
        lr=config.lr, weight_decay=config.weight_decay, seed=config.seed,
        augment=(lambda x, g: nets.augment_fpv(x, g, config.augment_p)) if config.augment else None,
        group=N_HEADINGS, group_weight=config.cell_loss,
        val=(val_set.images, val_set.labels), val_fn=cell_metrics, logger=log)
    pred = nets.predict(model, val_set.images)
    metrics = {
        "fpv_top1": float(np.mean(pred == val_set.labels)),
        "fpv_cell_top1": float(np.mean(pred // N_HEADINGS == val_set.labels // N_HEADINGS)),
        "train_top1": history[-1]["train_top1"] if history else float("nan"),
        "n_train": int(len(train_set.labels)) * (config.epochs if config.fresh_epochs else 1),
        "n_val": int(len(val_set.labels)),
        "empty_classes": len(train_set.empty),
        "data_seconds": t_data,
        "train_seconds": time.perf_counter() - t_start,
    }
    path = save_artefact(artefact_path(config.models_dir, config.workspace, "fpv"), model, {
        "kind": "fpv", "workspace": config.workspace, "backbone": config.backbone, "net_kwargs": net_kwargs,
        "n_classes": grid.n_fpv_classes, "input_size": config.image_size, "place_grid": grid.to_dict(),
        "rre_k": config.rre_k, "seed": config.seed, "run_name": name, "metrics": metrics,
        "history": history, "config": dataclasses.asdict(config)})
    metrics["artefact"] = str(path)
    log.info("held out: fpv_top1=%.4f fpv_cell_top1=%.4f train_seconds=%.1f -> %s",
             metrics["fpv_top1"], metrics["fpv_cell_top1"], metrics["train_seconds"], path)
    return metrics


__all__ = ["Config", "train", "run_name"]
