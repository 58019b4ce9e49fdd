"""The plant's emulated drive firmwares per `protocol` in bus.yaml, and a start-up bus.

`make_protocol_devices` gives, per plant motor, the device that speaks the configured protocol
in front of it: None for our own protocol (the plant's `SimDrive` speaks it), a `Cia402Slave`
for "cia402", an `OdriveNode` for "odrive". The plant routes their frames and ticks them.

`StartupBus` lets a blocking CiA 402 start-up (`MotorDrive.startup`: SDO round trips) run
against a lock-step plant, which only moves when its caller steps it: every frame sent is
handed to the plant at once and whatever the plant answers is queued for `recv`, with the
plant's clock standing still. So the start-up takes no simulated time and is deterministic.
"""

from __future__ import annotations

import queue
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import can

from drivers.config import BusConfig
from sim.cia402_slave import Cia402Slave
from sim.devices import SimDrive
from sim.odrive_node import OdriveNode


class ProtocolDevice(Protocol):
    """What the plant needs from an emulated drive firmware."""

    def receive_ids(self) -> set[int]: ...

    def handle(self, msg: can.Message, now_s: float) -> bool: ...

    def advance(self, now_s: float) -> None: ...

    def outgoing(self, now_s: float) -> list[can.Message]: ...

    def status_frames(self, now_s: float) -> list[can.Message]: ...


def make_protocol_devices(bus_config: BusConfig, motors: Sequence[SimDrive],
                          start_s: float = 0.0) -> list[ProtocolDevice | None]:
    """One entry per motor: the emulated firmware of its configured protocol, or None."""
    devices: list[ProtocolDevice | None] = []
    for drive, motor in zip(bus_config.drives, motors, strict=True):
        if drive.protocol == "cia402":
            devices.append(Cia402Slave(motor, drive.node_id, drive.eds_path(),
                                       counts_per_rev=drive.counts_per_rev,
                                       gear_ratio=drive.gear_ratio, start_s=start_s,
                                       velocity_unit=drive.velocity_unit,
                                       rated_torque_nm=drive.rated_torque_nm))
        elif drive.protocol == "odrive":
            devices.append(OdriveNode(motor, drive.node_id, gear_ratio=drive.gear_ratio,
                                      heartbeat_period_s=drive.heartbeat_period_s,
                                      watchdog_timeout_s=drive.watchdog_timeout_s,
                                      start_s=start_s, input_vel_scale=drive.input_vel_scale,
                                      input_torque_scale=drive.input_torque_scale,
                                      torque_constant_nm_per_a=drive.torque_constant_nm_per_a))
        else:
            devices.append(None)
    return devices


class SteppablePlant(Protocol):
    time_s: float

    def handle(self, msg: can.Message, now_s: float) -> bool: ...

    def outgoing(self, now_s: float) -> list[can.Message]: ...


class StartupBus(can.BusABC):
    """A bus whose other end is a plant answering at once, at the plant's current time."""

    def __init__(self, plant: SteppablePlant, **kwargs: Any) -> None:
        super().__init__(channel="wirearm-startup", **kwargs)
        self.plant = plant
        self._received: queue.Queue[can.Message] = queue.Queue()
        self.sent: list[can.Message] = []  # what the start-up sent, for tests

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        del timeout
        self.sent.append(msg)
        now_s = self.plant.time_s
        self.plant.handle(msg, now_s)
        for frame in self.plant.outgoing(now_s):
            self._received.put(frame)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._received.get(timeout=timeout), False
        except queue.Empty:
            return None, False


def start_drives(plant: SteppablePlant, drives: Iterable[Any]) -> None:
    """Run each drive's blocking `startup` against the plant (lock-step runs)."""
    with StartupBus(plant) as bus:
        for drive in drives:
            drive.startup(bus)
