"""Trainer configs on the command line: one dataclass per trainer, one helper for every parser.

A trainer's ``Config`` is a dataclass whose fields carry a docstring underneath (as in CleanRL).
``add_config_args`` puts every field on an argparse parser as ``--{prefix}{field-name}`` with
that docstring and the default as its help; ``config_from_args`` builds the dataclass back.
Fields a command sets itself (the workspace, the data folder) are passed in ``skip`` and given
to ``config_from_args`` as overrides.

Ranges: a Config may say the range of its numeric fields in a class attribute
``RANGES: ClassVar[dict[str, tuple[lo, hi]]]``; the flag then refuses a value outside it in one
sentence (exit code 2) and its help says ``(default D, lo..hi)``. A float flag refuses nan and inf
whether or not it has a range.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import typing


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (attribute docstrings, read from source)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (frozen app): the help is the default alone
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr) \
                and isinstance(getattr(nxt, "value", None), ast.Constant) and isinstance(nxt.value.value, str):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _kind(cls: type, f: dataclasses.Field):
    hints = typing.get_type_hints(cls)
    t = hints.get(f.name, str)
    if t is bool:
        return _bool, None
    if typing.get_origin(t) is typing.Literal:
        return type(typing.get_args(t)[0]), list(typing.get_args(t))
    if t in (int, float, str):
        return t, None
    return str, None


def _number(kind: type, lo=None, hi=None):
    """An argparse type for ``kind`` (int or float): finite, and within [lo, hi] when given."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'a whole number' if kind is int else 'a number'}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text} is not a finite number")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text} is outside {_span(lo, hi)}")
        return value

    parse.__name__ = kind.__name__
    return parse


def whole_number(lo: int, hi: int):
    """An argparse type: a whole number in [lo, hi], refused in one sentence otherwise."""
    return _number(int, lo, hi)


def finite_number(lo: float, hi: float):
    """An argparse type: a finite number in [lo, hi], refused in one sentence otherwise."""
    return _number(float, lo, hi)


def _bound(x) -> str:
    return "" if x is None else str(x) if isinstance(x, int) else f"{x:g}"  # 2^63 - 1 in full, not 9.22337e+18


def _span(lo, hi) -> str:
    return f"{_bound(lo)}..{_bound(hi)}"


def add_config_args(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, prefix: str = "",
                    skip: tuple[str, ...] = ()) -> None:
    """``--{prefix}{field}`` for every field of the dataclass ``cls`` not in ``skip``, its range
    from ``cls.RANGES`` (see the module docstring)."""
    docs = field_docs(cls)
    ranges = getattr(cls, "RANGES", {})
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind, choices = _kind(cls, f)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        metavar = None if choices else ("BOOL" if kind is _bool else kind.__name__.upper())
        span = ""
        if kind in (int, float) and not choices:
            lo, hi = ranges.get(f.name, (None, None))
            span = f", {_span(lo, hi)}" if f.name in ranges else ""
            kind = _number(kind, lo, hi)
        parser.add_argument(f"--{prefix}{f.name.replace('_', '-')}", dest=f"{prefix.replace('-', '_')}{f.name}",
                            type=kind, choices=choices, default=default, metavar=metavar,
                            help=f"{docs.get(f.name, f.name)} (default {default!r}{span})".replace("%", "%%"))


def config_from_args(cls: type, args: argparse.Namespace, prefix: str = "", **overrides):
    """The dataclass ``cls`` from the flags ``add_config_args`` declared, plus ``overrides``."""
    values = {}
    for f in dataclasses.fields(cls):
        dest = f"{prefix.replace('-', '_')}{f.name}"
        if f.name in overrides:
            values[f.name] = overrides[f.name]
        elif hasattr(args, dest):
            values[f.name] = getattr(args, dest)
    return cls(**values)


def parse_config(cls: type, argv: list[str] | None = None):
    """A ``cls`` from ``--field value`` arguments alone (for running a trainer module by hand)."""
    p = argparse.ArgumentParser(description=(inspect.getmodule(cls).__doc__ or "").split("\n")[0] or None, allow_abbrev=False)
    add_config_args(p, cls)
    return config_from_args(cls, p.parse_args(argv))
