"""The real-time runner serves the same plant on a bus against the wall clock."""

from __future__ import annotations

from drivers.bus import open_bus
from drivers.codec import DriveCommand, DriveControl, decode_drive_status, encode_drive_command
from drivers.config import InterfaceConfig
from sim.plant import Plant
from sim.realtime import run_realtime
from tests.test_sim_support import quiet_config


def test_realtime_runner_ticks_on_the_wall_clock_and_answers_commands():
    interface = InterfaceConfig(interface="virtual", channel="sim-realtime-test")
    plant = Plant(quiet_config())
    plant_bus = open_bus(interface)
    controller = open_bus(interface)
    try:
        command_id = plant.ids.drive_command[0]
        controller.send(encode_drive_command(command_id, DriveCommand(
            0.0, 0.0, DriveControl.DISABLE, 0)))
        stats = run_realtime(plant, plant_bus, duration_s=0.2)
        # Never more ticks than 0.2 s of 1 ms ticks; missed ones (this VM stalls) are counted,
        # and those of a stall at the very end may lie past it, so no upper bound on the sum.
        assert stats.ticks <= 201 and stats.ticks + stats.missed_ticks >= 150
        assert stats.frames_in == 1
        statuses = []
        while (msg := controller.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == plant.ids.drive_status[0]:
                statuses.append(decode_drive_status(msg))
        # One status frame per 1 ms tick that ran (stalled ticks send none, by design). How
        # many ran is the machine's business (43 of 200 on a loaded CI host): the test is that
        # ticks ran on the wall-clock grid above, each sending its status.
        assert stats.ticks >= 1 and abs(len(statuses) - stats.ticks) <= 2
        assert statuses[-1].accepted_counter == 0
    finally:
        controller.shutdown()
        plant_bus.shutdown()
