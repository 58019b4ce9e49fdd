"""Simulated arm on the CAN bus: motor drives, load cells and wire physics."""
