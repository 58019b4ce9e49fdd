"""Simulated arm on the CAN bus: motor drives, load cells and wire physics.

`Plant` is the core (handle / step / outgoing, no clock, no bus); `LockstepBus` + `SimClock`
run it with a controller on one simulated clock; `run_realtime` runs it on a real bus.
"""

from sim.config import SimConfig, load_sim_config
from sim.faults import FaultKind, FaultSpec, parse_fault
from sim.lockstep import LockstepBus, SimClock
from sim.plant import Plant
from sim.realtime import RunStats, run_realtime
from sim.truth import Truth

__all__ = [
    "FaultKind", "FaultSpec", "LockstepBus", "Plant", "RunStats", "SimClock", "SimConfig",
    "Truth", "load_sim_config", "parse_fault", "run_realtime",
]
