"""The embedded core: executive, supervisor, state machine, watchdogs, timing, telemetry.

Nothing here imports `sim`, matplotlib or the Foxglove SDK (`tests/test_layers.py`).
"""
