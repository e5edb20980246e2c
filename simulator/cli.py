"""``engine-sim``: one entry point, one small module per subcommand."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from infra.logs import add_verbose_argument, configure_logging
from simulator import datasets_cli, engines_cli, run_cli


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="engine-sim", description="Mean value engine model of the SI-engine air path."
    )
    add_verbose_argument(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    datasets_cli.add_parser(sub)
    engines_cli.add_parser(sub)
    run_cli.add_parser(sub)
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
