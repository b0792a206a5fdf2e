"""Place classifiers (docs/design.md §3): small CNNs for a CPU and VGG16 for the paper profile.

Every network takes float images (N, 3, H, W) in [0, 1] (see :func:`to_tensor`) and returns
class logits (N, C). ``build(backbone, n_classes, in_size, kind)`` is the one factory the
trainers, the artefacts and the service use, so that the CPU default and the paper profile
share one code path.

- ``small`` (default on a CPU): four conv-BN-ReLU stages with stride / max-pool down to a 4x4
  (FPV 64x64) or 3x3 (local map 51x51) map at 8 x ``width`` channels, kept whole by the
  linear head (where walls and floors lie in the picture is what tells a place and heading
  from its neighbours: a 4x4 head gave 84.0 % held-out cell accuracy against 82.4 % for a
  1x4 column average, apartment, same budget). About 17 M multiply-adds per 64x64 image;
  ~1,100-1,500 training images/s on 2 CPU cores (channels-last).
- ``vgg16``: Simonyan & Zisserman's configuration D (13 conv 3x3 layers in five blocks, 4096-
  4096-C classifier), built by hand (torchvision is not available), no pretrained weights. With
  ``batch_norm=True`` (default) it is the "vgg16_bn" variant, since trained from scratch the
  plain network rarely leaves the first plateau. Expects 224 x 224 (any size >= 32 works:
  adaptive average pooling to 7x7 before the classifier).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

BACKBONES = ("small", "vgg16")


def to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 (N, H, W, 3) RGB -> float32 (N, 3, H, W) in [0, 1]."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be uint8 (N, H, W, 3), got {images.dtype} {images.shape}")
    if not images.flags.writeable:  # torch will not wrap read-only memory (e.g. a wire buffer)
        images = images.copy()
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)


def _block(cin: int, cout: int, stride: int = 1, pool: bool = False, k: int = 3) -> list[nn.Module]:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
                               nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    if pool:
        layers.append(nn.MaxPool2d(2))
    return layers


class SmallNet(nn.Module):
    """A small CNN classifier: four conv stages, average-pooled to (``head_h``, ``head_w``), linear.

    Stage 1 is a 5x5 conv with stride ``first_stride`` followed by a 2x2 max-pool, so a 64x64
    image is at 16x16 after it; stages 2-3 are conv 3x3 + max-pool, stage 4 a conv 3x3 at
    ``8 * width`` channels (4x4 for 64x64 input, 3x3 for 51x51).
    """

    def __init__(self, n_classes: int, width: int = 32, head_h: int = 1, head_w: int = 4,
                 first_stride: int = 2, dropout: float = 0.2):
        super().__init__()
        w = width
        self.features = nn.Sequential(
            *_block(3, w, stride=first_stride, k=5, pool=True),
            *_block(w, 2 * w, pool=True),
            *_block(2 * w, 4 * w, pool=True),
            *_block(4 * w, 8 * w),
        )
        self.pool = nn.AdaptiveAvgPool2d((head_h, head_w))
        self.head = nn.Sequential(nn.Flatten(), nn.Dropout(dropout), nn.Linear(8 * w * head_h * head_w, n_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.pool(self.features(x - 0.5)))


_VGG16 = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]


class VGG16(nn.Module):
    """VGG16 (configuration D), by hand; ``batch_norm`` adds BN after every conv."""

    def __init__(self, n_classes: int, batch_norm: bool = True, dropout: float = 0.5):
        super().__init__()
        layers: list[nn.Module] = []
        cin = 3
        for v in _VGG16:
            if v == "M":
                layers.append(nn.MaxPool2d(2))
                continue
            layers.append(nn.Conv2d(cin, int(v), 3, padding=1))
            if batch_norm:
                layers.append(nn.BatchNorm2d(int(v)))
            layers.append(nn.ReLU(inplace=True))
            cin = int(v)
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d((7, 7))
        self.classifier = nn.Sequential(
            nn.Flatten(), nn.Linear(512 * 7 * 7, 4096), nn.ReLU(inplace=True), nn.Dropout(dropout),
            nn.Linear(4096, 4096), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(4096, n_classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # ImageNet-style centring; no pretrained weights, so any fixed normalisation will do
        return self.classifier(self.pool(self.features(x - 0.5)))


def build(backbone: str, n_classes: int, in_size: int, kind: str = "fpv", **kw) -> nn.Module:
    """The classifier for ``kind`` ("fpv" first-person images, "lmd" canonical local maps)."""
    if backbone == "vgg16":
        return VGG16(n_classes, **kw)
    if backbone != "small":
        raise ValueError(f"backbone must be one of {BACKBONES}, got {backbone!r}")
    if kind == "fpv":
        return SmallNet(n_classes, **{"width": 32, "head_h": 4, "head_w": 4, **kw})
    if kind == "lmd":
        return SmallNet(n_classes, **{"width": 32, "head_h": 3, "head_w": 3, "first_stride": 2, **kw})
    raise ValueError(f"kind must be 'fpv' or 'lmd', got {kind!r}")


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# --- training (shared by train_fpv and train_lmd) ------------------------------------------

FPV_GAIN = (0.7, 1.3)
"""Augmentation: lighting gain range, as the simulator's FpvNoise (services/sim/noise.py)."""
FPV_PIXEL_SIGMA = 8.0 / 255.0
"""Augmentation: Gaussian pixel noise, as FpvNoise (8 in 0..255 units)."""
LMD_ROT_DEG = 5.0
"""Augmentation: canonical maps are turned by up to this much (the SLAM heading jitter)."""
LMD_SHIFT_PX = 1.0
"""Augmentation: and shifted by up to this many pixels (the 0.1 m SLAM position jitter)."""
LMD_DROPOUT = 0.05
"""Augmentation: fraction of pixels reset to unknown (the SLAM cell dropout)."""


