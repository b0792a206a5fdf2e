"""The student's jobs on the mesh: fetch the distillation data set (``kd/{ws}/dataset``, paged)
and train on it (``lmdpgn train student``)."""

from __future__ import annotations

import numpy as np

from protocol import keys
from protocol.distill import DatasetRequest
from services.mesh.runtime import ask
from services.student import train

PAGE = 4096
FIRST_PAGE_TIMEOUT_S = 300.0
"""seconds for the first page: the transfer module merges the whole data set before it answers it (about
30 s for 24,650 samples of 600 dims on an idle core here, and over 60 s on a loaded machine)"""


def fetch_dataset(session, workspace: str, merged: bool = True, prefix: str | None = None,
                  max_pages: int = 10_000) -> dict[str, np.ndarray]:
    """Every sample of ``kd/{ws}/dataset`` as arrays: lmd, target, safe (canonical frame), merged, ids."""
    rows, offset = [], 0
    for _ in range(max_pages):
        page = ask(session, keys.KD_DATASET, DatasetRequest(offset=offset, limit=PAGE, merged=merged),
                   timeout=FIRST_PAGE_TIMEOUT_S if offset == 0 else 60.0, prefix=prefix, workspace=workspace)
        rows.extend(page.samples)
        if page.next_offset is None:
            break
        offset = page.next_offset
    d = len(rows[0].lmd.to_numpy()) if rows else 50
    return {"lmd": np.array([s.lmd.to_numpy() for s in rows], dtype=np.float32).reshape(len(rows), d),
            "target": np.array([s.target.to_numpy() for s in rows], dtype=np.float32).reshape(len(rows), 13),
            "safe": np.array([s.safe.to_numpy() for s in rows], dtype=bool).reshape(len(rows), 13),
            "merged": np.array([s.merged for s in rows], dtype=np.int64),
            "ids": [f"{s.episode}/{s.step}" for s in rows]}


def train_student(session, config: train.Config, prefix: str | None = None) -> train.StudentResult:
    data = fetch_dataset(session, config.workspace, merged=not config.raw, prefix=prefix)
    result = train.train(config, data["lmd"], data["target"], data["safe"],
                         meta={"dataset": {"merged": not config.raw, "samples": len(data["ids"]),
                                           "raw_samples": int(data["merged"].sum())}})
    result["raw_samples"] = int(data["merged"].sum())
    return result
