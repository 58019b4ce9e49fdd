"""The one base of every receiving device: drives (all protocols) and load cells.

A supervised device has a main stream, `_rx` (a `FrameSupervisor`): its latest valid value is
the device's reading, its age the device's freshness, its counts the device's rejections. The
base gives what every such device wrote by hand before: `from_config(config, index)`,
`receive_ids`/`handle` for a device of one stream, `latest_reading` (the value and its time,
or None before the first valid frame) and `health_record` (a `Health` from the stream's
counts). Devices with more streams (CiA 402: TPDO2, heartbeat, EMCY; ODrive: heartbeat)
override `receive_ids`/`handle` and keep their extra state themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Generic, Self

import can

from drivers.frame_supervisor import FrameSupervisor, V
from drivers.health import Health, HealthState

if TYPE_CHECKING:  # config.py builds on the drive registry, which builds on this module
    from drivers.config import BusConfig


class SupervisedDevice(Generic[V]):
    """A device whose reading is the latest valid frame of one supervised stream, `_rx`."""

    name: str
    _rx: FrameSupervisor[V]

    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> Self:
        """Device `index` (0 or 1: drive / load cell 1 or 2) of a bus configuration."""
        raise NotImplementedError(f"{cls.__name__} has no from_config")

    def receive_ids(self) -> Sequence[int]:
        """The frame IDs this device consumes (for the dispatcher and kernel filters)."""
        return (self._rx.frame_id,)

    def handle(self, msg: can.Message, now: float) -> bool:
        """Consume one received frame; True if it was valid and used."""
        return self._rx.handle(msg, now) is not None

    def latest_reading(self) -> tuple[V, float] | None:
        """The latest valid value and its reception time, or None before the first."""
        latest, received_s = self._rx.latest, self._rx.last_valid_s
        if latest is None or received_s is None:
            return None
        return latest, received_s

    def health_record(self, state: HealthState, detail: str = "") -> Health:
        """`state` with the stream's last valid time, accepted and rejected counts."""
        rx = self._rx
        return Health(state, rx.last_valid_s, rx.accepted, rx.rejections.counts(), detail)
