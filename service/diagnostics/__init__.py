"""From verdicts to an OBD-II ECU's view: the DTC table, the DTC memory, live values, the fault
frame."""
