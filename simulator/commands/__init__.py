"""The subcommands of ``engine-sim``, one module each; simulator/cli.py imports the one asked
for (``add_parser(subparsers, summary)``, :mod:`infra.cli`)."""
