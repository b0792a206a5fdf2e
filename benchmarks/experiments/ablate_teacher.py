"""Ablations of the teacher's settings through the running mesh (`make up`), by hand:

    python -m benchmarks.experiments.ablate_teacher --workspace house --seed 1 --set k=2 --set h=0.1 --set success_bonus=0

Each `--set` is one run: the default train.Config with that one field changed (`--set default` is
the default itself), trained through the mesh into a scratch folder (never data/models/), then
scored on the fixed test starts by the table in this process (images embedded by embed/{ws}/fpv),
so that the served teacher is left alone. One JSON line per run, also written as a results page
(``--out``, default docs/results/ablate_teacher.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile

import numpy as np

from benchmarks import page
from protocol import keys
from protocol.embedding import FpvEmbedRequest
from protocol.sim import ObserveSpec
from services.evaluate.episodes import evaluate
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import ask
from services.teacher import train
from services.teacher.jobs import MeshEnv
from services.teacher.nnql import NNQL

TITLE = "Ablations of the teacher's settings"


@dataclasses.dataclass
class TablePlanner:
    """Greedy safe action of a teacher table held in this process."""

    session: object
    workspace: str
    table: NNQL
    prefix: str | None
    name: str = "teacher-ablation"
    observe: ObserveSpec = dataclasses.field(default_factory=lambda: ObserveSpec(fpv=True, fpv_size=64, local_map=False))

    def act(self, states, obs, index):
        rre = ask(self.session, keys.EMBED_FPV, FpvEmbedRequest(images=obs.fpv), timeout=60.0, prefix=self.prefix,
                  workspace=self.workspace).rre.to_numpy()
        safe = np.array([s.safe for s in states], dtype=bool)
        return self.table.greedy(np.array(rre, dtype=np.float32), safe).tolist()


def _value(field: dataclasses.Field, text: str):
    kind = {"int": int, "float": float, "str": str}.get(str(field.type), float)
    return kind(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    ap.add_argument("--workspace", default="house")
    ap.add_argument("--seed", type=int, default=1, help="training seed (default 1)")
    ap.add_argument("--set", action="append", default=[], help="FIELD=VALUE of train.Config, or 'default'")
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=1)
    page.add_out_option(ap, "ablate_teacher")
    a = ap.parse_args()
    cfg = MeshConfig.from_env()
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.ablate_teacher"):
        run(a, cfg, session)


def run(a: argparse.Namespace, cfg: MeshConfig, session) -> None:
    fields = {f.name: f for f in dataclasses.fields(train.Config)}
    for setting in a.set or ["default"]:
        over = {}
        if setting != "default":
            name, text = setting.split("=", 1)
            over[name] = _value(fields[name], text)
        with tempfile.TemporaryDirectory(prefix="lmdpgn-ablate-") as tmp:
            config = dataclasses.replace(train.Config(workspace=a.workspace, seed=a.seed, data_dir=tmp), **over)
            r = train.train(config, MeshEnv(session, a.workspace, cfg.prefix))
            table, _ = NNQL.load(config.model_path)
            s, _ = evaluate(session, a.workspace, TablePlanner(session, a.workspace, table, cfg.prefix), a.episodes,
                            a.test_seed, prefix=cfg.prefix)
        print(json.dumps({"workspace": a.workspace, "train_seed": a.seed, "setting": setting, "centres": r["centres"],
                          "transitions": r["transitions"], "train_seconds": round(r["train_seconds"], 1),
                          "success_rate": s["success_rate"], "success_ci95": s["success_ci95"], "spl": s["spl"]}), flush=True)


if __name__ == "__main__":
    main()
