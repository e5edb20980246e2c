"""The replay of a recorded drive: a CAN log's frames (``log_source``) through the service's
assembly (``run``), the report of what it found (``report``) and its plot (``plot``). The
command ``fdi-service replay`` is service/commands/replay.py, beside the other commands."""
