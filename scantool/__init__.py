"""``obd-scan``: an ISO 15765-4 OBD-II scan tool."""
