"""``engine-sim``: one entry point, one small module per subcommand (simulator/commands/).

Only the subcommand asked for is imported (:mod:`infra.cli`); the others appear in ``--help``
by name and summary.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from infra.cli import Subcommand, parse_command_line, run_subcommand
from infra.logs import add_verbose_argument, configure_logging

COMMANDS: dict[str, Subcommand] = {
    "dataset": Subcommand(
        "simulator.commands.dataset:add_parser",
        "write one of the paper's data sets (.npz, or CSV)",
    ),
    "engines": Subcommand(
        "simulator.commands.engines:add_parser",
        "write engines drawn within the production tolerances (JSON engine files)",
    ),
    "run": Subcommand(
        "simulator.commands.run:add_parser",
        "broadcast the sensor frames of dbc/engine.dbc on a CAN bus",
    ),
}
"""Subcommand -> its parser's module and function, and its one-line summary."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="engine-sim", description="Mean value engine model of the SI-engine air path."
    )
    add_verbose_argument(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parse_command_line(parser, COMMANDS, argv)
    configure_logging(args.verbose)
    return run_subcommand(parser, args)


if __name__ == "__main__":
    raise SystemExit(main())
