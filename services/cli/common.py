"""What every ``lmdpgn`` command shares: the parser, argument types and groups, the mesh session,
the check that a workspace is served, and the one-line answer."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys

from protocol.limits import MAX_SEED
from services.core.configs import finite_number, whole_number
from services.mesh.config import MeshConfig


class UsageError(Exception):
    """A person's mistake at the command line: one sentence, exit code 2."""


class Parser(argparse.ArgumentParser):
    """argparse with abbreviations off (``--episode`` is not ``--episodes``) and a mistake said in
    one line, naming ``--help``, instead of the usage block (exit code 2, as argparse)."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


int_range = whole_number
"""An argparse type: a whole number in [lo, hi], else one sentence saying the range."""
float_range = finite_number
"""An argparse type: a finite number in [lo, hi], else one sentence saying the range."""

SEED = int_range(0, MAX_SEED)
"""--seed of every command: one bound across the contract (protocol/limits.py MAX_SEED)"""


def floats(text: str, n: int, usage: str) -> tuple[float, ...]:
    """``n`` finite comma-separated numbers, else UsageError(``usage``)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(usage) from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UsageError(usage)
    return values


def robot_name(text: str) -> str:
    """A shipped robot profile's name (``lmdpgn sim robots``)."""
    from services.sim.robot import shipped_name

    try:
        return shipped_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def planner_name(text: str) -> str:
    from protocol.keys import check_param

    if text in ("random", "oracle", "teacher"):
        return text
    if text.startswith(("student:", "ppo:")):
        try:
            check_param("name", text.split(":", 1)[1])
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: choose random, oracle, teacher, student:NAME or ppo:NAME")


def add_json(p: argparse.ArgumentParser, help: str = "print one JSON object") -> None:
    p.add_argument("--json", action="store_true", help=help)


def add_workspace(p: argparse.ArgumentParser, help: str, **kw) -> None:
    p.add_argument("--workspace", required=kw.pop("required", True), help=help, **kw)


