"""The service's CAN side: sensor frames in, the signal map, sampling, the OBD-II ISO-TP server."""
