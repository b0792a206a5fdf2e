"""A student on the mesh: ``student/{name}/{ws}/act``, local maps and safe masks to actions.

local map -> ``embed/{ws}/lmd`` (phi and the descriptor over the LMD classes, 600 to 2,400 with the defaults)
-> MLP -> probabilities over the canonical actions -> back to the robot's frame by phi
(protocol/actions.py) -> safe mask -> an action drawn at the temperature (protocol/student.py: 0.2
unless the request names one; the most probable at 0).
The model of a workspace is ``{data_dir}/models/{ws}/student-{name}.pt`` (``lmdpgn train
student``), read on first use and again whenever the file changes, so that a student trained
while the service runs is served without a restart. Wiring only: the logic is mlp.py.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from protocol import keys
from protocol.actions import NUM_ACTIONS, canonical_to_robot_actions, subgoals_m
from protocol.common import NDArray
from protocol.embedding import LmdEmbedRequest
from protocol.limits import MAX_BATCH
from protocol.student import StudentActReply, StudentActRequest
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
from services.student.mlp import ACT_TEMPERATURE, act, canonical_probs, input_dim
from services.student.train import StudentError, load_student, student_path

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

class Student:
    def __init__(self, session, name: str, data_dir: str | Path = "data", prefix: str | None = None,
                 temperature: float = ACT_TEMPERATURE):
        self.session = session
        self.name = name
        self.data_dir = Path(data_dir)
        self.prefix = prefix
        self._files: FileCache[tuple[object, dict]] = FileCache()
        self.on_new_workspace = lambda ws: None
        self.temperature = temperature
        """for requests that name none (0: the most probable safe action, the paper's rule, docs/design.md §7)"""
        self.rng = np.random.default_rng()  # for requests without draws: any robot's, not reproducible
        self._rng_lock = threading.Lock()

    def model(self, workspace: str):
        path = student_path(self.data_dir, workspace, self.name)
        try:
            model, meta = self._files.get(workspace, path, lambda p: load_student(p, workspace))
        except FileNotFoundError:
            raise ServiceError("not_ready", f"student {self.name!r} has no model for {workspace!r} yet: run "
                               f"`lmdpgn train student --workspace {workspace} --name {self.name}`") from None
        except StudentError as exc:
            log.warning("%s", exc)
            raise ServiceError("not_ready", f"student {self.name!r} of {workspace!r} cannot be read; retrain it") from None
        if self._files.first_time(workspace):
            log.info("serving %s (%s)", path, meta.get("metrics"))
            self.on_new_workspace(workspace)
        return model

    def act(self, req: StudentActRequest, name: str, workspace: str) -> StudentActReply:
        safe = check_array(req.safe, "safe", "bool", ("N", NUM_ACTIONS), n=(1, MAX_BATCH))
        n_maps = 1 if req.local_maps.format == "png" or len(req.local_maps.array.shape) == 3 else req.local_maps.array.shape[0]
        if n_maps != safe.shape[0]:
            raise ServiceError("bad_request", f"{n_maps} local maps but {safe.shape[0]} safe masks", "local_maps")
        temperature = self.temperature if req.temperature is None else req.temperature
        draws = None
        if req.draws is not None:
            draws = check_array(req.draws, "draws", "float64", (safe.shape[0],), why=", one per map")
            if not np.all((draws >= 0) & (draws < 1)):
                raise ServiceError("bad_request", "draws must lie in [0, 1)", "draws")
        elif temperature > 0:
            with self._rng_lock:  # a Generator is not safe to share between worker threads
                draws = self.rng.random(safe.shape[0])
        model = self.model(workspace)  # after the request is checked: a client's mistake is named first
        try:
            r = ask(self.session, keys.EMBED_LMD, LmdEmbedRequest(maps=req.local_maps), timeout=30.0, prefix=self.prefix,
                    workspace=workspace)
        except RemoteError as exc:
            code = "bad_request" if exc.code.value == "bad_request" else "not_ready"
            raise ServiceError(code, f"the embedding service refused the local maps: {exc.error.message}", "local_maps") from None
        except NoReply:
            raise ServiceError("not_ready", "no embedding service answers: start `lmdpgn serve embedding`") from None
        descriptors = r.rre.to_numpy()
        if descriptors.ndim != 2 or descriptors.shape[1] != input_dim(model):  # artefacts of two trainings
            raise ServiceError("not_ready", f"student {self.name!r} of {workspace!r} takes {input_dim(model)}-dim local map "
                               f"descriptors but the embedding service answers {descriptors.shape[1:]}: retrain it with "
                               f"`lmdpgn train student --workspace {workspace} --name {self.name}`")
        probs = canonical_to_robot_actions(canonical_probs(model, descriptors), np.asarray(r.phi_deg, dtype=np.float64))
        actions, p = act(probs, safe, temperature, draws)
        return StudentActReply(actions=actions.tolist(), probs=NDArray.of(p), subgoals=NDArray.of(subgoals_m(actions)))


def serve_student(svc: Service, student: Student) -> None:
    student.on_new_workspace = lambda ws: svc.workspaces.append(ws)
    svc.serve(keys.STUDENT_ACT, student.act, name=student.name)
    svc.ready()


def main(cfg: MeshConfig, name: str = "mlp", data_dir: str = "data", temperature: float = ACT_TEMPERATURE) -> int:
    import torch

    torch.set_num_threads(1)
    session = open_session(cfg)
    student = Student(session, name, data_dir, cfg.prefix, temperature)
    with Service(session, "student", instance=name, prefix=cfg.prefix) as svc:
        serve_student(svc, student)
        wait_for_signal()
    return 0


def run(cfg: MeshConfig, args) -> int:
    """``lmdpgn serve student [--name mlp] [--data-dir D] [--temperature T]`` (services/mesh/table.py)."""
    t = getattr(args, "temperature", None)
    return main(cfg, name=args.name or "mlp", data_dir=args.data_dir, temperature=ACT_TEMPERATURE if t is None else t)
