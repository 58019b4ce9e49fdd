"""The fixed-rate executive, its state machine, watchdogs, telemetry and the `wirearm` command."""
