"""Shared by the CiA 402 and ODrive tests: a plant with chosen drive protocols, and a loop
that plays the executive's drive part (drain, command frames of every drive, send)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import can

from drivers.config import BusConfig, DriveConfig
from drivers.dispatch import BusReader
from drivers.drives.base import MotorDrive
from drivers.drives.registry import make_drives
from sim.config import SimConfig, load_sim_config
from sim.lockstep import LockstepBus
from sim.plant import Plant
from sim.protocols import start_drives

SIM_YAML = Path(__file__).resolve().parent.parent / "configs" / "sim.yaml"
PERIOD_S = 0.002


def quiet_sim() -> SimConfig:
    base = load_sim_config(SIM_YAML)
    cells = dataclasses.replace(base.load_cells, noise_std_n=0.0, offset_n=(0.0, 0.0))
    friction = dataclasses.replace(base.friction, enabled=False)
    return dataclasses.replace(base, load_cells=cells, friction=friction)


def bus_config(protocol: str, node_ids: tuple[int, int], **drive: object) -> BusConfig:
    drives = tuple(DriveConfig.of(n, protocol, **drive) for n in node_ids)
    return BusConfig(drives=drives)  # type: ignore[arg-type]


class DriveLoop:
    """Plant + drives on a lock-step bus; `cycle(setpoints, enable)` is one control period."""

    def __init__(self, config: BusConfig, *, boot_s: float = 0.06) -> None:
        self.plant = Plant(quiet_sim(), config)
        self.drives: list[MotorDrive] = make_drives(config)
        self.plant.step(boot_s)  # the motors finish their power-up
        start_drives(self.plant, self.drives)
        self.sim = LockstepBus(self.plant)
        self.reader = BusReader(self.sim.controller_bus, self.drives)
        self.sent: list[list[can.Message]] = []
        self.now_s = self.plant.time_s

    def cycle(self, setpoints_rad: tuple[float, float] = (0.0, 0.0), enable: bool = True,
              send: bool = True) -> list[can.Message]:
        self.now_s = round(self.now_s + PERIOD_S, 9)
        self.sim.advance_to(self.now_s)
        self.reader.drain(self.now_s)
        frames: list[can.Message] = []
        if send:
            for drive, setpoint in zip(self.drives, setpoints_rad, strict=True):
                frames.extend(drive.command_frames(setpoint, 0.0, enable, self.now_s))
            for frame in frames:
                self.sim.controller_bus.send(frame)
        self.sent.append(frames)
        return frames

    def run(self, cycles: int, setpoints: Callable[[int], tuple[float, float]] | None = None,
            enable: bool = True) -> None:
        for k in range(cycles):
            self.cycle(setpoints(k) if setpoints else (0.0, 0.0), enable)

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> DriveLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
