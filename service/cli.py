"""``fdi-service``: one entry point, one small module per subcommand (service/commands/).

Only the subcommand asked for is imported (:mod:`infra.cli`: ``fdi-service run`` on a real
engine loads neither the simulator nor the scan tool, which only ``demo`` and ``train`` need);
the others appear in ``--help`` by name and summary.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from infra.cli import Subcommand, add_subcommands, parse_command_line, run_subcommand
from infra.logs import add_verbose_argument, configure_logging

COMMANDS: dict[str, Subcommand] = {
    "train": Subcommand(
        "service.commands.train:add_parser",
        "train the RBF classifier on a data set and save the model",
    ),
    "run": Subcommand("service.commands.run:add_parser", "run the diagnostic service on a CAN bus"),
    "replay": Subcommand(
        "service.commands.replay:add_parser",
        "diagnose a recorded CAN log (candump, asc, blf, trc, csv, ...) into a report and plot",
    ),
    "calibrate": Subcommand(
        "service.commands.calibrate:add_parser",
        "fit the nominal engine to healthy drives (PID or CAN logs) and write a settings file",
    ),
    "demo": Subcommand(
        "service.commands.demo:add_parser",
        "simulator + service + OBD-II scan tool on a virtual CAN bus, in one process",
    ),
}
"""Subcommand -> its parser's module and function, and its one-line summary."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fdi-service", description="Adaptive RBF fault diagnosis of the engine air path."
    )
    add_verbose_argument(parser)
    return parser


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """The whole parser for ``argv``: the subcommand it names loaded, the others listed."""
    return add_subcommands(_parser(), COMMANDS, argv)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parse_command_line(parser, COMMANDS, argv)
    configure_logging(args.verbose)
    return run_subcommand(parser, args)


if __name__ == "__main__":
    raise SystemExit(main())
