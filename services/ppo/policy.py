"""A trained PPO policy on disk, and how it acts when scored (planner ``ppo:<name>``).

Files: ``{data_dir}/models/{ws}/ppo-{name}.zip`` (Stable-Baselines3's own format, ``PPO.load``
reads it) and ``ppo-{name}.json`` beside it: the workspace, the observation it was trained on
(``fpv`` or ``local_map``) and its image sizes, the environment steps and the wall time of its
training, the run name and the trainer's Config.

Acting: the mode of the policy's action distribution among the safe actions (every planner here
chooses only among safe actions, docs/design.md §1; the policy was trained without the mask, on
the same observation). A state where nothing is safe takes the mode over all actions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from protocol import keys

FORMAT = "lmd-pgn/ppo/1"


def model_path(data_dir: str | Path, workspace: str, name: str) -> Path:
    """``{data_dir}/models/{workspace}/ppo-{name}.zip``."""
    return Path(data_dir) / "models" / keys.check_param("workspace", workspace) / f"ppo-{keys.check_param('name', name)}.zip"


def meta_path(data_dir: str | Path, workspace: str, name: str) -> Path:
    return model_path(data_dir, workspace, name).with_suffix(".json")


class PolicyError(ValueError):
    """No usable PPO model under that name (missing, unreadable, or of another workspace)."""


def read_meta(data_dir: str | Path, workspace: str, name: str) -> dict:
    path = meta_path(data_dir, workspace, name)
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise PolicyError(f"no PPO model {name!r} for {workspace!r}: {path} does not exist; train one with "
                          f"`lmdpgn train ppo --workspace {workspace} --name {name}`") from None
    except (OSError, ValueError) as exc:
        raise PolicyError(f"{path} is not a PPO model's metadata: {exc}") from None
    if meta.get("format") != FORMAT or meta.get("workspace") != workspace:
        raise PolicyError(f"{path} is not a PPO model of {workspace!r} (format {meta.get('format')!r}, "
                          f"workspace {meta.get('workspace')!r})")
    return meta


class PpoPolicy:
    """A loaded policy: ``act(fpv, local_map, safe)`` for a batch of states."""

    def __init__(self, data_dir: str | Path, workspace: str, name: str, threads: int = 1):
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(threads)
        self.meta = read_meta(data_dir, workspace, name)
        self.path = model_path(data_dir, workspace, name)
        try:
            self.model = PPO.load(self.path, device="cpu")
        except (OSError, ValueError, KeyError) as exc:
            raise PolicyError(f"{self.path} does not load as a Stable-Baselines3 PPO model: {exc}") from None
        self.observation = self.meta["observation"]
        self.fpv_size = int(self.meta["fpv_size"])
        self.local_map_size = int(self.meta["local_map_size"])

    def probabilities(self, fpv: np.ndarray | None, local_map: np.ndarray | None, safe: np.ndarray) -> np.ndarray:
        """float (N, 13): the policy's action distribution for each state."""
        import torch

        obs = {"safe": np.asarray(safe, dtype=np.int8)}
        if self.observation in ("fpv", "both"):
            obs["fpv"] = np.asarray(fpv)
        if self.observation in ("local_map", "both"):
            obs["local_map"] = np.asarray(local_map)
        policy = self.model.policy
        with torch.no_grad():
            tensor, _ = policy.obs_to_tensor(obs)
            return policy.get_distribution(tensor).distribution.probs.cpu().numpy()

    def act(self, fpv: np.ndarray | None, local_map: np.ndarray | None, safe: np.ndarray) -> np.ndarray:
        """int64 (N,): the most probable safe action of each state (robot frame, 0..12)."""
        safe = np.asarray(safe, dtype=bool)
        p = self.probabilities(fpv, local_map, safe)
        masked = np.where(safe, p, -1.0)
        return np.where(safe.any(axis=1), masked.argmax(axis=1), p.argmax(axis=1)).astype(np.int64)
