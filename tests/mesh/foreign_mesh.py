"""The real mesh a foreign client meets, in the test's process, and the foreign student beside it.

Shared by tests/mesh/test_foreign_student_scores.py and tests/mesh/test_foreign_robot.py. Beside
conftest's simulator ('apartment'): the oracle, the embedding service over a small but real LMD
classifier trained here (40 maps per cell, 3 epochs, width 8: held-out top-1 about 0.6 in about
8 s on 2 cores), the transfer module's data set service (``kd/{ws}/dataset``) and the evaluator.
The data set is the transfer module's own collection (``services/distill/rollouts.collect``: its
episodes, epsilon, canonical frame and store) with the oracle in the teacher's seat: the target of
every visited state is the oracle's best action, one-hot. The foreign student
(examples/foreign_student/student.py) runs as its own process with ``python -I``, so that nothing
of the project is importable to it.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np

from protocol import keys
from protocol.oracle import BestActionRequest
from protocol.sim import ObserveSpec
from services.distill import rollouts
from services.distill.collect import MeshKdEnv
from services.distill.rollouts import Batch
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import Service, alive, wait_for
from tests.child import stop, wait_live

WS = "apartment"
NAME = "numpy_softmax"
"""the foreign student's name in its keys"""
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
STUDENT = EXAMPLES / "foreign_student" / "student.py"


class OracleLabels(MeshKdEnv):
    """The transfer module's ``KdEnv`` on the mesh with the oracle in the teacher's seat: ``ranks``
    answers the oracle's best action at each live episode's pose (robot frame) as a one-hot Q and
    target, so that ``collect`` drives the episodes by it (with its epsilon) and stores it. The
    episodes observe local maps only (the teacher's first-person images are not needed)."""

    @property
    def _spec(self) -> ObserveSpec:
        return ObserveSpec(fpv=False, local_map=True, local_map_size=self.config.local_map_size)

    def _batch(self, obs) -> Batch:
        self.poses = [s.pose for s in obs.states if not s.done]  # collect_round asks ranks for exactly these
        maps = np.array(obs.local_map.array.to_numpy())
        return Batch(ids=[s.episode for s in obs.states], steps=np.array([s.step for s in obs.states], dtype=np.int64),
                     safe=np.array([s.safe for s in obs.states], dtype=bool).reshape(-1, 13),
                     done=np.array([s.done for s in obs.states], dtype=bool), fpv=np.zeros((len(maps), 0), np.uint8),
                     local_map=maps)

    def ranks(self, fpv, safe):
        assert len(self.poses) == len(safe)
        best = self._ask(keys.ORACLE_BEST_ACTION, BestActionRequest(poses=self.poses)).actions
        one_hot = np.zeros((len(best), 13), np.float32)
        one_hot[np.arange(len(best)), best] = 1.0
        return one_hot, one_hot


def train_lmd_classifier(data_dir: Path) -> dict:
    """A small real LMD classifier of the apartment into ``data_dir/models``; its metrics."""
    from services.core import motion
    from services.embedding import train_lmd
    from services.embedding.places import PlaceGrid
    from services.sim import localmap
    from services.sim.workspaces import load_workspace

    ws = load_workspace(WS)
    config = train_lmd.Config(workspace=WS, data_dir=str(data_dir), epochs=3, per_class=40, val_per_class=4, threads=1,
                              width=8, augment=False)  # the quick demo profile's budget (services/demo.py), narrower

    def render(poses, kind, *, size, noise=False, seed=0):
        return localmap.render_local_map(ws, poses, size=size)

    return train_lmd.train(config, render, PlaceGrid.from_bbox(ws.free_bbox()), lambda x, y: motion.disk_fits(ws, x, y))


@contextmanager
def services(client, mesh_cfg: MeshConfig, tmp_path: Path) -> Iterator:
    """Oracle, embedding, data set service and evaluator on the mesh of ``mesh_cfg`` (whose
    simulator the caller runs), the LMD classifier trained and the data set collected into
    ``tmp_path``; yields ``client`` once all are up."""
    from services.distill.service import Datasets, serve_datasets
    from services.embedding.service import Embedder, serve_embedder
    from services.evaluate.service import Evaluator, serve_evaluator
    from services.oracle.service import Oracle, serve_oracle

    t0 = time.monotonic()
    lmd = train_lmd_classifier(tmp_path)
    print(f"LMD classifier: held-out top-1 {lmd['lmd_top1']:.3f} in {lmd['train_seconds']:.1f} s")
    assert lmd["lmd_top1"] > 0.3, lmd
    with ExitStack() as stack:
        def service(name: str) -> Service:
            return stack.enter_context(Service(open_session(mesh_cfg), name, prefix=mesh_cfg.prefix))

        oracle = service("oracle")
        serve_oracle(oracle, Oracle(oracle.session, mesh_cfg.prefix, cache_dir=None))
        serve_embedder(service("embedding"), Embedder(tmp_path))
        evaluator = service("evaluate")
        serve_evaluator(evaluator, Evaluator(evaluator.session, mesh_cfg.prefix, tmp_path))
        wait_for(client, ["sim", "oracle", "embedding", "evaluate"], timeout=30.0, prefix=mesh_cfg.prefix)
        config = rollouts.Config(workspace=WS, seed=0, episodes=64, parallel=64, step_limit=30, epsilon=0.1,
                                 data_dir=str(tmp_path))
        collected = rollouts.collect(config, OracleLabels(client, WS, config, mesh_cfg.prefix))
        print(f"data set: {collected['raw_samples']} raw samples of {collected['episodes']} episodes in "
              f"{collected['seconds']:.1f} s; mesh ready after {time.monotonic() - t0:.1f} s")
        assert collected["raw_samples"] >= 300, collected
        serve_datasets(service("distill"), Datasets(tmp_path))
        wait_for(client, ["distill"], timeout=30.0, prefix=mesh_cfg.prefix)  # its first query may come at once
        yield client


@contextmanager
def foreign_student(session, mesh_cfg: MeshConfig, tmp_path: Path, max_seconds: float = 300.0) -> Iterator[Path]:
    """The foreign student as its own process (``python -I``, from a folder of its own), once its
    token ``alive/student/{NAME}`` is up; yields its log's path. SIGTERM at the end (then SIGKILL)."""
    folder = tmp_path / "student"
    folder.mkdir()
    log = folder / "student.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-I", str(STUDENT), "--name", NAME, "--workspace", WS, "--connect",
                                 mesh_cfg.connect[0], "--prefix", mesh_cfg.prefix, "--wait", "30", "--max-seconds",
                                 f"{max_seconds:g}"], cwd=folder, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT)
    try:
        wait_live(proc, lambda: ("student", NAME) in alive(session, mesh_cfg.prefix, "student", timeout=1.0),
                  f"token alive/student/{NAME}", log.read_text, poll_s=0.1)
        yield log
    finally:
        stop(proc)
