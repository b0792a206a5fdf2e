"""The docs/results page an experiment writes (its ``--out PATH``): a title, the exact command
that made it in a fenced block, then what the experiment printed.

Everything printed to stdout inside ``results_page(...)`` goes to the terminal as before and onto
the page, in a ``text`` fence; what the experiment hands to ``page.markdown(text)`` (a table it
builds in markdown) is printed too and goes onto the page as markdown. The page is written only
when the block ends without an exception: an aborted run leaves the last good page alone.

    ap = argparse.ArgumentParser(...)
    page.add_out_option(ap, "measure_oracle")
    a = ap.parse_args()
    with page.results_page(a.out, TITLE, "benchmarks.experiments.measure_oracle") as out:
        print(...)
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from benchmarks.harness import ROOT

RESULTS = ROOT / "docs" / "results"
"""where the pages go by default"""
MESH_VARIABLES = ("LMDPGN_CONNECT", "LMDPGN_LISTEN", "LMDPGN_PREFIX", "LMDPGN_ZENOH_CONFIG", "LMDPGN_SECURE",
                  "LMDPGN_PRINCIPAL")
"""the environment an experiment reads its mesh from (MeshConfig.from_env): part of its command"""


def add_test_options(ap: argparse.ArgumentParser) -> None:
    """``--episodes`` (200), ``--seed`` of the test starts (0, the demo's) and ``--json``: how an experiment
    that scores planners on the test starts is asked."""
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="seed of the test starts (default 0, the demo's)")
    ap.add_argument("--json", action="store_true")


def add_out_option(ap: argparse.ArgumentParser, name: str) -> None:
    """``--out PATH``, default docs/results/{name}.md."""
    ap.add_argument("--out", type=Path, default=RESULTS / f"{name}.md", metavar="PATH",
                    help=f"the results page to write (default docs/results/{name}.md)")


def command_line(module: str, argv: list[str] | None = None) -> str:
    """``python -m MODULE ARGS`` as this process was started (``argv``: default sys.argv[1:]),
    preceded by the LMDPGN_* variables that choose the mesh, where set."""
    env = [f"{k}={shlex.quote(os.environ[k])}" for k in MESH_VARIABLES if os.environ.get(k)]
    args = sys.argv[1:] if argv is None else argv
    return " ".join([*env, "python", "-m", module, *map(shlex.quote, args)])


def fenced(text: str, info: str = "") -> str:
    """``text`` in a fence of backticks longer than any run of backticks inside it."""
    ticks = "```"
    while ticks in text:
        ticks += "`"
    return f"{ticks}{info}\n{text.rstrip()}\n{ticks}\n"


def render(title: str, commands: str, blocks: list[tuple[str, str]]) -> str:
    """The page: ``# title``, the command(s) in a ``sh`` fence, then each block, ``("text", ...)``
    fenced and ``("markdown", ...)`` as it is."""
    out = [f"# {title}\n", fenced(commands, "sh")]
    for kind, text in blocks:
        if text.strip():
            out.append(fenced(text, "text") if kind == "text" else text.rstrip() + "\n")
    return "\n".join(out)


class Page:
    """What an experiment prints, kept for its page (a file-like object that tees stdout)."""

    def __init__(self, stream):
        self._stream = stream
        self.blocks: list[tuple[str, str]] = []

    def write(self, s: str) -> int:
        self._stream.write(s)
        if self.blocks and self.blocks[-1][0] == "text":
            self.blocks[-1] = ("text", self.blocks[-1][1] + s)
        else:
            self.blocks.append(("text", s))
        return len(s)

    def flush(self) -> None:
        self._stream.flush()

    def isatty(self) -> bool:
        return self._stream.isatty()

    def markdown(self, text: str) -> None:
        """Print ``text`` and put it on the page as markdown."""
        self._stream.write(text.rstrip() + "\n")
        self._stream.flush()
        self.blocks.append(("markdown", text))


@contextmanager
def results_page(out: Path | str, title: str, module: str, argv: list[str] | None = None) -> Iterator[Page]:
    """Tee stdout onto the page of ``title`` written to ``out`` when the block ends without an
    exception; the page's command is ``command_line(module, argv)``."""
    page = Page(sys.stdout)
    sys.stdout = page
    try:
        yield page
    finally:
        sys.stdout = page._stream
    write(out, render(title, command_line(module, argv), page.blocks))


def write(out: Path | str, text: str) -> Path:
    """Write ``text`` to ``out`` (its folder made), atomically (a reader never sees half a page)."""
    from services.core.atomic import write_atomic

    path = write_atomic(out, lambda f: f.write(text.encode()))
    print(f"wrote {path}", file=sys.stderr)
    return path
