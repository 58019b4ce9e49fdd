"""No frame crashes a simulated device or the plant: random frames (hypothesis) at each of
them, and the frames that used to raise (an RPDO the object dictionary refuses, an RPDO
shorter than its mapping) through the lock-step plant."""

from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.bench_emulation_fuzz import TARGETS, configured_cia402, feed, sim_config
from sim.cia402_slave import MODE_CSP, Cia402Slave
from sim.devices import SimDrive
from tests.protocol_helpers import DriveLoop, bus_config

pytestmark = pytest.mark.slow  # property tests of thousands of frames per device
SPREAD_OVER_WORKERS = True  # one property test per device, none shared (tests/conftest.py)

_IDS = st.one_of(st.sampled_from([0x000, 0x080, 0x081, 0x181, 0x201, 0x301, 0x601, 0x701,
                                  0x021, 0x010, 0x067, 0x06C, 0x158, 0x14B, 0x147]),
                 st.integers(0, 0x7FF))
_FRAMES = st.builds(
    lambda frame_id, data, extended, remote: can.Message(
        arbitration_id=frame_id, data=data, is_extended_id=extended, is_remote_frame=remote),
    _IDS, st.binary(max_size=8), st.sampled_from([False] * 19 + [True]),
    st.sampled_from([False] * 9 + [True]))


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_random_frames_never_raise_out_of_a_device_or_the_plant(name: str) -> None:
    @settings(max_examples=25 if name.startswith("plant") else 120, deadline=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(frames=st.lists(_FRAMES, max_size=80))
    def check(frames: list[can.Message]) -> None:
        result = feed(TARGETS[name](), frames)
        assert result.exceptions == 0, result.first_exception
        assert result.internal_errors == 0

    check()


def _rpdo(cob_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


SYNC = _rpdo(0x080, b"")


def _slave() -> tuple[Cia402Slave, SimDrive]:
    motor = SimDrive(sim_config().drives, 0x7F0)
    return configured_cia402(motor), motor


def test_an_rpdo_whose_mode_the_drive_refuses_is_counted_and_the_mode_kept() -> None:
    slave, _ = _slave()
    for mode in (0, 3, -1):  # no mode, profile velocity (not supported), vendor mode
        assert slave.handle(_rpdo(0x301, bytes((mode & 0xFF,))), 0.07)
        slave.handle(SYNC, 0.07)
    assert slave.rejections["RPDO value refused 0x6060"] == 3
    assert slave._i(0x6061) == MODE_CSP and slave.internal_errors == 0


def test_an_rpdo_shorter_than_its_mapping_is_not_processed_and_sends_one_emcy() -> None:
    slave, _ = _slave()
    slave.outgoing(0.07)
    target = (1000).to_bytes(4, "little", signed=True)
    for _ in range(3):
        slave.handle(_rpdo(0x201, b"\x0f\x00" + target[:2]), 0.07)  # 4 of its 6 bytes
        slave.handle(SYNC, 0.07)
    assert slave._i(0x607A) == 0  # never applied
    assert slave.rejections["RPDO shorter than its mapping"] == 3
    emcy = [bytes(f.data) for f in slave.outgoing(0.07) if f.arbitration_id == 0x081]
    assert emcy == [bytes.fromhex("1082 11 0000000000")]  # 0x8210 once, communication bit
    slave.handle(_rpdo(0x201, b"\x0f\x00" + target), 0.071)  # a whole one: error over
    slave.handle(SYNC, 0.071)
    assert slave._i(0x607A) == 1000
    emcy = [bytes(f.data) for f in slave.outgoing(0.071) if f.arbitration_id == 0x081]
    assert emcy == [bytes(8)]  # error reset


def test_bad_rpdos_through_the_lockstep_plant_are_counted_not_raised() -> None:
    config = bus_config("cia402", (1, 2))
    with DriveLoop(config) as loop:
        loop.run(15)
        slave = loop.plant.protocol_devices[0]
        assert isinstance(slave, Cia402Slave)
        for frame in (_rpdo(0x201, b"\x0f"), _rpdo(0x201, b""), _rpdo(0x601, b"\x40")):
            loop.sim.controller_bus.send(frame)
        loop.run(15)  # the plant keeps going and the drives keep tracking
        assert slave.rejections["RPDO shorter than its mapping"] == 2
        assert slave.rejections["SDO request length"] == 1
        assert slave.internal_errors == 0
        assert loop.plant.time_s == pytest.approx(loop.now_s)


def test_the_fuzz_benchmark_reports_rejections_per_device(
        capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks.bench_emulation_fuzz import main

    assert main(["--frames", "400", "--seed", "3"]) == 0
    table = capsys.readouterr().out.splitlines()
    rows = {line[:22].strip(): line[22:].split() for line in table[1:]}
    assert set(rows) == {"Cia402Slave", "OdriveNode", "SimDrive", "Plant (wirearm)",
                         "Plant (cia402)", "Plant (odrive)"}
    # frames, used, rejected, exceptions, internal errors
    assert all(int(row[0]) == 400 and int(row[2]) > 0 and row[3:5] == ["0", "0"]
               for row in rows.values())
