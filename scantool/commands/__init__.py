"""The subcommands of ``obd-scan``, one module each (``add_parser(sub)``).

The shared option and output helpers are scantool/command.py.
"""
