"""A learned compass for the local map's canonical frame: which of the four wall directions.

The paper's entropy frame turns as the robot crosses a room (60-77% of 0.25 m moves keep it
within 15 degrees; docs/decisions.md). The wall orientation modulo 90 degrees
(:func:`services.embedding.lmd.wall_axis`, ``a0``) holds still under rotation and translation
alike; what no hand-made rule chose stably is the quadrant k of ``phi = a0 + 90 k``
(``walls_dipole`` gained stability and lost rotation agreement). Here a small CNN chooses it:

- the four candidates are the local map expressed in the frames ``a0 + 90 k`` (k = 0..3,
  :func:`candidates`), each scored by the *same* network ``f``; phi takes the best-scored one.
  Turning the robot permutes the candidates, so the choice turns with it: rotation covariance
  holds by construction, up to resampling, whatever ``f`` learned;
- ``f`` is trained, offline and per workspace, on local maps at random poses, with the
  training pose's heading as the label only: the candidate whose world direction
  ``psi + a0 + 90 k`` lies nearest to the world's 0 degrees (:func:`world_quadrant`), by
  cross-entropy over the four scores. It learns to point the canonical axis along one fixed
  world direction from what the map shows (wall layout, colours), like the place classifiers
  learn their cells: at run time only the local map goes in.

Frames: ``a0``, phi in degrees, counter-clockwise, robot frame (lmd.py's convention); psi is the
world heading, degrees counter-clockwise from +x. Measured in benchmarks/experiments/measure_frames.py
(``stability --compass``).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from services.embedding import lmd

N_QUADRANTS = 4


@dataclass
class Config:
    epochs: int = 10
    """passes over the training maps"""
    batch: int = 64
    """maps per Adam step (each with its four candidates)"""
    lr: float = 1e-3
    jitter_deg: float = 5.0
    """the candidates of a training map are turned by a further uniform +-jitter, so that the
    choice does not hinge on the wall axis's own error (median 3-4 degrees)"""
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 1


def build_compass(size: int = 51) -> nn.Sequential:
    """The score of one candidate canonical map, float (B, 3, S, S) in [0, 1] -> (B, 1). No
    global pooling: which side of the map holds what is the whole point."""
    convs = nn.Sequential(nn.Conv2d(3, 16, 5, 2), nn.ReLU(), nn.Conv2d(16, 32, 3, 2), nn.ReLU(),
                          nn.Conv2d(32, 64, 3, 2), nn.ReLU(), nn.Flatten())
    with torch.no_grad():
        flat = convs(torch.zeros(1, 3, size, size)).shape[1]
    return nn.Sequential(*convs, nn.Linear(flat, 64), nn.ReLU(), nn.Linear(64, 1))


