"""The ``skind`` command line: each module of this package registers its subcommands.

A module exposes ``register(subparsers)``; each subcommand sets ``func(args) -> int`` (the exit
status). ``--log-level`` (before or after the command) and ``--version`` apply to every
command; logging is configured once here (:mod:`skind.runtime.logs`). Errors that skind raises
on purpose (:class:`~skind.errors.SkindError`) are printed as one clear line on stderr with
exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys
from collections.abc import Sequence

from skind.errors import SkindError
from skind.runtime import logs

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
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    level_help = f"log level (default: ${logs.ENV_VAR}, else {logs.DEFAULT_LEVEL})"
    parser.add_argument("--log-level", choices=tuple(logs.LEVELS), help=level_help)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    # also after the command: SUPPRESS leaves the value given before it unless one follows
    for command in sub.choices.values():
        command.add_argument(
            "--log-level", choices=tuple(logs.LEVELS), default=argparse.SUPPRESS, help=level_help
        )
    return parser


def _version() -> str:
    try:
        return importlib.metadata.version("skind")
    except importlib.metadata.PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``skind`` command; return its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        logs.configure(args.log_level)
        status: int = args.func(args)
    except SkindError as exc:
        print(f"skind {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return status
