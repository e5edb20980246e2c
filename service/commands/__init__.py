"""The subcommands of ``fdi-service``, one module each; cli.py imports the one asked for."""
