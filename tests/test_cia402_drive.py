"""Cia402Drive against the emulated CiA 402 slaves: start-up, state machine, PDOs, SYNC,
heartbeat loss, EMCY and fault reset."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import pytest

from drivers.drives.cia402.codec import (
    Emcy,
    NmtState,
    Tpdo1,
    encode_emcy,
    encode_heartbeat,
    encode_tpdo1,
    encode_tpdo2,
)
from drivers.drives.cia402.drive import FAULT_RESET_TIMEOUT_S, Cia402Drive, cia402_settings
from drivers.drives.cia402.startup import MODE_CSP, MODE_PROFILE_POSITION
from drivers.drives.cia402.states import STATE_STATUSWORD, State402
from drivers.health import HealthState
from drivers.wirearm_codec import DriveFault, DriveState
from sim.cia402_slave import Cia402Slave
from sim.protocols import StartupBus
from tests.protocol_helpers import DriveLoop, bus_config, quiet_sim

CONFIG = bus_config("cia402", (1, 2))
EDS = Path(__file__).resolve().parent.parent / "configs" / "cia402_servo.eds"


def sdo_writes(frames: list[can.Message], node_id: int) -> list[tuple[int, int, int]]:
    """(index, subindex, value) of every expedited SDO download request to `node_id`."""
    writes = []
    for frame in frames:
        data = bytes(frame.data)
        if frame.arbitration_id == 0x600 + node_id and data[0] & 0xE3 == 0x23:
            size = 4 - ((data[0] >> 2) & 3)
            index, sub = struct.unpack_from("<HB", data, 1)
            writes.append((index, sub, int.from_bytes(data[4:4 + size], "little")))
    return writes


class _SilentPlant:
    time_s = 0.0

    def handle(self, msg: can.Message, now_s: float) -> bool:
        return False

    def outgoing(self, now_s: float) -> list[can.Message]:
        return []


def test_startup_sequence_maps_pdos_sets_heartbeat_mode_and_goes_operational() -> None:
    from sim.plant import Plant

    plant = Plant(quiet_sim(), CONFIG)
    drive = Cia402Drive("drive1", cia402_settings(CONFIG, 0), produces_sync=False)
    with StartupBus(plant) as bus:
        drive.startup(bus)
    assert drive.startup_error is None and drive.mode == MODE_CSP
    frames = bus.sent
    assert (frames[0].arbitration_id, bytes(frames[0].data)) == (0x000, b"\x80\x01")
    assert (frames[-1].arbitration_id, bytes(frames[-1].data)) == (0x000, b"\x01\x01")
    writes = sdo_writes(frames, 1)
    # RPDO1: disabled while remapped, controlword + target position, on every SYNC, 50 ms
    # deadline, re-enabled at 0x201
    rpdo = [w for w in writes if w[0] in (0x1400, 0x1600)]
    assert rpdo == [(0x1400, 1, 0x80000201), (0x1400, 2, 1), (0x1400, 5, 50), (0x1600, 0, 0),
                    (0x1600, 1, 0x60400010), (0x1600, 2, 0x607A0020), (0x1600, 0, 2),
                    (0x1400, 1, 0x00000201)]
    assert (0x1A00, 1, 0x60410010) in writes and (0x1A00, 2, 0x60640020) in writes
    assert (0x1A01, 1, 0x606C0020) in writes and (0x1801, 2, 1) in writes
    assert (0x1401, 1, 0x80000301) in writes  # the unused PDOs are switched off
    assert (0x1017, 0, 20) in writes and (0x1006, 0, 2000) in writes
    assert (0x1005, 0, 0x80) in writes and (0x6060, 0, MODE_CSP) in writes
    # CSP: interpolation time period 0x60C2 = 2 x 10^-3 s, after the mode, before operational
    requests = [bytes(f.data) for f in frames if f.arbitration_id == 0x601]
    period = [bytes.fromhex("2f c2 60 01 02 00 00 00"), bytes.fromhex("2f c2 60 02 fd 00 00 00")]
    assert [r for r in requests if r[1:3] == b"\xc2\x60"] == period
    order = [(index, sub) for index, sub, _ in writes]
    assert order.index((0x6060, 0)) < order.index((0x60C2, 1)) < order.index((0x60C2, 2))
    assert plant.protocol_devices[0] is not None
    slave = plant.protocol_devices[0]
    assert isinstance(slave, Cia402Slave) and slave.operational
    assert [slave.node.get_data(0x60C2, sub) for sub in (1, 2)] == [b"\x02", b"\xfd"]
    drive.startup(bus)  # idempotent: a configured drive is not configured again


def test_profile_position_is_the_fallback_without_csp() -> None:
    from sim.plant import Plant

    plant = Plant(quiet_sim(), CONFIG)
    motor = plant.drives[0]
    slave = Cia402Slave(motor, 1, EDS, counts_per_rev=16384, gear_ratio=1.0,
                        supported_modes=0x01)
    plant.protocol_devices[0] = slave
    drive = Cia402Drive("drive1", cia402_settings(CONFIG, 0), produces_sync=False)
    with StartupBus(plant) as bus:
        drive.startup(bus)
    assert drive.mode == MODE_PROFILE_POSITION
    writes = sdo_writes(bus.sent, 1)
    assert (0x6060, 0, MODE_CSP) not in writes  # 0x6502 said no CSP
    assert not [w for w in writes if w[0] == 0x60C2]  # no interpolation outside CSP


def test_the_mode_display_is_read_back_until_the_drive_has_switched() -> None:
    from sim.plant import Plant

    plant = Plant(quiet_sim(), CONFIG)
    slave = Cia402Slave(plant.drives[0], 1, EDS, counts_per_rev=16384, gear_ratio=1.0,
                        mode_display_lag_reads=2)  # 0x6061 shows the old mode twice
    plant.protocol_devices[0] = slave
    drive = Cia402Drive("drive1", cia402_settings(CONFIG, 0), produces_sync=False)
    with StartupBus(plant) as bus:
        drive.startup(bus)
    assert drive.startup_error is None and drive.mode == MODE_CSP
    upload_6061 = bytes.fromhex("40 61 60 00 00 00 00 00")  # SDO upload request 0x6061:00
    reads = [f for f in bus.sent if f.arbitration_id == 0x601 and bytes(f.data) == upload_6061]
    assert len(reads) == 3
    assert (0x6060, 0, MODE_PROFILE_POSITION) not in sdo_writes(bus.sent, 1)


def test_velocity_unit_rpm_scales_tpdo2_and_the_profile_velocity() -> None:
    from sim.plant import Plant

    config = bus_config("cia402", (1, 2), gear_ratio=10.0, velocity_unit="rpm")
    drive = Cia402Drive("drive1", cia402_settings(config, 0), produces_sync=False)
    assert drive.handle(encode_tpdo1(1, Tpdo1(0x0637, 0)), 0.0)
    assert drive.handle(encode_tpdo2(1, 600), 0.0)  # 600 motor rpm = 1 pulley rev/s at 10:1
    status = drive.status()
    assert status is not None and status.velocity_rad_s == pytest.approx(2 * math.pi)
    plant = Plant(quiet_sim(), config)
    plant.protocol_devices[0] = Cia402Slave(plant.drives[0], 1, EDS, counts_per_rev=16384,
                                            gear_ratio=10.0, supported_modes=0x01,
                                            velocity_unit="rpm")
    with StartupBus(plant) as bus:
        drive.startup(bus)
    assert drive.mode == MODE_PROFILE_POSITION
    # the 30 rad/s plausibility limit at 10:1 is 2864.8 motor rpm, not 782283 inc/s
    assert (0x6081, 0, 2865) in sdo_writes(bus.sent, 1)


def test_a_failed_startup_is_a_fault_not_an_exception() -> None:
    settings = cia402_settings(CONFIG, 0)
    from dataclasses import replace

    drive = Cia402Drive("drive1", replace(settings, sdo_timeout_s=0.01), produces_sync=False)
    with StartupBus(_SilentPlant()) as bus:
        drive.startup(bus)
    health = drive.health(0.0)
    assert health.state is HealthState.FAULTED
    assert "start-up failed at device type 0x1000" in health.detail


def test_enable_walks_the_state_machine_and_rpdo_bytes_are_exact() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(12)
        drive = loop.drives[0]
        assert isinstance(drive, Cia402Drive)
        words = [struct.unpack_from("<H", bytes(f.data))[0] for frames in loop.sent
                 for f in frames if f.arbitration_id == 0x201]
        # no TPDO yet -> 0x00; then shutdown, switch on, enable operation, hold. Each word
        # twice: sent after SYNC k, applied at SYNC k+1, seen in the TPDO that answers it.
        assert words[:7] == [0x0000, 0x0006, 0x0006, 0x0007, 0x0007, 0x000F, 0x000F]
        assert drive.state402() is State402.OPERATION_ENABLED
        status = drive.status()
        assert status is not None and status.state is DriveState.ENABLED
        frames = loop.cycle((0.25, -0.5))
        ids = [f.arbitration_id for f in frames]
        assert ids == [0x080, 0x201, 0x202]  # the one SYNC first, then the RPDOs
        assert frames[0].dlc == 0
        # 0.25 rad * 16384 / 2 pi = 651.9 -> 652 increments
        assert bytes(frames[1].data) == bytes.fromhex("0f00") + struct.pack("<i", 652)
        assert bytes(frames[2].data) == bytes.fromhex("0f00") + struct.pack("<i", -1304)
        loop.run(100, lambda k: (0.25, -0.5))
        status = drive.status()
        assert status is not None and status.position_rad == pytest.approx(0.25, abs=1e-3)
        assert drive.health(loop.now_s).state is HealthState.FRESH


def test_sync_once_per_cycle_and_none_without_a_cycle() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(50)
        syncs = [sum(f.arbitration_id == 0x080 for f in frames) for frames in loop.sent]
        assert syncs == [1] * 50
        loop.sim.deliver()  # the last cycle's frames reach the plant
        slaves = loop.plant.protocol_devices
        counts = [s.syncs for s in slaves if isinstance(s, Cia402Slave)]
        assert counts == [50, 50]  # both slaves saw every SYNC once
        for _ in range(5):
            loop.cycle(send=False)  # a loop that does not run sends no SYNC
        assert [s.syncs for s in slaves if isinstance(s, Cia402Slave)] == [50, 50]


def _bus_orders(queued: list[int]) -> set[tuple[int, ...]]:
    """Every order in which a CAN controller that always transmits its lowest pending ID can
    put `queued` (frame IDs, in the order they were queued) on the bus, whatever the timing:
    at each moment either the next frame is queued or the bus takes the lowest pending."""
    orders: set[tuple[int, ...]] = set()

    def walk(queue_next: int, pending: frozenset[int], sent: tuple[int, ...]) -> None:
        if queue_next == len(queued) and not pending:
            orders.add(sent)
        if queue_next < len(queued):
            walk(queue_next + 1, pending | {queued[queue_next]}, sent)
        if pending:
            walk(queue_next, pending - {min(pending)}, (*sent, min(pending)))

    walk(0, frozenset(), ())
    return orders


def test_sync_precedes_every_rpdo_of_its_cycle_in_any_transmit_order() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(15)
        ids = [f.arbitration_id for f in loop.cycle((0.25, -0.5))]
        assert ids == [0x080, 0x201, 0x202]
        # FIFO, or lowest pending ID first (SYNC 0x080 wins arbitration over 0x201/0x202)
        orders = _bus_orders(ids)
        assert (0x080, 0x201, 0x202) in orders
        assert all(order[0] == 0x080 for order in orders)


def test_both_drives_apply_a_setpoint_at_the_next_cycles_sync() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(15)
        slaves = [s for s in loop.plant.protocol_devices if isinstance(s, Cia402Slave)]

        def targets() -> list[int]:
            return [int.from_bytes(s.node.get_data(0x607A, 0), "little", signed=True)
                    for s in slaves]

        loop.sim.deliver()
        assert targets() == [0, 0]
        loop.cycle((0.25, -0.5))
        loop.sim.deliver()  # this cycle's SYNC came before its RPDOs: not applied yet
        assert targets() == [0, 0]
        loop.cycle((0.25, -0.5))
        loop.sim.deliver()  # the next SYNC applies them, on both drives at once
        assert targets() == [652, -1304]


def test_missing_rpdos_trip_the_drive_deadline_and_reset_recovers() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(20)
        for _ in range(40):  # 80 ms without SYNC/RPDO: beyond the 50 ms RPDO deadline
            loop.cycle(send=False)
        loop.run(3)
        drive = loop.drives[0]
        health = drive.health(loop.now_s)
        assert health.state is HealthState.FAULTED
        assert "EMCY 0x8250 (RPDO timeout)" in health.detail
        status = drive.status()
        assert status is not None and status.faults & DriveFault.COMMAND_TIMEOUT
        drive.request_fault_reset()
        loop.drives[1].request_fault_reset()
        loop.run(15)
        assert drive.health(loop.now_s).state is HealthState.FRESH
        assert drive.status() is not None and drive.status().state is DriveState.ENABLED  # type: ignore[union-attr]


def test_emcy_from_a_motor_fault_faults_the_drive_until_reset() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(20)
        loop.plant.drives[1].raise_fault(DriveFault.OVERCURRENT)
        loop.run(3)
        drive = loop.drives[1]
        assert isinstance(drive, Cia402Drive)
        health = drive.health(loop.now_s)
        assert health.state is HealthState.FAULTED
        assert health.detail == "EMCY 0x2310 (continuous over-current), register 0x03"
        assert drive.state402() is State402.FAULT
        assert drive.health(loop.now_s).state is HealthState.FAULTED
        assert drive.health_state(loop.now_s) is HealthState.FAULTED  # the loop's fast path
        loop.run(5)
        assert drive.state402() is State402.FAULT  # enable alone does not clear a fault
        drive.request_fault_reset()
        loop.run(15)
        assert drive.state402() is State402.OPERATION_ENABLED
        assert drive.health(loop.now_s).state is HealthState.FRESH
        assert loop.drives[0].health(loop.now_s).state is HealthState.FRESH


def test_heartbeat_loss_and_a_rebooted_node_are_faults() -> None:
    settings = cia402_settings(CONFIG, 0)
    drive = Cia402Drive("drive1", settings, produces_sync=False)
    assert drive.health(0.0).state is HealthState.STALE
    assert drive.health_state(0.0) is HealthState.STALE
    tpdo = encode_tpdo1(1, Tpdo1(0x0637, 0))
    drive.handle(encode_heartbeat(1, NmtState.OPERATIONAL), 0.0)
    t = 0.0
    while t < 0.2:  # TPDOs keep coming, the heartbeat does not
        t = round(t + 0.002, 9)
        assert drive.handle(tpdo, t)
        if t < settings.heartbeat_timeout_s:
            assert drive.health(t).state is HealthState.FRESH
            assert drive.health_state(t) is HealthState.FRESH
    health = drive.health(t)
    assert health.state is HealthState.FAULTED and "heartbeat lost" in health.detail
    assert drive.health_state(t) is HealthState.FAULTED
    drive.handle(encode_heartbeat(1, NmtState.BOOT_UP), t)
    assert drive.health(t).detail == "NMT state BOOT_UP"
    drive.handle(encode_heartbeat(1, NmtState.OPERATIONAL), t)
    assert drive.health(t).state is HealthState.FRESH


def test_sdo_timeout_comes_from_the_bus_config() -> None:
    import dataclasses

    from drivers.config import BusConfig, DriveConfig
    from drivers.drives.cia402.drive import cia402_settings

    drives = (DriveConfig.of(1, "cia402", sdo_timeout_s=2.5),
              DriveConfig(node_id=2, protocol="cia402"))
    config = dataclasses.replace(BusConfig(), drives=drives)
    assert cia402_settings(config, 0).sdo_timeout_s == 2.5
    assert cia402_settings(config, 1).sdo_timeout_s == 0.3


class _ResetBench:
    """One drive fed TPDO1s by hand: `cycle(state)` is one period whose TPDO shows `state`
    (None: no TPDO this cycle); it returns the RPDO1 bytes the drive sends."""

    def __init__(self) -> None:
        self.drive = Cia402Drive("drive1", cia402_settings(CONFIG, 0), produces_sync=False)
        self.now = 0.0
        self.drive.handle(encode_heartbeat(1, NmtState.OPERATIONAL), 0.0)

    def cycle(self, state: State402 | None) -> bytes:
        self.now = round(self.now + 0.002, 9)
        if state is not None:
            self.drive.handle(encode_tpdo1(1, Tpdo1(STATE_STATUSWORD[state], 0)), self.now)
        (rpdo,) = self.drive.command_frames(0.0, 0.0, True, self.now)
        assert rpdo.arbitration_id == 0x201
        return bytes(rpdo.data)


RPDO_0000 = bytes.fromhex("0000 00000000")  # disable voltage (bit 7 low), target 0
RPDO_0080 = bytes.fromhex("8000 00000000")  # fault reset: bit 7 high


def test_a_reset_during_fault_reaction_waits_for_fault_and_sends_the_edge() -> None:
    bench = _ResetBench()
    bench.cycle(State402.FAULT_REACTION_ACTIVE)
    bench.drive.request_fault_reset()  # the operator's RESET while the drive still reacts
    sent = [bench.cycle(state) for state in (
        State402.FAULT_REACTION_ACTIVE, State402.FAULT_REACTION_ACTIVE, State402.FAULT,
        State402.FAULT, State402.FAULT)]
    assert sent == [RPDO_0000, RPDO_0000, RPDO_0080, RPDO_0000, RPDO_0000]  # one edge


def test_a_reset_waits_for_a_lagging_tpdo_only_while_an_emcy_is_active() -> None:
    bench = _ResetBench()
    bench.cycle(State402.OPERATION_ENABLED)
    bench.drive.request_fault_reset()  # RESET goes to every drive: this one is healthy
    assert bench.cycle(State402.OPERATION_ENABLED)[:2] == bytes.fromhex("0f00")
    bench.cycle(State402.FAULT)  # nothing was pending any more: no reset of a later fault
    assert bench.cycle(State402.FAULT) == RPDO_0000
    bench.cycle(State402.SWITCH_ON_DISABLED)
    bench.cycle(State402.OPERATION_ENABLED)
    bench.drive.handle(encode_emcy(1, Emcy(0x2310, 0x03, b"")), bench.now)
    bench.drive.request_fault_reset()  # after the EMCY, before a TPDO shows the fault
    sent = [bench.cycle(state) for state in (State402.OPERATION_ENABLED, None, State402.FAULT,
                                             State402.SWITCH_ON_DISABLED)]
    assert [word[:2] for word in sent[:2]] == [bytes.fromhex("0f00")] * 2
    assert sent[2:] == [RPDO_0080, bytes.fromhex("0600 00000000")]  # the edge, then shutdown
    assert bench.drive.emcy is None  # the EMCY the reset answered


def test_the_first_word_to_a_faulted_drive_is_zero_then_the_edge() -> None:
    bench = _ResetBench()
    bench.drive.request_fault_reset()
    assert [bench.cycle(State402.FAULT) for _ in range(3)] == [RPDO_0000, RPDO_0080, RPDO_0000]


def test_a_reset_request_waits_through_fault_reaction_up_to_its_timeout() -> None:
    bench = _ResetBench()
    bench.cycle(State402.FAULT_REACTION_ACTIVE)
    within = round(FAULT_RESET_TIMEOUT_S / 0.002) - 5
    bench.drive.request_fault_reset()
    assert {bench.cycle(State402.FAULT_REACTION_ACTIVE) for _ in range(within)} == {RPDO_0000}
    assert bench.cycle(State402.FAULT) == RPDO_0080  # still pending: reset
    bench.cycle(State402.FAULT)
    bench.cycle(State402.FAULT_REACTION_ACTIVE)  # the next fault
    bench.drive.request_fault_reset()
    assert {bench.cycle(State402.FAULT_REACTION_ACTIVE) for _ in range(within + 10)} == {
        RPDO_0000}
    # FAULT only after the timeout: the dropped request must not reset it
    assert {bench.cycle(State402.FAULT) for _ in range(5)} == {RPDO_0000}
