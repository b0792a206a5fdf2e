"""The student MLP (docs/design.md §7): D -> 2048 -> 1024 -> 13, ReLU, softmax; KL loss.

Inputs are local map descriptors (the reciprocal-rank embedding over the LMD classifier's D
classes: place cells x frame bins, 600 to 2,400 with the defaults; 50 in the paper); outputs are
probabilities over the 13 actions in the canonical frame of the local map (theta_o and the
12 subgoals at 0.5 m, 30 degrees apart from the canonical axis).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from protocol.student import ACT_TEMPERATURE  # noqa: F401  the one source: the wire contract states it
from services.core.draws import choose


def build_mlp(d_in: int = 50, hidden: tuple[int, ...] = (2048, 1024), n_out: int = 13) -> nn.Sequential:
    layers: list[nn.Module] = []
    prev = d_in
    for h in hidden:
        layers += [nn.Linear(prev, h), nn.ReLU()]
        prev = h
    layers.append(nn.Linear(prev, n_out))
    return nn.Sequential(*layers)


def input_dim(model: nn.Module) -> int:
    """Length of the descriptor the MLP takes (its first layer's inputs)."""
    return next(m.in_features for m in model.modules() if isinstance(m, nn.Linear))


def kl_loss(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean KL(target || softmax(logits)) over the batch, in nats; 0 where the student equals the target.

    ``target`` rows sum to 1 (zeros allowed: 0 log 0 = 0). ``weight`` (N,) weighs the rows.
    """
    logp = torch.log_softmax(logits, dim=-1)
    t = target.clamp_min(0)
    # 0 log 0 = 0 and 0 * (-inf) = 0: mask before multiplying, so that logits = log target (with
    # -inf where the target is 0) give exactly 0, not nan
    per_row = torch.where(t > 0, t * (torch.log(t.clamp_min(1e-30)) - logp), torch.zeros_like(t)).sum(-1)
    if weight is None:
        return per_row.mean()
    return (per_row * weight).sum() / weight.sum().clamp_min(1e-12)


@torch.no_grad()
def canonical_probs(model: nn.Module, descriptors: np.ndarray, batch: int = 4096) -> np.ndarray:
    """float32 (N, 13) probabilities over canonical actions for descriptors (N, D)."""
    model.eval()
    x = torch.from_numpy(np.array(descriptors, dtype=np.float32))  # a copy: the wire's arrays are read-only
    out = [torch.softmax(model(x[i:i + batch]), dim=-1) for i in range(0, len(x), batch)]
    return (torch.cat(out) if out else torch.zeros((0, 13))).numpy().astype(np.float32)


def act(probs_robot: np.ndarray, safe: np.ndarray, temperature: float = 0.0,
        draws: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(actions int64 (N,), probabilities renormalised over the safe actions), robot frame: the wire
    contract's draw rule (protocol/student.py ``StudentActRequest``), which every student follows;
    ``services/core/draws.choose`` states it."""
    return choose(probs_robot, safe, temperature, draws)
