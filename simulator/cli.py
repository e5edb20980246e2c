"""``engine-sim``: one entry point, one small module per subcommand."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

from simulator import datasets_cli, engines_cli, run_cli


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="engine-sim", description="Mean value engine model of the SI-engine air path."
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    datasets_cli.add_parser(sub)
    engines_cli.add_parser(sub)
    run_cli.add_parser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG
        if args.verbose > 1
        else logging.INFO
        if args.verbose
        else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
