"""The one command-line contract of the three programs: subcommands registered by name and
imported only when asked for.

Each program (``engine-sim``, ``fdi-service``, ``obd-scan``) lists its subcommands as a
registry, name -> :class:`Subcommand` (``"package.module:function"`` and a one-line summary),
as python-can's ``BACKENDS`` and cantools' ``_load_subparser`` do. :func:`add_subcommands`
imports only the subcommand named on the command line and lets its function add its parser
(``function(subparsers, summary)``); the others appear in ``--help`` by name and summary, so
``--help`` and every other subcommand work whatever one subcommand's module needs.

A subcommand that needs an optional dependency which is not installed (:data:`EXTRAS`) fails
alone, when its module is imported or while it runs, with :class:`MissingExtra`: a message
naming the extra to install (``pip install 'airpath-fdi[plot]'``) instead of a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "EXTRAS",
    "MissingExtra",
    "Subcommand",
    "add_subcommands",
    "chosen",
    "missing_extra",
    "parse_command_line",
    "run_subcommand",
]

EXTRAS: dict[str, str] = {
    "matplotlib": "plot",
    "asammdf": "mf4",
    "can_remote": "remote",
    "dask": "dask",
    "distributed": "dask",
    "udsoncan": "uds",
}
"""Optional packages (their import names) -> the extra of pyproject.toml that installs them."""

MISSING_EXTRA_STATUS = 1
"""The exit status of a subcommand whose optional dependency is missing."""


@dataclass(frozen=True)
class Subcommand:
    """``target``: ``"package.module:function"``, the function that adds the subcommand's
    parser (``function(subparsers, summary) -> ArgumentParser``, setting ``func``);
    ``summary``: its line in ``--help``."""

    target: str
    summary: str

    def load(self) -> Callable[[Any, str], argparse.ArgumentParser]:
        """Import the target's module and return its function (:class:`MissingExtra` when
        the module needs an optional package that is not installed)."""
        module_name, _, function = self.target.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            missing = missing_extra(exc)
            if missing is None:
                raise
            raise missing from exc
        adder: Callable[[Any, str], argparse.ArgumentParser] = getattr(module, function)
        return adder


class MissingExtra(RuntimeError):
    """An optional package a subcommand needs is not installed."""

    def __init__(self, package: str, extra: str) -> None:
        super().__init__(
            f"needs {package}, which is not installed: pip install 'airpath-fdi[{extra}]'"
        )
        self.package = package
        self.extra = extra


def missing_extra(exc: ModuleNotFoundError) -> MissingExtra | None:
    """:class:`MissingExtra` if ``exc`` is about an optional package of :data:`EXTRAS`."""
    package = (exc.name or "").partition(".")[0]
    extra = EXTRAS.get(package)
    return MissingExtra(package, extra) if extra else None


def chosen(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: its first argument that is not an option (the
    programs' own options, before the subcommand, take no value)."""
    return next((arg for arg in argv if not arg.startswith("-")), None)


def add_subcommands(
    parser: argparse.ArgumentParser,
    commands: Mapping[str, Subcommand],
    argv: Sequence[str],
) -> argparse.ArgumentParser:
    """The subcommands of ``commands`` on ``parser``: the one ``argv`` names loaded (its
    options and help), the others by name and summary. Exits with a message naming the
    extra to install if the named one's module needs a missing optional package."""
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    name = chosen(argv)
    for command, entry in commands.items():
        if command != name:
            sub.add_parser(command, help=entry.summary)
            continue
        try:
            entry.load()(sub, entry.summary)
        except MissingExtra as exc:
            parser.exit(MISSING_EXTRA_STATUS, f"{parser.prog} {command}: {exc}\n")
    return parser


def parse_command_line(
    parser: argparse.ArgumentParser,
    commands: Mapping[str, Subcommand],
    argv: Sequence[str] | None = None,
) -> argparse.Namespace:
    """``argv`` (the process's arguments by default) parsed by ``parser`` with the
    subcommands of ``commands`` (:func:`add_subcommands`)."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    return add_subcommands(parser, commands, arguments).parse_args(arguments)


def run_subcommand(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``args.func(args)`` as an exit status; a missing optional package met while it runs
    ends it with a message naming the extra to install."""
    try:
        return int(args.func(args) or 0)
    except ModuleNotFoundError as exc:
        missing = missing_extra(exc)
        if missing is None:
            raise
        print(f"{parser.prog} {args.command}: {missing}", file=sys.stderr)
        return MISSING_EXTRA_STATUS
