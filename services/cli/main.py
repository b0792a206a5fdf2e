"""The ``lmdpgn`` command: run the router and services, inspect the mesh, train, evaluate.

One module per command group; this one builds the parser from them and turns what a command
raises into one sentence and an exit code: 2 for a person's mistake (a flag, a file, a service's
``bad_request``), 1 for a service that failed or was lost, a traceback only for a bug of ours.
"""

from __future__ import annotations

import argparse
import logging
import sys

from services.cli import demo, distill, embed, mesh, ranks, score, sim, train, view
from services.cli.common import Parser, UsageError, file_problem
from services.mesh.config import MeshUnreachable


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``lmdpgn`` parser. With ``command`` (the one about to run) the trainers' options of the
    other commands are left out: their Configs import torch, 2-3 s of every `lmdpgn status` here."""
    def full(name: str) -> bool:
        return command is None or command == name

    p = Parser(prog="lmdpgn", description=__doc__.split("\n\n")[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages too")
    sub = p.add_subparsers(dest="cmd", required=True)
    mesh.add(sub)
    sim.add(sub)
    score.add(sub)
    train.add(sub, full("train"))
    distill.add(sub, full("distill"))
    ranks.add(sub)
    embed.add(sub)
    demo.add(sub, full("demo"))
    view.add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(next((w for w in argv if not w.startswith("-")), None)).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from services.mesh.retry import ServiceLost, set_patience
    from services.mesh.runtime import NoReply, RemoteError

    if getattr(args, "give_up_after", None) is not None:
        set_patience(args.give_up_after)
    try:
        return int(args.fn(args) or 0)
    except (MeshUnreachable, UsageError) as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2
    except ServiceLost as exc:  # waited for a lost service through the whole back-off
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1
    except RemoteError as exc:  # the service said no: a sentence, not a traceback
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1 if exc.code.value == "internal" else 2
    except NoReply as exc:
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        if not file_problem(exc):
            raise  # a bug of ours: the traceback is what to report
        print(f"lmdpgn: {exc}", file=sys.stderr)
        return 2
