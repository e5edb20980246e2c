"""``fdi-service``: one entry point, one small module per subcommand.

Only the subcommand asked for is imported (``fdi-service run`` on a real engine loads neither
the simulator nor the scan tool, which only ``demo`` and ``train`` need); the others appear in
``--help`` by name and summary.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from infra.logs import add_verbose_argument, configure_logging

COMMANDS: dict[str, tuple[str, str]] = {
    "train": (
        "service.commands.train",
        "train the RBF classifier on a data set and save the model",
    ),
    "run": ("service.commands.run", "run the diagnostic service on a CAN bus"),
    "replay": (
        "service.commands.replay",
        "diagnose a recorded CAN log (candump, asc, blf, trc, csv, ...) into a report and plot",
    ),
    "demo": (
        "service.commands.demo",
        "simulator + service + OBD-II scan tool on a virtual CAN bus, in one process",
    ),
}
"""Subcommand -> (module with ``add_parser(sub, help)``, one-line summary)."""


def _chosen(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: its first argument that is not an option."""
    return next((arg for arg in argv if not arg.startswith("-")), None)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fdi-service", description="Adaptive RBF fault diagnosis of the engine air path."
    )
    add_verbose_argument(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _chosen(argv)
    for name, (module_name, summary) in COMMANDS.items():
        if name == chosen:
            importlib.import_module(module_name).add_parser(sub, summary)
        else:
            sub.add_parser(name, help=summary)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(arguments).parse_args(arguments)
    configure_logging(args.verbose)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
