"""The transfer module on the mesh: ``kd/{ws}/dataset``, the distillation data set, paged.

The data set of a workspace is ``{data_dir}/kd/{ws}/samples.npz``, written by ``lmdpgn distill``
(which also publishes every sample on ``kd/{ws}/samples`` as it is made). It is read on first use
and again whenever the file changes; the merged set (merge.py) is computed once per version.
``merged: false`` pages through every raw sample in the order they were made. Wiring only.
"""

from __future__ import annotations

import logging
from pathlib import Path

from protocol import keys
from protocol.distill import DatasetReply, DatasetRequest
from services.core.reloading import FileCache
from services.distill.collect import kd_sample
from services.distill.merge import merge
from services.distill.store import KdStore, StoreError, store_path
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, ServiceError, wait_for_signal

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))


def _rows(st: KdStore) -> tuple[list[tuple], list[tuple]]:
    """(raw rows, merged rows) of a store, each ``(episode, step, lmd, phi, target, safe, merged)``; a
    merged row carries the id and phi of its first member."""
    a = st.arrays()
    raw = [(a["episode"][i], int(a["step"][i]), a["lmd"][i], float(a["phi"][i]), a["target"][i], a["safe"][i], 1)
           for i in range(len(st))]
    if not raw:
        return raw, []
    m = merge(a["lmd"], a["target"], a["safe"])
    first: dict[int, int] = {}
    for i, g in enumerate(m.members):
        first.setdefault(int(g), i)
    rows = [(raw[first[g]][0], raw[first[g]][1], m.lmd[g], raw[first[g]][3], m.target[g], m.safe[g], int(m.merged[g]))
            for g in range(len(m.merged))]
    return raw, rows


class Datasets:
    def __init__(self, data_dir: str | Path = "data"):
        self.data_dir = Path(data_dir)
        self._files: FileCache[tuple[list[tuple], list[tuple]]] = FileCache()
        self.on_new_workspace = lambda name: None

    def samples(self, workspace: str, merged: bool) -> list[tuple]:
        """``(episode, step, lmd, phi, target, safe, merged)`` rows of a workspace's data set."""
        path = store_path(self.data_dir, workspace)
        try:
            raw, rows = self._files.get(workspace, path, lambda p: _rows(KdStore.load(p, workspace)))
        except FileNotFoundError:
            raise ServiceError("not_ready", f"no distillation data for {workspace!r} yet: run "
                               f"`lmdpgn distill --workspace {workspace}`") from None
        except StoreError as exc:
            log.warning("%s", exc)
            raise ServiceError("not_ready", f"the data set of {workspace!r} cannot be read; collect it again "
                               f"with `lmdpgn distill --workspace {workspace}`") from None
        if self._files.first_time(workspace):
            log.info("serving the data set of %s: %d raw samples, %d merged", workspace, len(raw), len(rows))
            self.on_new_workspace(workspace)
        return rows if merged else raw

    def dataset(self, req: DatasetRequest, workspace: str) -> DatasetReply:
        rows = self.samples(workspace, req.merged)
        page = rows[req.offset:req.offset + req.limit]
        end = req.offset + len(page)
        return DatasetReply(samples=[kd_sample(workspace, r[:6], merged=r[6]) for r in page], total=len(rows),
                            next_offset=end if end < len(rows) else None)


def serve_datasets(svc: Service, datasets: Datasets) -> None:
    datasets.on_new_workspace = lambda name: svc.workspaces.append(name)
    svc.serve(keys.KD_DATASET, datasets.dataset)
    svc.ready()


def main(cfg: MeshConfig, data_dir: str = "data") -> int:
    session = open_session(cfg)
    with Service(session, "distill", prefix=cfg.prefix) as svc:
        serve_datasets(svc, Datasets(data_dir))
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve distill [--data-dir D]`` (services/mesh/table.py)."""
    return main(cfg, data_dir=args.data_dir)
