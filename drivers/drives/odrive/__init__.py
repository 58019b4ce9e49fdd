"""The ODrive drive protocol (CAN Simple)."""
