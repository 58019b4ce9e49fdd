"""Random frames at every simulated device and at the plant.

    python benchmarks/bench_emulation_fuzz.py [--frames N] [--seed S]


Each target gets N random frames (default 100 000): half on the ids it listens to (with SDO
requests, NMT commands and PDO mapping writes built to reach deep into a CANopen node), half
anywhere in the 11-bit range, some extended/remote/error frames, any length 0-8. Time moves
1 ms every `FRAMES_PER_TICK` frames (the device's tick: advance/outgoing, or the plant's
step). Prints per target the frames used, the rejections it counted (by reason, top few) and
the exceptions: a frame that escapes as an exception, or that the device caught as an
internal error, is a bug. `main()` returns 1 if any target had one.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import random
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from drivers.config import BusConfig, DriveConfig
from sim.cia402_slave import Cia402Slave
from sim.config import SimConfig, load_sim_config
from sim.devices import SimDrive
from sim.odrive_node import OdriveNode
from sim.plant import Plant

ROOT = Path(__file__).resolve().parent.parent
SIM_YAML = ROOT / "configs" / "sim.yaml"
EDS = ROOT / "configs" / "cia402_servo.eds"
FRAMES_PER_TICK = 20
TICK_S = 0.001
_SDO_COMMANDS = (0x40, 0x2F, 0x2B, 0x27, 0x23, 0x22, 0x21, 0x00, 0x10, 0x01, 0x60, 0x70,
                 0x80, 0xA0, 0xC0, 0xC4, 0x41, 0x43)
_NMT_COMMANDS = (0x01, 0x01, 0x01, 0x01, 0x02, 0x80, 0x81, 0x82, 0x7F)
_OD_INDICES = (0x1000, 0x1001, 0x1005, 0x1006, 0x1017, 0x1400, 0x1401, 0x1600, 0x1601, 0x1800,
               0x1801, 0x1A00, 0x1A01, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x6065, 0x607A,
               0x60C2, 0x6502, 0x1234)
_MAP_VALUES = (0x60400010, 0x607A0020, 0x60600008, 0x60410010, 0x60640020, 0x10000020,
               0x60400020, 0x12340010, 0x606C0020, 0x00050008, 0)


def sim_config() -> SimConfig:
    return load_sim_config(SIM_YAML)


class Target:
    """A device (or the plant) with one way to feed it frames and to read its counters."""

    def __init__(self, name: str, handle: Callable[[can.Message, float], object],
                 tick: Callable[[float], object], ids: Callable[[], set[int]],
                 rejections: Callable[[], collections.Counter[str]],
                 internal_errors: Callable[[], int]) -> None:
        self.name, self.handle, self.tick, self.ids = name, handle, tick, ids
        self.rejections, self.internal_errors = rejections, internal_errors


def sdo(node_id: int, command: int, index: int, subindex: int, value: int) -> can.Message:
    data = struct.pack("<BHBI", command, index, subindex, value & 0xFFFFFFFF)
    return can.Message(arbitration_id=0x600 + node_id, data=data, is_extended_id=False)


def configured_cia402(motor: SimDrive, node_id: int = 1) -> Cia402Slave:
    """A slave as a master leaves it: RPDO1 controlword + target (every SYNC), RPDO2 mode
    (event-driven), TPDO1 statusword + position (on change, 1 ms inhibit), TPDO2 velocity (every
    SYNC); CSP, OPERATIONAL, OPERATION ENABLED."""
    slave = Cia402Slave(motor, node_id, EDS, counts_per_rev=16384, gear_ratio=1.0)
    motor.advance(0.06, 0.06)  # past the motor's power-up
    writes = [
        (0x1400, 1, 0x80000200 + node_id), (0x1400, 2, 1), (0x1600, 0, 0),
        (0x1600, 1, 0x60400010), (0x1600, 2, 0x607A0020), (0x1600, 0, 2),
        (0x1400, 1, 0x200 + node_id), (0x1401, 1, 0x80000300 + node_id), (0x1401, 2, 255),
        (0x1601, 0, 0), (0x1601, 1, 0x60600008), (0x1601, 0, 1), (0x1401, 1, 0x300 + node_id),
        (0x1800, 1, 0x80000180 + node_id), (0x1800, 3, 10), (0x1A00, 0, 0),
        (0x1A00, 1, 0x60410010), (0x1A00, 2, 0x60640020), (0x1A00, 0, 2),
        (0x1800, 1, 0x180 + node_id), (0x1801, 1, 0x80000280 + node_id), (0x1801, 2, 1),
        (0x1A01, 0, 0), (0x1A01, 1, 0x606C0020), (0x1A01, 0, 1), (0x1801, 1, 0x280 + node_id),
        (0x1017, 0, 20), (0x6060, 0, 8), (0x6040, 0, 6), (0x6040, 0, 7), (0x6040, 0, 15)]
    for index, subindex, value in writes:
        variable = slave.node.object_dictionary.get_variable(index, subindex)
        assert variable is not None, (hex(index), subindex)
        command = {1: 0x2F, 2: 0x2B, 4: 0x23}[len(variable) // 8]
        slave.handle(sdo(node_id, command, index, subindex, value), 0.06)
        answer = slave.outgoing(0.06)[-1]
        assert answer.data[0] == 0x60, f"0x{index:04X}:{subindex} refused: {answer}"
    slave.handle(can.Message(arbitration_id=0, data=bytes((1, node_id)), is_extended_id=False),
                 0.06)
    slave.outgoing(0.06)
    return slave


def cia402_target() -> Target:
    motor = SimDrive(sim_config().drives, 0x7F0)
    slave = configured_cia402(motor)
    clock = {"last": 0.06}

    def tick(now_s: float) -> None:
        motor.advance(now_s - clock["last"], now_s)
        clock["last"] = now_s
        slave.advance(now_s)
        slave.outgoing(now_s)

    return Target("Cia402Slave", slave.handle, tick, slave.receive_ids,
                  lambda: slave.rejections, lambda: slave.internal_errors)


def odrive_target() -> Target:
    motor = SimDrive(sim_config().drives, 0x7F0)
    node = OdriveNode(motor, 3, gear_ratio=2.0, heartbeat_period_s=0.02, watchdog_timeout_s=0.05)
    clock = {"last": 0.0}

    def tick(now_s: float) -> None:
        motor.advance(now_s - clock["last"], now_s)
        clock["last"] = now_s
        node.advance(now_s)
        node.outgoing(now_s)
        node.status_frames(now_s)

    return Target("OdriveNode", node.handle, tick, node.receive_ids,
                  lambda: node.rejections, lambda: node.internal_errors)


def sim_drive_target() -> Target:
    motor = SimDrive(sim_config().drives, 0x051)
    clock = {"last": 0.0}
    seen: collections.Counter[str] = collections.Counter()

    def handle(msg: can.Message, now_s: float) -> bool:
        before = motor.commands_rejected
        used = motor.handle(msg, now_s)
        if motor.commands_rejected > before:
            seen["DriveCommand rejected (CRC, counter, layout)"] += 1
        return used

    def tick(now_s: float) -> None:
        motor.advance(now_s - clock["last"], now_s)
        clock["last"] = now_s
        motor.status_frame(now_s)

    return Target("SimDrive", handle, tick, lambda: {0x021}, lambda: seen, lambda: 0)


def plant_target(protocol: str) -> Target:
    nodes = {"wirearm": (1, 2), "cia402": (1, 2), "odrive": (10, 11)}[protocol]
    config = BusConfig(drives=tuple(  # type: ignore[arg-type]
        DriveConfig(node_id=n, protocol=protocol) for n in nodes))
    plant = Plant(sim_config(), config)
    ids = set(plant.ids.plant_receive_ids())
    for device in plant.protocol_devices:
        if device is not None:
            ids |= device.receive_ids()

    def tick(now_s: float) -> None:
        plant.step(now_s)
        plant.outgoing(now_s)

    def rejections() -> collections.Counter[str]:
        total: collections.Counter[str] = collections.Counter()
        for device in plant.protocol_devices:
            total.update(getattr(device, "rejections", {}))
        total["DriveCommand rejected"] = sum(d.commands_rejected for d in plant.drives)
        return total

    def internal() -> int:
        return (sum(getattr(d, "internal_errors", 0) for d in plant.protocol_devices)
                + getattr(plant, "internal_errors", 0))

    return Target(f"Plant ({protocol})", plant.handle, tick, lambda: ids, rejections, internal)


TARGETS: dict[str, Callable[[], Target]] = {
    "cia402": cia402_target, "odrive": odrive_target, "simdrive": sim_drive_target,
    "plant-wirearm": lambda: plant_target("wirearm"),
    "plant-cia402": lambda: plant_target("cia402"),
    "plant-odrive": lambda: plant_target("odrive"),
}


def random_frame(rng: random.Random, ids: list[int]) -> can.Message:
    """One frame: on a listened-to id (or next to one) half the time, else anywhere."""
    frame_id = rng.choice(ids) if rng.random() < 0.5 else rng.randrange(0x800)
    kind = rng.random()
    if frame_id == 0 and kind < 0.8:
        data = bytes((rng.choice(_NMT_COMMANDS), rng.choice((0, 0, 1, 2, 10, 11, 99))))
    elif 0x600 < frame_id < 0x680 and kind < 0.7:
        value = rng.choice(_MAP_VALUES) if rng.random() < 0.5 else rng.getrandbits(32)
        data = struct.pack("<BHBI", rng.choice(_SDO_COMMANDS), rng.choice(_OD_INDICES),
                           rng.randrange(7), value)
        data = data[:rng.randrange(9)] if rng.random() < 0.1 else data
    else:
        data = rng.randbytes(rng.randrange(9))
    flags = rng.random()
    return can.Message(arbitration_id=frame_id if flags > 0.02 else rng.getrandbits(29),
                       data=data, is_extended_id=flags <= 0.02,
                       is_remote_frame=0.02 < flags <= 0.04, is_error_frame=0.04 < flags <= 0.05)


def random_frames(rng: random.Random, target: Target, count: int) -> Iterator[can.Message]:
    for _ in range(count):
        ids = sorted(target.ids())
        near = ids + [i + 1 for i in ids] + [max(0, i - 1) for i in ids]
        yield random_frame(rng, near)


@dataclass
class FuzzResult:
    name: str
    frames: int
    used: int = 0
    exceptions: int = 0
    first_exception: str = ""
    rejections: collections.Counter[str] = dataclasses.field(default_factory=collections.Counter)
    internal_errors: int = 0


def feed(target: Target, frames: Iterator[can.Message] | list[can.Message],
         start_s: float = 0.06) -> FuzzResult:
    """Hand every frame to the target, ticking it every FRAMES_PER_TICK frames."""
    result = FuzzResult(target.name, 0)
    now_s = start_s
    for count, msg in enumerate(frames, 1):
        try:
            result.used += bool(target.handle(msg, now_s))
            if count % FRAMES_PER_TICK == 0:
                now_s = round(now_s + TICK_S, 9)
                target.tick(now_s)
        except Exception as err:  # what this run is looking for
            result.exceptions += 1
            result.first_exception = result.first_exception or f"{type(err).__name__}: {err}"
        result.frames = count
    result.rejections = collections.Counter(target.rejections())
    result.internal_errors = target.internal_errors()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames per target")
    parser.add_argument("--seed", type=int, default=18)
    args = parser.parse_args(argv)
    failed = False
    print(f"{'target':<22}{'frames':>9}{'used':>8}{'rejected':>10}{'exceptions':>12}"
          f"{'internal':>10}  top rejection reasons")
    for name, make in TARGETS.items():
        target = make()
        result = feed(target, random_frames(random.Random(f"{args.seed}-{name}"), target,
                                            args.frames))
        top = ", ".join(f"{reason} {n}" for reason, n in result.rejections.most_common(4))
        print(f"{result.name:<22}{result.frames:>9}{result.used:>8}"
              f"{sum(result.rejections.values()):>10}{result.exceptions:>12}"
              f"{result.internal_errors:>10}  {top}")
        if result.exceptions or result.internal_errors:
            failed = True
            print(f"  first exception: {result.first_exception}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
