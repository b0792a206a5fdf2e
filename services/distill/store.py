"""The distillation data set of one workspace on disk: raw samples with their ids, written
atomically after every round of episodes, so that a restart neither loses nor repeats a sample.

File: ``{data_dir}/kd/{workspace}/samples.npz``. A sample's id is ``{episode}/{step}`` (the
episode id carries the workspace's collection seed and round); adding a sample whose id is
already there is a no-op. Arrays are in the canonical frame of each sample's local map.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import keys
from protocol.limits import MAX_ARTEFACT_BYTES, MAX_KD_SAMPLES
from services.core import npz
from services.core.atomic import write_atomic

FORMAT = "lmd-pgn/kd/1"


class StoreError(Exception):
    """A data set file that cannot be read."""


def store_path(data_dir: str | Path, workspace: str) -> Path:
    """``{data_dir}/kd/{workspace}/samples.npz``; a workspace that cannot go into a key (``..``, ``*``)
    raises ``KeyParamError``, so that no path is built from an unchecked wire value."""
    return Path(data_dir) / "kd" / keys.check_param("workspace", workspace) / "samples.npz"


@dataclass
class KdStore:
    workspace: str
    episode: list[str] = field(default_factory=list)
    step: list[int] = field(default_factory=list)
    lmd: list[np.ndarray] = field(default_factory=list)
    phi: list[float] = field(default_factory=list)
    target: list[np.ndarray] = field(default_factory=list)
    """canonical frame, float32 (13,)"""
    safe: list[np.ndarray] = field(default_factory=list)
    """canonical frame, bool (13,)"""
    meta: dict = field(default_factory=dict)
    """rounds done, teacher queries, the collection's config, the models it came from"""
    _ids: set[str] = field(default_factory=set, repr=False)

    def __len__(self) -> int:
        return len(self.episode)

    def ids(self) -> list[str]:
        return [f"{e}/{s}" for e, s in zip(self.episode, self.step)]

    def add(self, episode: str, step: int, lmd, phi: float, target, safe) -> bool:
        """Add one sample unless its id is there; True when added."""
        sid = f"{episode}/{step}"
        if sid in self._ids:
            return False
        self._ids.add(sid)
        self.episode.append(episode)
        self.step.append(int(step))
        self.lmd.append(np.asarray(lmd, dtype=np.float32))
        self.phi.append(float(phi))
        self.target.append(np.asarray(target, dtype=np.float32))
        self.safe.append(np.asarray(safe, dtype=bool))
        return True

    def arrays(self) -> dict[str, np.ndarray]:
        n = len(self)
        return {"episode": np.array(self.episode, dtype=str), "step": np.array(self.step, dtype=np.int64),
                "lmd": np.array(self.lmd, dtype=np.float32).reshape(n, -1) if n else np.zeros((0, 50), np.float32),
                "phi": np.array(self.phi, dtype=np.float64),
                "target": np.array(self.target, dtype=np.float32).reshape(n, 13),
                "safe": np.array(self.safe, dtype=bool).reshape(n, 13)}

    def save(self, path: str | Path) -> Path:
        arrays = self.arrays()
        head = json.dumps({"format": FORMAT, "workspace": self.workspace, "meta": self.meta})
        return write_atomic(path, lambda f: np.savez(f, header=np.array(head), **arrays))

    @classmethod
    def load(cls, path: str | Path, workspace: str) -> "KdStore":
        try:
            heads = npz.shapes(path)
        except npz.NpzHeaderError:
            raise StoreError(f"{path} is not a distillation data set (not an .npz archive)") from None
        if npz.rows(heads, "step") > MAX_KD_SAMPLES or npz.nbytes(heads) > MAX_ARTEFACT_BYTES:
            raise StoreError(f"{path} claims {npz.rows(heads, 'step')} samples and {npz.nbytes(heads)} bytes, over the limits "
                             f"of {MAX_KD_SAMPLES} samples and {MAX_ARTEFACT_BYTES} bytes")
        try:
            with np.load(path, allow_pickle=False) as z:
                head = json.loads(str(z["header"]))
                arr = {k: z[k] for k in ("episode", "step", "lmd", "phi", "target", "safe")}
        except FileNotFoundError:
            raise
        except Exception as exc:  # a corrupt or foreign file: say which, never half-load it
            raise StoreError(f"{path} is not a distillation data set ({type(exc).__name__})") from None
        if head.get("format") != FORMAT or head.get("workspace") != workspace:
            raise StoreError(f"{path} holds {head.get('format')!r} of {head.get('workspace')!r}, not {FORMAT} of {workspace!r}")
        st = cls(workspace=workspace, meta=head.get("meta", {}))
        for i in range(len(arr["step"])):
            st.add(str(arr["episode"][i]), int(arr["step"][i]), arr["lmd"][i], float(arr["phi"][i]), arr["target"][i], arr["safe"][i])
        return st

    @classmethod
    def open(cls, data_dir: str | Path, workspace: str) -> "KdStore":
        """The store of a workspace, empty if it has none yet."""
        try:
            return cls.load(store_path(data_dir, workspace), workspace)
        except FileNotFoundError:
            return cls(workspace=workspace)