def add_data_dir(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--data-dir", default="data", help=help)


def mesh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mesh")
    g.add_argument("--connect", help="Zenoh endpoints to connect to, comma-separated (env LMDPGN_CONNECT; default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", help="Zenoh endpoints to listen on, comma-separated (env LMDPGN_LISTEN)")
    g.add_argument("--zenoh-config", help="a Zenoh JSON5 config file, e.g. deploy/zenoh/router.json5 (env LMDPGN_ZENOH_CONFIG)")
    g.add_argument("--prefix", help="key prefix (env LMDPGN_PREFIX; default lmdpgn)")
    g.add_argument("--give-up-after", type=float_range(0, 3600), default=55.5, metavar="S",
                   help="seconds to wait in all for a service lost in the middle of a job, in a back-off of 0.5, 1, 2, "
                        "4, then 8 s, before giving up with exit code 1 (default 55.5, 0..3600)")
    g.add_argument("--secure", metavar="DIR", help="the secure profile (TLS, mutual certificates, passwords, access control) "
                   "with the credentials of `make certs` in DIR, 1 for deploy/certs/out (env LMDPGN_SECURE)")
    g.add_argument("--principal", help="secure profile: whose credentials a tool presents (env LMDPGN_PRINCIPAL; default "
                   "the command's own: a service its name, a trainer its service's, others operator)")


def own_principal(a: argparse.Namespace) -> str | None:
    """The principal a command runs as by default: a service is its own, a job its service's."""
    from services.mesh import secure

    name = getattr(a, "name", None) or "mlp"
    if a.cmd == "serve":
        return secure.service_principal(a.service, name)
    if a.cmd == "train":
        return secure.student_principal(name) if a.what == "student" else {"embedding": "embedding", "teacher": "teacher"}.get(a.what)
    return {"router": secure.ROUTER, "distill": "distill"}.get(a.cmd)


def mesh_config(a: argparse.Namespace) -> MeshConfig:
    cfg = MeshConfig.from_env(connect=a.connect, listen=a.listen, config_file=a.zenoh_config, prefix=a.prefix,
                              secure=a.secure, principal=a.principal)
    if a.cmd in ("serve", "router") or not cfg.principal:  # a service presents its own credentials, always
        cfg.principal = own_principal(a)
    return cfg


@contextlib.contextmanager
def mesh_session(a: argparse.Namespace):
    """A client session on the mesh for one command, closed however the command ends."""
    from services.mesh.config import open_session

    session = open_session(mesh_config(a))
    try:
        yield session
    finally:
        session.close()


def check_served(session, prefix: str | None, workspace: str) -> None:
    """Raise UsageError unless a simulator on the mesh serves ``workspace``, naming the workspaces
    that are served and what to start."""
    import difflib

    from protocol import keys
    from protocol.sim import InfoRequest
    from services.mesh.runtime import NoReply, RemoteError, ask
    from services.sim.workspaces import WorkspaceError, check_name, known_names

    try:
        ask(session, keys.SIM_INFO, InfoRequest(include_grid=False), timeout=10.0, prefix=prefix, workspace=workspace)
        return
    except ValueError as exc:  # not a name that can go into a key
        raise UsageError(f"--workspace: {exc}") from None
    except (NoReply, RemoteError) as exc:
        cause = exc
    from services.mesh.processes import hosted_workspaces

    served = sorted(hosted_workspaces(session, prefix))
    try:
        check_name(workspace)
        start = f"host it with `lmdpgn up --workspace {workspace}`"
    except WorkspaceError:
        close = difflib.get_close_matches(workspace, served + known_names(), n=1)
        start = ((f"did you mean {close[0]!r}? " if close else "") + "to host a workspace: `lmdpgn up --workspace NAME` "
                 f"(NAME one of {', '.join(known_names())}, or a workspace YAML file)")
    if workspace in served:  # served, yet its info did not answer
        raise UsageError(f"the simulator of {workspace!r} does not answer ({cause}); see `lmdpgn status`")
    now = f"served now: {', '.join(served)}" if served else "no simulator is on the mesh"
    raise UsageError(f"no simulator serves workspace {workspace!r} ({now}); {start}")


def print_result(a: argparse.Namespace, result: dict, line: str) -> int:
    print(json.dumps(result) if a.json else line)
    return 0


def name_process(service: str) -> None:
    """Name this process ``lmdpgn-{service}`` (``lmdpgn-embed`` for the embedding service: a
    process name has 15 characters), so that ``ps``, ``top`` and ``pgrep lmdpgn`` find the
    services, which run as ``python -m services.cli``; the command line stays visible after it."""
    try:
        import setproctitle
    except ImportError:  # an install without it: the services still run, under python's name
        return
    name = "lmdpgn-" + {"embedding": "embed"}.get(service, service)
    setproctitle.setproctitle(" ".join([name, *sys.argv[1:]]))
    setproctitle.setthreadtitle(name)  # the kernel's name of the process (comm), which pgrep matches


def check_out(path: str, suffixes: tuple[str, ...] = (".png",)) -> None:
    """Refuse an output file whose folder does not exist, or of another kind than ``suffixes``."""
    from pathlib import Path

    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise UsageError(f"--out {path}: the file must end in {' or '.join(suffixes)}")
    if not out.parent.is_dir():
        raise UsageError(f"--out {path}: the folder {out.parent} does not exist (create it first)")
    if out.is_dir():
        raise UsageError(f"--out {path} is a folder; give a file name")


def file_problem(exc: Exception) -> bool:
    """Is ``exc`` the error of a file a person gave (workspace YAML, map image, trained artefact,
    data set)? Their modules are imported only once something was raised."""
    if not type(exc).__module__.startswith("services."):
        return False
    from services.distill.store import StoreError
    from services.embedding.artefacts import ArtefactError
    from services.sim.maps import MapError
    from services.sim.robot import RobotError
    from services.sim.workspaces import WorkspaceError
    from services.teacher.nnql import NNQLError

    return isinstance(exc, (WorkspaceError, MapError, RobotError, ArtefactError, NNQLError, StoreError))
