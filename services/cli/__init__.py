"""The ``lmdpgn`` command line (services/cli/main.py builds it from one module per command group)."""

from services.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
