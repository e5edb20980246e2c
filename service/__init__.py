"""The on-board diagnostic service: adaptive RBF classifier, DTC memory, OBD-II server."""
