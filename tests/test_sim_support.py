"""Shared helpers of the sim tests: a plant config without noise, and a scripted commander."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import can

from drivers.wirearm_codec import DriveCommand, DriveControl, encode_drive_command, next_counter
from sim.config import SimConfig, load_sim_config
from sim.lockstep import LockstepBus

SIM_YAML = Path(__file__).resolve().parent.parent / "configs" / "sim.yaml"


def sim_config(**changes: object) -> SimConfig:
    """configs/sim.yaml with top-level fields replaced."""
    return dataclasses.replace(load_sim_config(SIM_YAML), **changes)  # type: ignore[arg-type]


def quiet_config(**changes: object) -> SimConfig:
    """No noise, no offset, no friction: readings equal the truth up to resolution."""
    base = load_sim_config(SIM_YAML)
    cells = dataclasses.replace(base.load_cells, noise_std_n=0.0, offset_n=(0.0, 0.0),
                                resolution_n=0.0)
    friction = dataclasses.replace(base.friction, enabled=False)
    return dataclasses.replace(base, load_cells=cells, friction=friction, **changes)  # type: ignore[arg-type]


class Commander:
    """Plays the controller: one DriveCommand per drive per cycle, from a setpoint script."""

    def __init__(self, sim: LockstepBus, period_s: float = 0.002) -> None:
        self.sim = sim
        self.period_s = period_s
        self.counters = [15, 15]
        self.received: list[tuple[float, can.Message]] = []

    def send(self, positions_rad: tuple[float, float], control: DriveControl) -> None:
        for index, frame_id in enumerate(self.sim.plant.ids.drive_command):
            self.counters[index] = next_counter(self.counters[index])
            command = DriveCommand(positions_rad[index], 0.0, control, self.counters[index])
            self.sim.controller_bus.send(encode_drive_command(frame_id, command))

    def run(self, until_s: float,
            script: Callable[[float], tuple[tuple[float, float], DriveControl] | None]) -> None:
        """Each cycle: advance, record what arrived, then send what `script(t)` says (None:
        send nothing this cycle)."""
        t = self.sim.clock.now_s
        while t < until_s - 1e-9:
            t = round(t + self.period_s, 9)
            self.sim.advance_to(t)
            self.received.extend((t, msg) for msg in self.sim.drain_controller())
            action = script(t)
            if action is not None:
                self.send(*action)

    def frames(self, frame_id: int, after_s: float = 0.0) -> list[tuple[float, can.Message]]:
        return [(t, m) for t, m in self.received if m.arbitration_id == frame_id and t > after_s]


def enabled_at(positions: tuple[float, float]) -> Callable[[float], tuple[tuple[float, float],
                                                                          DriveControl]]:
    """Disable for the first 0.1 s (the drives start up), then ENABLE at fixed setpoints."""
    def script(t: float) -> tuple[tuple[float, float], DriveControl]:
        return positions, DriveControl.ENABLE if t > 0.1 else DriveControl.DISABLE
    return script
