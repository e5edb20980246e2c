"""The subcommands of ``obd-scan``, one module each (``add_parser(subparsers, summary)``);
cli.py imports the one asked for (:mod:`infra.cli`).

The shared option and output helpers are scantool/command.py.
"""
