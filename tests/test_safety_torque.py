"""Load cells cross-checked against the drives' torque (CiA 402 0x6077, ODrive Iq)."""

from __future__ import annotations

import math

import pytest

from drivers.config import BusConfig, DriveConfig
from drivers.drives.base import DriveState
from drivers.drives.cia402.codec import (
    Tpdo1,
    decode_tpdo2_torque,
    encode_tpdo1,
    encode_tpdo2,
    encode_tpdo2_torque,
)
from drivers.drives.cia402.drive import Cia402Drive, cia402_settings
from drivers.drives.odrive.codec import Iq, decode_iq, encode_iq
from drivers.drives.odrive.drive import OdriveDrive, odrive_settings
from firmware_host.core.state_machine import FaultReason, State
from firmware_host.core.torque_check import TorqueBound, TorqueCrossCheck, torque_bound
from tests.loop_support import CONTROL, make_loop
from tests.protocol_helpers import bus_config
from tests.test_safety_commands import run_attacked
from tests.test_safety_tensions import TAKEOVER_S, forged_cell

SPREAD_OVER_WORKERS = True  # one lock-step run per test, none shared (tests/conftest.py)
NODES = {"cia402": (1, 2), "odrive": (10, 11)}


def test_tpdo2_with_the_torque_is_exact_bytes() -> None:
    frame = encode_tpdo2_torque(2, 163840, -250)
    assert frame.arbitration_id == 0x282 and bytes(frame.data).hex() == "0080020006ff"
    assert decode_tpdo2_torque(frame) == (163840, -250)
    assert decode_tpdo2_torque(encode_tpdo2(2, 7)) == (7, None)  # mapped without 0x6077


def test_get_iq_is_exact_bytes() -> None:
    frame = encode_iq(10, Iq(1.0, -2.0))
    assert frame.arbitration_id == 10 << 5 | 0x014
    assert bytes(frame.data).hex() == "0000803f000000c0"
    assert decode_iq(frame) == Iq(1.0, -2.0)


def test_the_drivers_give_the_torque_at_the_pulley() -> None:
    cia = bus_config("cia402", (1, 2), gear_ratio=10.0, rated_torque_nm=0.2)
    drive = Cia402Drive("drive1", cia402_settings(cia, 0), produces_sync=False)
    assert drive.handle(encode_tpdo1(1, Tpdo1(0x0637, 0)), 0.0)
    assert drive.pulley_torque_nm(0.0) is None
    assert drive.handle(encode_tpdo2_torque(1, 0, 250), 0.0)  # 25 % of 0.2 N*m, x 10 gear
    assert drive.pulley_torque_nm(0.01) == pytest.approx(0.5)
    assert drive.pulley_torque_nm(0.01 + cia.timing.torque_stale_after_s) is None  # stale
    odrive = bus_config("odrive", (10, 11), gear_ratio=2.0, torque_constant_nm_per_a=0.05)
    axis = OdriveDrive("drive1", odrive_settings(odrive, 0))
    assert axis.handle(encode_iq(10, Iq(0.0, 3.0)), 0.0)
    assert axis.pulley_torque_nm(0.0) == pytest.approx(0.3)


def test_the_bound_comes_from_the_drive_uncertainties() -> None:
    drive = DriveConfig.of(1, "cia402", rated_torque_nm=0.5, gear_ratio=1.0,
                           torque_tolerance=0.1, friction_torque_nm=0.006)
    bound = torque_bound(drive, 0.01)
    assert bound.relative == 0.1
    assert bound.absolute_n == pytest.approx(0.6 + 0.05 + 0.25)
    assert TorqueCrossCheck.for_bus(BusConfig(), 0.01) is None  # our protocol has no torque


def test_a_cell_beyond_the_bound_faults_after_the_persistence_and_only_enabled() -> None:
    check = TorqueCrossCheck(0.01, [TorqueBound(0.1, 1.0), None])
    drives = (0.10, None)  # the drives' pulley torques: 10 N on wire 1
    enabled = (DriveState.ENABLED, DriveState.ENABLED)
    assert not check.check(drives, enabled, (8.5, 3.0), 0.0)  # 1.5 N off, bound 2 N
    # A step of the cell widens this cycle's bound (the torque may lag it), not the next.
    assert not check.check(drives, enabled, (2.0, 3.0), 0.01)
    assert not check.check(drives, enabled, (2.0, 3.0), 0.02)
    assert not check.check(drives, enabled, (2.0, 3.0), 0.05)
    assert check.check(drives, enabled, (2.0, 3.0), 0.08)
    assert check.residual_n[0] == pytest.approx(-8.0)
    disabled = (DriveState.DISABLED, DriveState.ENABLED)
    assert not check.check(drives, disabled, (2.0, 3.0), 0.09)  # the brake holds the wire


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["cia402", "odrive"])
def test_a_load_cell_reading_a_fifth_of_its_wire_is_a_torque_mismatch(protocol: str) -> None:
    """The forgery the model cross-check cannot see (docs/safety.md) is caught at once by a
    drive that reports its torque, before the real wire leaves the commanded range."""
    bus = BusConfig(drives=tuple(  # type: ignore[arg-type]
        DriveConfig(node_id=n, protocol=protocol) for n in NODES[protocol]))
    script = "wait 3; jog 0.3 for 1.5; wait 3"
    with make_loop(script=script, faults=[f"loadcell-silent@{TAKEOVER_S}:device=1"],
                   bus=bus) as loop:
        attack = forged_cell(lambda: 0.2 * float(loop.plant.truth().cell_tension_n[0]))
        out = run_attacked(loop, TAKEOVER_S + 2.0, attack)
    before = [r for r in out["reports"] if r.time_s < TAKEOVER_S]
    assert {r.fault for r in before} == {FaultReason.NONE}
    assert before[-1].state is State.RUN
    faulted = next(r for r in out["reports"] if r.state is State.FAULT)
    assert faulted.fault is FaultReason.TORQUE_MISMATCH
    assert faulted.time_s - TAKEOVER_S < 0.3
    peak = max(float(t.cell_tension_n[0]) for t in out["truths"])
    assert peak < CONTROL.max_tension_n
    assert math.isfinite(peak)
