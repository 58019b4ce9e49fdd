"""MCAP logs, the live Foxglove view and remote jog (the optional `foxglove` extra)."""
