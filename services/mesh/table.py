"""The one table of the mesh's services: a new service is one row here.

Read by the CLI (``lmdpgn serve NAME``), by ``processes.up`` (what ``make up`` starts, in this
order) and by the runtime's "is it running?" hint. Importing this module imports no service:
each row names the function that runs it, imported only when it starts.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

DEFAULT_WORKSPACES = ["apartment", "office", "house"]
"""the built-in workspaces: what ``make up`` hosts and the demo trains on"""


@dataclass(frozen=True)
class ServiceRow:
    name: str
    """the service's name on the mesh (liveliness ``alive/{name}/{instance}``, health), its CLI
    name (``lmdpgn serve {name}``) and its process name under ``run/``"""
    segment: str
    """the first key segment of its endpoints (``embed/{ws}/fpv`` -> ``embed``)"""
    main: str
    """``module:function`` taking ``(MeshConfig, argparse.Namespace)`` and returning an exit code"""
    doc: str
    in_up: bool = True
    """started by ``make up`` / ``lmdpgn up``"""
    up_args: Callable[[list[str]], list[str]] = field(default=lambda workspaces: [])
    """the ``serve`` arguments ``up`` gives it, from the workspaces to host"""
    hint: str = ""
    """the ``serve`` arguments a person should type, for hints (default: the name)"""

    def run(self, cfg, args: argparse.Namespace) -> int:
        module, fn = self.main.split(":")
        return int(getattr(importlib.import_module(module), fn)(cfg, args) or 0)

    @property
    def serve_hint(self) -> str:
        return f"lmdpgn serve {self.hint or self.name}"


SERVICES: list[ServiceRow] = [
    ServiceRow("sim", "sim", "services.sim.service:run", "occupancy-grid worlds, images, local maps, episodes",
               up_args=lambda ws: ["--workspace", *ws], hint="sim --workspace NAME"),
    ServiceRow("oracle", "oracle", "services.oracle.service:run", "geodesics, rewards, best actions (training only)"),
    ServiceRow("embedding", "embed", "services.embedding.service:run", "place classifiers: FPV and LMD embeddings"),
    ServiceRow("teacher", "teacher", "services.teacher.service:run", "NNQL teacher: Q values, ranks, greedy actions"),
    ServiceRow("distill", "kd", "services.distill.service:run", "transfer module: the distillation data set"),
    ServiceRow("student", "student", "services.student.service:run", "a student MLP on local map descriptors",
               up_args=lambda ws: ["--name", "mlp"], hint="student --name NAME"),
    ServiceRow("evaluate", "eval", "services.evaluate.service:run", "scores any planner on the fixed test episodes (Table I)"),
]


def by_name(name: str) -> ServiceRow:
    for row in SERVICES:
        if row.name == name:
            return row
    raise KeyError(f"no service {name!r}; the services are {', '.join(r.name for r in SERVICES)}")


def by_segment(segment: str) -> ServiceRow | None:
    return next((r for r in SERVICES if r.segment == segment), None)
