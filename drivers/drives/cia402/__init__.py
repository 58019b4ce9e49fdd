"""The CiA 402 drive protocol (CANopen: NMT, SDO start-up, SYNC + PDOs)."""
