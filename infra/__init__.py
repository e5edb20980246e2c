"""Shared infrastructure of the three programs, none of it about engines or the bus contract:
the atomic file write, the logging set-up of the command lines, the reopening bus.

It imports none of the programs (simulator, service, scantool) nor the bus contract (dbc/),
so any of them may use it (tests/test_architecture.py).
"""
