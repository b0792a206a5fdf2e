"""The teacher on the mesh: ``teacher/{ws}/ranks`` and ``teacher/{ws}/act``.

A request carries a batch of states, as 600-dim FPV embeddings or as first-person images (the
teacher then asks ``embed/{ws}/fpv``), and their safe masks (robot frame). ``act`` draws from the
rank targets at T = 0.2 unless the request says otherwise (T = 0: greedy; protocol/teacher.py). The model of a
workspace is ``{data_dir}/models/{ws}/teacher.npz`` (written by ``lmdpgn train teacher``), read
on first use and again whenever the file changes, so that a teacher trained while the service
runs is served without a restart. Wiring only: the logic is nnql.py and ranks.py.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from protocol import keys
from protocol.actions import NUM_ACTIONS
from protocol.common import NDArray
from protocol.embedding import FpvEmbedRequest
from protocol.limits import MAX_BATCH, MAX_TEACHER_PAIRS
from protocol.teacher import TEACHER_ACT_TEMPERATURE, ActReply, ActRequest, RanksReply, RanksRequest
from services.core.draws import choose
from services.core.reloading import FileCache
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import (
    NoReply,
    RemoteError,
    Service,
    ServiceError,
    ask,
    check_array,
    wait_for_signal,
)
from services.teacher.nnql import NNQL, NNQLError
from services.teacher.ranks import best_safe_action, rank_targets, safe_ranks
from services.teacher.train import teacher_path

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

class Teacher:
    def __init__(self, session, data_dir: str | Path = "data", prefix: str | None = None):
        self.session = session
        self.data_dir = Path(data_dir)
        self.prefix = prefix
        self._files: FileCache[tuple[NNQL, dict]] = FileCache()
        self.on_new_workspace = lambda name: None
        self.rng = np.random.default_rng()
        self._rng_lock = threading.Lock()

    def model(self, workspace: str) -> tuple[NNQL, dict]:
        path = teacher_path(self.data_dir, workspace)
        try:
            nnql, meta = self._files.get(workspace, path, NNQL.load)
        except FileNotFoundError:
            raise ServiceError("not_ready", f"no teacher for {workspace!r} yet: run "
                               f"`lmdpgn train teacher --workspace {workspace}`") from None
        except NNQLError as exc:
            log.warning("cannot load %s: %s", path, exc)
            raise ServiceError("not_ready", f"the teacher of {workspace!r} cannot be read; retrain it with "
                               f"`lmdpgn train teacher --workspace {workspace}`") from None
        if self._files.first_time(workspace):
            log.info("serving %s: %d centres, %s episodes", path, nnql.n_centres, meta.get("episodes"))
            self.on_new_workspace(workspace)
        return nnql, meta

    def _states(self, req: RanksRequest, workspace: str, nnql: NNQL, meta: dict) -> tuple[np.ndarray, np.ndarray]:
        safe = check_array(req.safe, "safe", "bool", ("N", NUM_ACTIONS), n=(1, MAX_BATCH))
        n = safe.shape[0]
        if n * nnql.n_centres > MAX_TEACHER_PAIRS:  # every state is compared with every centre
            raise ServiceError("bad_request", f"{n} states against this teacher's {nnql.n_centres} centres are over the limit of "
                               f"{MAX_TEACHER_PAIRS} state-centre pairs per request: send at most "
                               f"{MAX_TEACHER_PAIRS // nnql.n_centres} states at a time", "safe")
        if req.states is not None:
            x = check_array(req.states, "states", ("float32", "float64"), (n, nnql.config.dim), why=" to match safe")
            if not np.isfinite(x).all():
                raise ServiceError("bad_request", "states must be finite numbers", "states")
            return x.astype(np.float32), safe
        shape = req.images.array.shape if req.images.format == "raw" else [1, 0, 0, 3]
        count = shape[0] if len(shape) == 4 else 1  # a single (H, W, 3) raw image is one image
        if count != n:
            raise ServiceError("bad_request", f"{count} images but {n} safe masks", "images")
        try:
            reply = ask(self.session, keys.EMBED_FPV, FpvEmbedRequest(images=req.images), timeout=30.0,
                        prefix=self.prefix, workspace=workspace)
        except RemoteError as exc:
            code = "bad_request" if exc.code.value == "bad_request" else "not_ready"
            raise ServiceError(code, f"the embedding service refused the images: {exc.error.message}",
                               exc.field or "images") from None
        except NoReply:
            raise ServiceError("not_ready", f"no embedding service answers for {workspace!r}: start "
                               "`lmdpgn serve embedding`") from None
        trained_on = meta.get("embedding_model")
        if trained_on and reply.model and reply.model != trained_on:
            raise ServiceError("not_ready", f"the teacher of {workspace!r} was trained on embedding {trained_on} but "
                               f"the embedding service answers with {reply.model}: retrain it with "
                               f"`lmdpgn train teacher --workspace {workspace}`")
        return np.array(reply.rre.to_numpy(), dtype=np.float32), safe

    def ranks(self, req: RanksRequest, workspace: str) -> RanksReply:
        nnql, meta = self.model(workspace)
        x, safe = self._states(req, workspace, nnql, meta)
        q = nnql.q_values(x)
        r = safe_ranks(q, safe)
        return RanksReply(q=NDArray.of(q.astype(np.float32)), ranks=NDArray.of(r.astype(np.int16)),
                          targets=NDArray.of(rank_targets(r).astype(np.float32)))

    def act(self, req: ActRequest, workspace: str) -> ActReply:
        temperature = TEACHER_ACT_TEMPERATURE if req.temperature is None else req.temperature
        n = check_array(req.safe, "safe", "bool", ("N", NUM_ACTIONS), n=(1, MAX_BATCH)).shape[0]
        draws = None
        if req.draws is not None:
            draws = check_array(req.draws, "draws", "float64", (n,), why=", one per state")
            if not np.all((draws >= 0) & (draws < 1)):
                raise ServiceError("bad_request", "draws must lie in [0, 1)", "draws")
        nnql, meta = self.model(workspace)
        x, safe = self._states(req, workspace, nnql, meta)
        q = nnql.q_values(x)
        if temperature == 0:
            return ActReply(actions=best_safe_action(q, safe).tolist())
        if draws is None:
            with self._rng_lock:  # a Generator is not safe to share between worker threads
                draws = self.rng.random(n)
        actions, _ = choose(rank_targets(safe_ranks(q, safe)), safe, temperature, draws)
        return ActReply(actions=actions.tolist())


def serve_teacher(svc: Service, teacher: Teacher) -> None:
    """Declare the teacher's endpoints (every workspace) on ``svc``."""
    teacher.on_new_workspace = lambda name: svc.workspaces.append(name)
    svc.serve(keys.TEACHER_RANKS, teacher.ranks)
    svc.serve(keys.TEACHER_ACT, teacher.act)
    svc.ready()


def main(cfg: MeshConfig, data_dir: str = "data") -> int:
    import torch

    torch.set_num_threads(1)  # one request at a time per endpoint; leave a core to the others
    session = open_session(cfg)
    teacher = Teacher(session, data_dir, cfg.prefix)
    with Service(session, "teacher", prefix=cfg.prefix) as svc:
        serve_teacher(svc, teacher)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve teacher [--data-dir D]`` (services/mesh/table.py)."""
    return main(cfg, data_dir=args.data_dir)
