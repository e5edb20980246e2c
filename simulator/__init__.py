"""The mean value engine model of the paper (Sec. 2), its faults, and a CAN broadcaster."""
