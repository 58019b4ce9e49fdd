"""Simulated drives and load cells, seen only through their frames on the harness bus."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drivers.wirearm_codec import (
    DriveControl,
    DriveFault,
    DriveState,
    TensionFlag,
    decode_drive_status,
    decode_tension,
)
from sim.lockstep import LockstepBus
from sim.plant import Plant
from tests.test_sim_support import Commander, enabled_at, quiet_config, sim_config


def _statuses(commander: Commander, index: int, after_s: float = 0.0):
    frame_id = commander.sim.plant.ids.drive_status[index]
    return [(t, decode_drive_status(m)) for t, m in commander.frames(frame_id, after_s)]


def test_watchdog_trips_and_recovers_only_by_an_explicit_enable_transition():
    with LockstepBus(Plant(quiet_config())) as sim:
        commander = Commander(sim)
        commander.run(0.3, enabled_at((0.1, 0.1)))
        assert _statuses(commander, 0)[-1][1].state is DriveState.ENABLED
        commander.run(0.5, lambda t: None)  # the controller hangs: no commands
        timeout = sim.plant.config.drives.watchdog_timeout_s
        faulted = [(t, s) for t, s in _statuses(commander, 0, 0.3)
                   if s.faults & DriveFault.COMMAND_TIMEOUT]
        assert faulted and faulted[0][1].state is DriveState.FAULT
        assert faulted[0][0] - 0.3 <= timeout + 0.004  # within the timeout + one cycle
        held = sim.plant.drives[0].position_rad
        commander.run(0.7, enabled_at((0.3, 0.3)))  # commands resume: still faulted, held
        last = _statuses(commander, 0)[-1][1]
        assert last.state is DriveState.FAULT
        assert sim.plant.drives[0].position_rad == held
        commander.run(0.71, lambda t: ((0.3, 0.3), DriveControl.FAULT_RESET))
        assert _statuses(commander, 0)[-1][1].state is DriveState.DISABLED
        commander.run(1.0, enabled_at((0.3, 0.3)))
        last = _statuses(commander, 0)[-1][1]
        assert last.state is DriveState.ENABLED and last.faults == DriveFault.NONE
        assert abs(last.position_rad - 0.3) < 1e-3


def test_drive_tracks_with_finite_bandwidth_velocity_limit_and_quantised_encoder():
    config = quiet_config()
    limit = config.drives.velocity_limit_rad_s
    with LockstepBus(Plant(config)) as sim:
        commander = Commander(sim)
        commander.run(0.6, enabled_at((0.9, 0.0)))
        statuses = _statuses(commander, 0)
        speeds = [s.velocity_rad_s for _, s in statuses]
        assert max(speeds) <= limit + 1e-3
        assert max(speeds) > 0.9 * limit  # a 0.9 rad step saturates the speed
        positions = [s.position_rad for t, s in statuses if t > 0.1]
        assert positions[0] < 0.1  # it takes time to get there
        count = 2 * math.pi / config.drives.encoder_counts_per_rev
        for _, status in statuses:
            counts = status.position_rad / count
            # One count, to two of the DriveStatus frame's 10 urad steps.
            assert abs(counts - round(counts)) < 2e-5 / count + 1e-9
        assert abs(positions[-1] - 0.9) <= count


def test_load_cell_noise_offset_and_resolution_statistics():
    config = sim_config()
    cells = dataclasses.replace(config.load_cells, noise_std_n=0.05, offset_n=(0.2, -0.1),
                                resolution_n=0.01)
    wires = dataclasses.replace(config.wires, initial_slack_m=(0.01, 0.01))
    config = dataclasses.replace(config, load_cells=cells, wires=wires, seed=7)
    with LockstepBus(Plant(config)) as sim:
        commander = Commander(sim)
        commander.run(1.0, lambda t: None)  # drives stay disabled: wires slack, T = 0
        np.testing.assert_array_equal(sim.plant.truth().cell_tension_n, [0.0, 0.0])
        ids = sim.plant.ids
        for index, offset in enumerate((0.2, -0.1)):
            values = np.array([decode_tension(m).tension_n
                               for _, m in commander.frames(ids.tension[index])])
            assert len(values) >= 990  # 1 kHz frames
            assert abs(values.mean() - offset) < 0.01
            assert 0.04 < values.std() < 0.06
            steps = values / 0.01
            np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_load_cell_saturates_with_its_flag():
    config = quiet_config()
    cells = dataclasses.replace(config.load_cells, full_scale_n=5.0)
    with LockstepBus(Plant(dataclasses.replace(config, load_cells=cells))) as sim:
        commander = Commander(sim)
        commander.run(1.0, enabled_at((0.6, 0.4)))  # reel in far: tens of N
        assert sim.plant.truth().cell_tension_n[0] > 5.0
        last = decode_tension(commander.frames(sim.plant.ids.tension[0])[-1][1])
        assert last.tension_n == 5.0
        assert last.flags & TensionFlag.SATURATED


def test_same_seed_same_frames_in_lock_step():
    def run(seed: int) -> list[bytes]:
        with LockstepBus(Plant(sim_config(seed=seed))) as sim:
            commander = Commander(sim)
            commander.run(0.4, enabled_at((0.3, 0.25)))
            return [bytes(m.data) for _, m in commander.received]
    assert run(3) == run(3)
    assert run(3) != run(4)  # the noise is what differs
