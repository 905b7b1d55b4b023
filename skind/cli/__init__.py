"""The ``skind`` command line: each module of this package registers its subcommands.

A module exposes ``register(subparsers)``; each subcommand sets ``func(args) -> int`` (the exit
status). Errors that skind raises on purpose (:class:`~skind.errors.SkindError`) are printed as
one clear line on stderr with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from skind.errors import SkindError

#: modules that register subcommands, in help order.
COMMAND_MODULES = (
    "skind.cli.daemon",
    "skind.cli.client",
    "skind.cli.skin",
    "skind.cli.bench",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="skind", description="Real-time control daemon for a skin-covered robot arm."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``skind`` command; return its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status: int = args.func(args)
    except SkindError as exc:
        print(f"skind {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return status
