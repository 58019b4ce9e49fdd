"""Applications of the core: the demo and its lock-step harness, calibration, paper figures,
plots, the bus check (`preflight`) and the Foxglove/MCAP views. The CLI (`firmware_host.commands`)
calls these; the core never imports them.
"""
