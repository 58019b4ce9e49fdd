"""The simulated CiA 402 drive's CiA 301/402 details, frame by frame on plant time: CSP
interpolation over 0x60C2, statusword bits 12/13, TPDO transmission types and timers, NMT
STOPPED, reset communication."""

from __future__ import annotations

import struct

import can

from benchmarks.bench_emulation_fuzz import configured_cia402, sdo, sim_config
from drivers.drives.cia402.states import State402
from drivers.wirearm_codec import DriveState
from sim.cia402_slave import Cia402Slave
from sim.devices import SimDrive

INC_PER_RAD = 16384 / 6.283185307179586
SYNC = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)


def _frame(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


class Bench:
    """A configured slave (see `configured_cia402`) and its motor on a 1 ms plant tick."""

    def __init__(self) -> None:
        self.motor = SimDrive(sim_config().drives, 0x7F0)
        self.slave: Cia402Slave = configured_cia402(self.motor)
        self.now_s = 0.06
        self.sent: list[can.Message] = []

    def write(self, index: int, subindex: int, value: int, command: int = 0x23) -> bytes:
        self.slave.handle(sdo(1, command, index, subindex, value), self.now_s)
        return next(bytes(f.data) for f in self.collect() if f.arbitration_id == 0x581)

    def collect(self) -> list[can.Message]:
        frames = self.slave.outgoing(self.now_s)
        self.sent.extend(frames)
        return frames

    def tick(self, ticks: int = 1) -> None:
        for _ in range(ticks):
            self.now_s = round(self.now_s + 0.001, 9)
            self.motor.advance(0.001, self.now_s)
            self.slave.advance(self.now_s)
            self.collect()

    def cycle(self, controlword: int, target: int) -> None:
        """SYNC, then RPDO1 (applied at the next SYNC), then one 2 ms period."""
        self.slave.handle(SYNC, self.now_s)
        self.slave.handle(_frame(0x201, struct.pack("<Hi", controlword, target)), self.now_s)
        self.collect()
        self.tick(2)

    def live(self, index: int) -> int:
        """What a master reads now (the drive computes its actual values on demand)."""
        signed = index in (0x6064, 0x606C)
        return int.from_bytes(self.slave.node.get_data(index, 0), "little", signed=signed)

    def of(self, frame_id: int) -> list[bytes]:
        return [bytes(f.data) for f in self.sent if f.arbitration_id == frame_id]


def test_csp_interpolates_over_0x60c2_so_the_velocity_at_sync_has_no_dip() -> None:
    bench = Bench()
    assert bench.write(0x60C2, 1, 2, 0x2F)[0] == 0x60  # 2 x 10^-3 s: the SYNC period
    for k in range(300):  # 10 increments per 2 ms: 1.9175 rad/s
        bench.cycle(0x0F, 10 * max(0, k - 20))
    velocity = [struct.unpack("<i", data)[0] / INC_PER_RAD for data in bench.of(0x281)[-50:]]
    commanded = 10 / 0.002 / INC_PER_RAD
    assert all(abs(v - commanded) < 0.005 * commanded for v in velocity), velocity[:5]


def test_csp_statusword_follows_command_and_following_error_bits() -> None:
    bench = Bench()
    bench.cycle(0x0F, 0)
    statusword = bench.live(0x6041)
    assert statusword & 0x6F == 0x27 and statusword & 0x1000 and not statusword & 0x2000
    assert bench.write(0x6065, 0, 20)[0] == 0x60  # following error window: 20 increments
    bench.slave.handle(SYNC, bench.now_s)
    bench.slave.handle(_frame(0x201, struct.pack("<Hi", 0x0F, 600)), bench.now_s)
    bench.slave.handle(SYNC, bench.now_s)  # a 600-increment step: the motor lags behind
    bench.tick()
    assert struct.unpack_from("<H", bench.of(0x181)[-1])[0] & 0x2000  # in the event TPDO
    bench.cycle(0x06, 600)  # shutdown (applied at the next SYNC): no following error
    bench.cycle(0x06, 600)  # outside operation
    assert not bench.live(0x6041) & 0x3000


def test_tpdo_types_event_timer_and_inhibit_time() -> None:
    bench = Bench()
    bench.write(0x1801, 1, 0x80000281)
    bench.write(0x1801, 2, 0, 0x2F)  # TPDO2 acyclic synchronous: at SYNC, only when changed
    bench.write(0x1801, 1, 0x281)
    bench.write(0x1800, 5, 20, 0x2B)  # TPDO1 (event-driven): also every 20 ms
    bench.sent.clear()
    for _ in range(5):  # standing still: velocity 0 does not change
        bench.slave.handle(SYNC, bench.now_s)
        bench.tick(2)
    assert len(bench.of(0x281)) <= 1
    bench.tick(100)  # 100 ms of nothing changing: the event timer alone
    assert 4 <= len(bench.of(0x181)) <= 7
    bench.sent.clear()
    bench.write(0x6040, 0, 0x06, 0x2B)  # a change: at once (inhibit time 1 ms has passed)
    assert struct.unpack_from("<H", bench.of(0x181)[-1])[0] & 0x6F == 0x21


def test_event_driven_rpdo_acts_on_arrival_without_sync() -> None:
    bench = Bench()
    assert bench.write(0x1400, 1, 0x80000201)[0] == 0x60
    assert bench.write(0x1400, 2, 255, 0x2F)[0] == 0x60
    assert bench.write(0x1400, 1, 0x201)[0] == 0x60
    bench.slave.handle(_frame(0x201, struct.pack("<Hi", 0x06, 0)), bench.now_s)
    assert bench.slave.state is State402.READY_TO_SWITCH_ON
    assert bench.motor.state is DriveState.DISABLED


def test_nmt_stopped_takes_voltage_off_and_answers_no_sdo() -> None:
    bench = Bench()
    bench.cycle(0x0F, 0)
    motor_states = [bench.motor.state]
    bench.slave.handle(_frame(0x000, bytes((0x02, 1))), bench.now_s)
    motor_states.append(bench.motor.state)
    assert motor_states == [DriveState.ENABLED, DriveState.DISABLED]
    assert bench.slave.state is State402.SWITCH_ON_DISABLED
    bench.sent.clear()
    bench.slave.handle(sdo(1, 0x40, 0x1000, 0, 0), bench.now_s)
    bench.tick(30)
    assert bench.of(0x581) == [] and bench.of(0x181) == []
    assert bench.of(0x701)[-1] == b"\x04"  # the heartbeat says STOPPED


def test_reset_communication_boots_up_with_the_default_mapping() -> None:
    bench = Bench()
    bench.sent.clear()
    bench.slave.handle(_frame(0x000, bytes((0x82, 0))), bench.now_s)  # all nodes
    bench.collect()
    assert bench.of(0x701) == [b"\x00"]  # boot-up
    assert bench.slave.nmt_state == "PRE-OPERATIONAL"
    assert bench.slave._u(0x1600, 0) == 0 and bench.slave._u(0x1017) == 0
    assert bench.slave.state is State402.SWITCH_ON_DISABLED
    assert bench.slave._i(0x6061) == 8  # the application keeps its mode: not a reset node


def test_profile_position_moves_on_the_new_set_point_edge_and_acknowledges() -> None:
    bench = Bench()
    assert bench.write(0x6040, 0, 0x07, 0x2B)[0] == 0x60  # disable operation
    assert bench.write(0x6060, 0, 1, 0x2F)[0] == 0x60  # profile position
    assert bench.write(0x6040, 0, 0x0F, 0x2B)[0] == 0x60  # enable: holds where it is
    assert bench.write(0x607A, 0, 500)[0] == 0x60
    bench.tick(50)
    assert abs(bench.live(0x6064)) < 5  # no edge yet: the target is not taken
    assert bench.write(0x6040, 0, 0x1F, 0x2B)[0] == 0x60  # bit 4 rises: go
    assert bench.live(0x6041) & 0x1000  # set-point acknowledged
    bench.tick(300)
    assert abs(bench.live(0x6064) - 500) < 5