def augment_fpv(x: torch.Tensor, gen: torch.Generator, p: float = 1.0) -> torch.Tensor:
    """Random lighting gain per image and pixel noise (float images in [0, 1]), applied to
    each image with probability ``p``."""
    n = x.shape[0]
    lo, hi = FPV_GAIN
    on = (torch.rand(n, 1, 1, 1, generator=gen) < p).to(x.dtype)
    gain = 1.0 + on * (torch.empty(n, 1, 1, 1).uniform_(lo, hi, generator=gen) - 1.0)
    noise = torch.randn(x.shape, generator=gen) * (FPV_PIXEL_SIGMA * on)
    return (x * gain + noise).clamp_(0.0, 1.0)


def augment_lmd(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Small random rotation and shift (nearest, so no new colours) and pixel dropout."""
    n, _, h, w = x.shape
    ang = (torch.rand(n, generator=gen) * 2 - 1) * np.radians(LMD_ROT_DEG)
    sh = (torch.rand(n, 2, generator=gen) * 2 - 1) * (2 * LMD_SHIFT_PX / w)
    cos, sin = torch.cos(ang), torch.sin(ang)
    theta = torch.stack([torch.stack([cos, -sin, sh[:, 0]], 1), torch.stack([sin, cos, sh[:, 1]], 1)], 1)
    grid = torch.nn.functional.affine_grid(theta, list(x.shape), align_corners=False)
    x = torch.nn.functional.grid_sample(x, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    keep = (torch.rand(n, 1, h, w, generator=gen) >= LMD_DROPOUT).to(x.dtype)
    return x * keep


@torch.no_grad()
def predict(model: nn.Module, images: np.ndarray, batch: int = 512) -> np.ndarray:
    """int64 (N,) top-1 class of uint8 (N, S, S, 3) images."""
    model.eval()
    out = [model(to_tensor(images[lo:lo + batch])).argmax(1).numpy() for lo in range(0, len(images), batch)]
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def fit_classifier(model: nn.Module, data, *, epochs: int, batch_size: int, lr: float, seed: int,
                   augment=None, weight_decay: float = 1e-4, label_smoothing: float = 0.05, group: int = 1,
                   group_weight: float = 0.0, val: tuple[np.ndarray, np.ndarray] | None = None, val_fn=None,
                   logger=None) -> list[dict]:
    """Cross-entropy training with AdamW and a one-cycle learning rate; returns per-epoch logs.

    ``data`` is ``(images uint8 (N, S, S, 3), labels int64 (N,))``, the same every epoch, or a
    callable ``epoch -> (images, labels)`` that may give fresh samples each epoch (all epochs
    must have the same size, for the schedule). ``augment(x, gen)`` maps a float batch to an
    augmented one. ``group_weight > 0`` adds a cross-entropy over groups of ``group``
    consecutive classes (the 12 headings of a cell: group logits are the log-sum-exp of their
    members', i.e. the group probability is the sum), weighted by ``group_weight``. ``val`` is
    scored after every epoch (``val_fn(pred, y) -> dict``; top-1 by
    default). All randomness (init aside) comes from ``seed``.
    """
    import logging
    import time

    log = logger or logging.getLogger("lmdpgn." + __name__.removeprefix("services."))
    gen = torch.Generator().manual_seed(seed)
    get = data if callable(data) else (lambda _ep: data)
    model.to(memory_format=torch.channels_last)  # measured: ~30 % faster convolutions on this CPU
    history = []
    opt = sched = None
    loss_fn = nn.CrossEntropyLoss(label_smoothing=label_smoothing)
    for ep in range(epochs):
        t0 = time.perf_counter()
        images, labels = get(ep)
        x_all = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)  # uint8 NCHW view
        y_all = torch.from_numpy(np.asarray(labels, dtype=np.int64))
        n = len(y_all)
        if opt is None:
            # OneCycleLR divides by its warm-up length, pct_start * steps - 1: at exactly 4 steps it
            # is 0 (1-3 and 5+ work); at least 8 keeps it >= 1 for any short run
            steps = max(8, epochs * ((n + batch_size - 1) // batch_size))
            opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
            sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.25)
        model.train()
        perm = torch.randperm(n, generator=gen)
        tot_loss, correct = 0.0, 0
        for lo in range(0, n, batch_size):
            idx = perm[lo:lo + batch_size]
            xb = x_all[idx].float().div_(255.0)
            if augment is not None:
                xb = augment(xb, gen)
            xb = xb.contiguous(memory_format=torch.channels_last)
            yb = y_all[idx]
            logits = model(xb)
            loss = loss_fn(logits, yb)
            if group_weight > 0:
                g = torch.logsumexp(logits.view(len(yb), -1, group), dim=2)
                loss = loss + group_weight * loss_fn(g, yb // group)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched.last_epoch + 1 < sched.total_steps:
                sched.step()
            tot_loss += float(loss.detach()) * len(idx)
            correct += int((logits.argmax(1) == yb).sum())
        rec = {"epoch": ep + 1, "loss": tot_loss / n, "train_top1": correct / n, "seconds": time.perf_counter() - t0}
        if val is not None and len(val[1]):
            pred = predict(model, val[0])
            rec.update(val_fn(pred, val[1]) if val_fn else {"val_top1": float(np.mean(pred == val[1]))})
        history.append(rec)
        log.info("epoch %d/%d %s", ep + 1, epochs, " ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                                                             for k, v in rec.items() if k != "epoch"))
    model.eval()
    return history
