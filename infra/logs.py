"""The one logging set-up of the three programs' command lines (``-v`` / ``-vv``)."""

from __future__ import annotations

import argparse
import logging

__all__ = ["LOG_FORMAT", "add_verbose_argument", "configure_logging"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_verbose_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")


def configure_logging(verbose: int) -> None:
    """WARNING by default, INFO with one ``-v``, DEBUG with two or more."""
    level = logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING
    logging.basicConfig(level=level, format=LOG_FORMAT)
