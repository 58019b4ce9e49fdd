"""CAN drivers for the wirearm: one bus factory, drives, load cells, operator input.

Layers: `layout` (the bit table) -> `wirearm_codec` (pure encode/decode, shared with `sim/`) ->
`frame_supervisor` (counter, plausibility, freshness) -> `drives` (one package per drive
protocol behind `drives.base.MotorDrive`, listed in `drives.registry`), `loadcell`, `jog` ->
`dispatch.BusReader` (drain and route) and `bus.BusWriter` (send a cycle at once). Only
`bus.open_bus` opens a bus. The operator side: `teleop_script` (pure jog-script parser and 50 Hz
frame schedule) and `teleop_sender` (sends a schedule on an injectable clock).
"""

from drivers.bus import BusWriter, exact_filters, open_bus
from drivers.config import BusConfig, FrameIds, load_bus_config
from drivers.dispatch import BusReader, Receiver
from drivers.drives.base import DriveFault, DriveReading, DriveState, MotorDrive
from drivers.drives.registry import make_drives
from drivers.drives.wirearm import WirearmDrive
from drivers.errors import BusOpenError, DriverError, FrameEncodeError, FrameError
from drivers.health import Health, HealthState, RejectReason
from drivers.jog import JogReading, OperatorInput
from drivers.loadcell import LoadCell, TensionReading

__all__ = [
    "BusConfig", "BusOpenError", "BusReader", "BusWriter", "DriveFault", "DriveReading",
    "DriveState", "DriverError",
    "FrameEncodeError", "FrameError", "FrameIds", "Health", "HealthState", "JogReading",
    "LoadCell", "MotorDrive", "OperatorInput", "Receiver", "RejectReason", "TensionReading",
    "WirearmDrive", "exact_filters", "load_bus_config", "make_drives", "open_bus",
]
