"""Observation noise models: lighting and pixel noise for FPV images, SLAM error for local maps.

Both are off unless a noise object is passed (``noise=None`` renders exactly). Every draw comes
from the ``numpy.random.Generator`` the caller passes, so the same seed gives the same noisy
observations (docs/design.md §2; STYLE: one seeded generator passed down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FpvNoise:
    """Camera noise for first-person-view images."""

    gain_range: tuple[float, float] = (0.7, 1.3)
    """Lighting gain, one per image, drawn uniformly from this range; multiplies every pixel."""
    pixel_sigma: float = 8.0
    """Standard deviation of additive Gaussian noise, per pixel and channel, in 0..255 units."""


@dataclass(frozen=True)
class LocalMapNoise:
    """SLAM error for local maps: the map is rendered from a jittered pose, then cells drop out."""

    pose_jitter_deg: float = 5.0
    """Heading error, drawn uniformly from [-pose_jitter_deg, +pose_jitter_deg] degrees."""
    pose_jitter_m: float = 0.1
    """Position error, drawn uniformly from [-pose_jitter_m, +pose_jitter_m] metres per axis (x, y)."""
    dropout: float = 0.05
    """Probability that a known pixel of the map is reset to unknown (black)."""


def require_rng(noise, rng: np.random.Generator | None) -> np.random.Generator:
    """The generator to draw ``noise`` from; refuse to invent an unseeded one."""
    if rng is None:
        raise ValueError(f"{type(noise).__name__} needs rng, a seeded numpy Generator")
    return rng


def apply_fpv_noise(images: np.ndarray, noise: FpvNoise, rng: np.random.Generator) -> np.ndarray:
    """Lighting gain (one per image) and Gaussian pixel noise on uint8 (N, H, W, 3) images."""
    n = images.shape[0]
    lo, hi = noise.gain_range
    gain = rng.uniform(lo, hi, size=n).astype(np.float32).reshape(n, 1, 1, 1)
    out = images.astype(np.float32) * gain
    if noise.pixel_sigma > 0:
        out += rng.standard_normal(size=images.shape, dtype=np.float32) * np.float32(noise.pixel_sigma)
    np.clip(out, 0.0, 255.0, out=out)
    return np.rint(out, out=out).astype(np.uint8)


def jitter_poses(poses: np.ndarray, noise: LocalMapNoise, rng: np.random.Generator) -> np.ndarray:
    """Poses (N, 3) of (x m, y m, psi deg) with uniform position and heading error added."""
    n = poses.shape[0]
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, 0:2] += rng.uniform(-noise.pose_jitter_m, noise.pose_jitter_m, size=(n, 2))
    out[:, 2] += rng.uniform(-noise.pose_jitter_deg, noise.pose_jitter_deg, size=n)
    return out


def apply_dropout(maps: np.ndarray, noise: LocalMapNoise, rng: np.random.Generator) -> np.ndarray:
    """Reset each pixel of uint8 (N, S, S, 3) maps to unknown (0, 0, 0) with probability dropout."""
    if noise.dropout <= 0:
        return maps
    drop = rng.random(size=maps.shape[:3]) < noise.dropout
    maps = maps.copy()
    maps[drop] = 0
    return maps