def candidates(maps: np.ndarray, jitter_deg: float = 0.0, rng: np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(a0 (N,) degrees in [0, 90), candidates uint8 (N, 4, S, S, 3))``: the local maps in the
    frames ``a0 + 90 k`` (plus a uniform +-``jitter_deg``, the same for the four of a map)."""
    a0, _ = lmd.wall_axis(maps)
    d = rng.uniform(-jitter_deg, jitter_deg, len(a0)) if jitter_deg and rng is not None else 0.0
    return a0, _frames(maps, a0 + d)


def _frames(maps: np.ndarray, phi0: np.ndarray) -> np.ndarray:
    """uint8 (N, 4, S, S, 3): the maps in the frames ``phi0 + 90 k``."""
    return np.stack([lmd.rotate_frame(maps, phi0 + 90.0 * k) for k in range(N_QUADRANTS)], axis=1)


def world_quadrant(psi_deg, a0_deg) -> np.ndarray:
    """int64 (N,): the k whose world direction ``psi + a0 + 90 k`` lies nearest to 0 degrees."""
    w = (np.asarray(psi_deg, dtype=np.float64)[:, None] + np.asarray(a0_deg, dtype=np.float64)[:, None]
         + 90.0 * np.arange(N_QUADRANTS)[None]) % 360.0
    return np.argmin(np.minimum(w, 360.0 - w), axis=1).astype(np.int64)


def _scores(model: nn.Module, cands: np.ndarray) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(cands)).float().div_(255.0)
    x = x.reshape(-1, *cands.shape[2:]).permute(0, 3, 1, 2)
    return model(x).reshape(len(cands), N_QUADRANTS)


@torch.no_grad()
def choose(model: nn.Module, cands: np.ndarray, batch: int = 256) -> np.ndarray:
    """int64 (N,): the best-scored candidate of each map (ties: the lowest k)."""
    model.eval()
    out = [_scores(model, cands[i:i + batch]).argmax(dim=1).numpy() for i in range(0, len(cands), batch)]
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)


TURNS_DEG = (-4.0, 0.0, 4.0)
"""find_phi scores the candidates also turned by these small angles and sums the log-probabilities:
a choice that one resampling of the map would flip is then rarer (office, measured: places whose 12
headings agree 95.0 -> 97.0%, single maps 99.3 -> 99.6%, 0.25 m moves 99.0 -> 99.5%)"""


@torch.no_grad()
def find_phi(model: nn.Module, maps: np.ndarray, turns_deg=TURNS_DEG, batch: int = 256,
             a0: np.ndarray | None = None) -> np.ndarray:
    """phi (N,) degrees in [0, 360), robot frame: ``a0 + 90 k`` with k chosen by the compass, its
    log-probabilities summed over the candidates turned by ``turns_deg`` (ties: the lowest k);
    ``a0``: the maps' wall axes where the caller has them (:func:`lmd.wall_axis`)."""
    model.eval()
    maps = np.asarray(maps)
    a0 = lmd.wall_axis(maps)[0] if a0 is None else np.asarray(a0, dtype=np.float64)
    total = np.zeros((len(maps), N_QUADRANTS))
    for d in turns_deg:
        cands = _frames(maps, a0 + d)
        for i in range(0, len(cands), batch):
            total[i:i + batch] += torch.log_softmax(_scores(model, cands[i:i + batch]), dim=1).numpy()
    return (a0 + 90.0 * np.argmax(total, axis=1)) % 360.0


def phi_fn(model: nn.Module) -> lmd.CompassFn:
    """The compass as :func:`lmd.find_phi` takes it (criterion ``"walls_compass"``)."""
    return lambda maps, a0: find_phi(model, maps, a0=a0)


def fingerprint(model: nn.Module) -> str:
    """A short hash of the weights: the key of data sets canonicalised by this compass."""
    h = hashlib.sha1()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:8]


def from_state_dict(state: dict, size: int) -> nn.Module:
    """Rebuild a saved compass for maps of side ``size`` (raises RuntimeError on a mismatch)."""
    model = build_compass(size)
    model.load_state_dict(state)
    return model.eval()


def train_compass(maps: np.ndarray, psi_deg: np.ndarray, config: Config = Config(), progress=None
                  ) -> tuple[nn.Module, dict]:
    """Fit the compass on local maps (N, S, S, 3) seen at world headings ``psi_deg`` (N,):
    (model, metrics with the held-out share of maps whose quadrant it picks right)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    t0 = time.perf_counter()
    try:
        rng = np.random.default_rng(config.seed)
        a0, cands = candidates(maps, config.jitter_deg, rng)
        y = world_quadrant(psi_deg, a0)
        order = rng.permutation(len(y))
        n_val = max(1, int(round(config.val_fraction * len(y))))
        val, tr = order[:n_val], order[n_val:]
        model = build_compass(maps.shape[1])
        opt = torch.optim.Adam(model.parameters(), lr=config.lr)
        curve = []
        for epoch in range(config.epochs):
            model.train()
            perm = rng.permutation(tr)
            for i in range(0, len(perm), config.batch):
                b = perm[i:i + config.batch]
                loss = nn.functional.cross_entropy(_scores(model, cands[b]), torch.from_numpy(y[b]))
                opt.zero_grad()
                loss.backward()
                opt.step()
            acc = float(np.mean(choose(model, cands[val]) == y[val]))
            curve.append(acc)
            if progress is not None:
                progress(epoch, acc)
        return model, {"val_accuracy": curve[-1], "val_curve": curve, "train_maps": int(len(tr)),
                       "train_seconds": time.perf_counter() - t0}
    finally:
        torch.set_num_threads(previous)
