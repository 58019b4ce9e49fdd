"""Each injected fault shows on the bus as specified (decoded with the drivers' codec)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from drivers.errors import FrameError
from drivers.health import RejectReason
from drivers.wirearm_codec import (
    DriveFault,
    DriveState,
    TensionFlag,
    decode_drive_status,
    decode_tension,
)
from sim.faults import FaultKind, FaultSpec, parse_fault
from sim.lockstep import LockstepBus
from sim.plant import Plant
from sim.truth import decode_truth_joints, decode_truth_tension
from tests.test_sim_support import Commander, enabled_at, quiet_config

AT_S = 0.4


def _run(fault: str, until_s: float = 0.8, positions=(0.35, 0.3)) -> Commander:
    plant = Plant(quiet_config(), faults=[parse_fault(fault)])
    sim = LockstepBus(plant)
    try:
        commander = Commander(sim)
        commander.run(until_s, enabled_at(positions))
    finally:
        sim.close()
    return commander


def _tension_ids(commander: Commander) -> tuple[int, ...]:
    return commander.sim.plant.ids.tension


def test_parse_fault_string_forms():
    assert parse_fault("wire-break@3") == FaultSpec(FaultKind.WIRE_BREAK, 3.0)
    spec = parse_fault("drop-frames@1.5:fraction=0.25,duration=2")
    assert (spec.kind, spec.start_s, spec.fraction, spec.duration_s, spec.device) == (
        FaultKind.DROP_FRAMES, 1.5, 0.25, 2.0, 0)
    assert parse_fault("motor-fault@2:device=2").device == 2
    assert parse_fault(str(spec)) == spec
    for bad in ("melt@3", "wire-break@x", "wire-break@3:colour=red", "wire-break@3:device=5"):
        with pytest.raises(ValueError):
            parse_fault(bad)


def test_loadcell_silent_stops_only_that_cell():
    commander = _run(f"loadcell-silent@{AT_S}")
    ids = _tension_ids(commander)
    assert commander.frames(ids[0], 0.3)  # it was talking before
    assert not commander.frames(ids[0], AT_S + 0.002)
    assert len(commander.frames(ids[1], AT_S + 0.002)) > 300


def test_wire_break_drops_the_tension_to_zero():
    commander = _run(f"wire-break@{AT_S}")
    before = [decode_tension(m).tension_n for _, m in commander.frames(_tension_ids(commander)[0])
              if AT_S - 0.05 < _ < AT_S]
    after = [decode_tension(m).tension_n
             for _, m in commander.frames(_tension_ids(commander)[0], AT_S + 0.01)]
    assert min(before) > 1.0
    assert max(abs(v) for v in after) == 0.0
    assert commander.sim.plant.truth().arm_tension_n[0] == 0.0


def test_motor_fault_latches_overcurrent():
    commander = _run(f"motor-fault@{AT_S}")
    plant = commander.sim.plant
    status = [decode_drive_status(m) for _, m in commander.frames(plant.ids.drive_status[0],
                                                                  AT_S + 0.002)]
    assert all(s.state is DriveState.FAULT and s.faults & DriveFault.OVERCURRENT for s in status)
    other = decode_drive_status(commander.frames(plant.ids.drive_status[1])[-1][1])
    assert other.state is DriveState.ENABLED


def test_bad_crc_tension_frames_fail_the_check():
    commander = _run(f"bad-crc@{AT_S}")
    frames = commander.frames(_tension_ids(commander)[0], AT_S + 0.002)
    assert frames
    for _, msg in frames:
        with pytest.raises(FrameError) as err:
            decode_tension(msg)
        assert err.value.reason is RejectReason.BAD_CRC
    decode_tension(commander.frames(_tension_ids(commander)[1], AT_S + 0.002)[0][1])


def test_drop_frames_loses_the_given_fraction():
    commander = _run(f"drop-frames@{AT_S}:fraction=0.5", until_s=1.4)
    frame_id = _tension_ids(commander)[0]
    kept = len(commander.frames(frame_id, AT_S + 0.002))
    assert 400 < kept < 600  # ~1000 frames sent, half dropped


def test_delay_frames_arrive_late_but_complete():
    commander = _run(f"delay-frames@{AT_S}:delay=0.02")
    frame_id = _tension_ids(commander)[0]
    times = [t for t, _ in commander.frames(frame_id, AT_S - 0.01)]
    gap = max(np.diff(times))
    assert 0.018 <= gap <= 0.024
    counters = [decode_tension(m).counter for _, m in commander.frames(frame_id)]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_stuck_motor_freezes_the_pulley_then_reports_following_error():
    plant = Plant(quiet_config(), faults=[parse_fault(f"stuck-motor@{AT_S}")])
    with LockstepBus(plant) as sim:
        commander = Commander(sim)
        commander.run(AT_S + 0.1, enabled_at((0.2, 0.2)))
        frozen = plant.drives[0].position_rad
        commander.run(AT_S + 0.3, enabled_at((1.5, 0.2)))  # try to move it 1.3 rad
        assert plant.drives[0].position_rad == frozen
        last = decode_drive_status(commander.frames(plant.ids.drive_status[0])[-1][1])
        assert last.state is DriveState.FAULT and last.faults & DriveFault.FOLLOWING_ERROR


def test_sensor_saturation_pins_full_scale_with_the_flag():
    commander = _run(f"sensor-saturation@{AT_S}")
    full = commander.sim.plant.config.load_cells.full_scale_n
    after = [decode_tension(m) for _, m in commander.frames(_tension_ids(commander)[0],
                                                            AT_S + 0.002)]
    assert all(t.tension_n == full and t.flags & TensionFlag.SATURATED for t in after)


def test_sensor_fault_sets_its_flag():
    commander = _run(f"sensor-fault@{AT_S}:device=2")
    after = [decode_tension(m) for _, m in commander.frames(_tension_ids(commander)[1],
                                                            AT_S + 0.002)]
    assert after and all(t.flags & TensionFlag.SENSOR_FAULT for t in after)


def test_silent_bus_sends_nothing_but_truth():
    commander = _run(f"silent-bus@{AT_S}:duration=0.2")
    plant = commander.sim.plant
    device_ids = set(plant.ids.tension) | set(plant.ids.drive_status)
    silent = [m for t, m in commander.received if AT_S + 0.002 < t < AT_S + 0.2]
    assert silent and all(m.arbitration_id not in device_ids for m in silent)
    assert commander.frames(plant.ids.tension[0], AT_S + 0.21)  # it comes back


def test_truth_frames_carry_the_shape_and_tensions():
    commander = _run("silent-bus@100", until_s=0.5)
    plant = commander.sim.plant
    base = plant.ids.truth_tip_angle
    joints = {}
    for _, msg in commander.frames(base + 2, 0.45):
        pair, a, b = decode_truth_joints(msg)
        joints[2 * pair], joints[2 * pair + 1] = a, b
    truth = plant.truth()
    got = np.array([joints[i] for i in range(truth.theta_rad.size)])
    np.testing.assert_allclose(got, truth.theta_rad, atol=0.01)
    tensions = decode_truth_tension(commander.frames(base + 3)[-1][1])
    np.testing.assert_allclose(tensions, truth.arm_tension_n, rtol=0.05)


@pytest.mark.slow
def test_friction_makes_tension_hysteresis():
    """Up and down through the same pulley position: the load cell reads more on the way in
    than on the way out (capstan), and without friction the two agree."""
    def cell_tension_at_0p3(friction_on: bool) -> tuple[float, float]:
        config = quiet_config()
        config = dataclasses.replace(config, friction=dataclasses.replace(
            config.friction, enabled=friction_on))
        with LockstepBus(Plant(config)) as sim:
            commander = Commander(sim)
            commander.run(0.6, enabled_at((0.3, 0.25)))
            rising = float(sim.plant.truth().cell_tension_n[0])
            commander.run(1.0, enabled_at((0.4, 0.25)))
            commander.run(1.6, enabled_at((0.3, 0.25)))
            return rising, float(sim.plant.truth().cell_tension_n[0])
    rising, falling = cell_tension_at_0p3(True)
    assert rising > falling * 1.05
    rising, falling = cell_tension_at_0p3(False)
    assert rising == pytest.approx(falling, rel=1e-6)


def test_truth_rate_zero_sends_no_truth_frames() -> None:
    import dataclasses

    from drivers.config import BusConfig, FrameIds
    from sim.config import load_sim_config
    from sim.plant import Plant
    from tests.conftest import REPO

    config = dataclasses.replace(load_sim_config(REPO / "configs" / "sim.yaml"),
                                 truth_rate_hz=0.0)
    plant = Plant(config, BusConfig())
    truth_ids = {FrameIds(BusConfig()).truth_tip_angle + k for k in range(16)}
    frames = [f for t in range(20) for f in plant.outgoing(t * 1e-3)]
    assert frames and not [f for f in frames if f.arbitration_id in truth_ids]
