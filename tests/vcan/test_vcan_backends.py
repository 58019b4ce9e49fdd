"""The closed loop over vcan0 with each third-party drive back-end (issue 7): the controller
(`wirearm run`) and the plant (`wirearm sim`, emulating CiA 402 slaves or ODrive nodes as
bus.yaml says) as separate processes reach RUN; the plant killed mid-run faults the controller.

The plant starts first: a CiA 402 start-up is a blocking SDO sequence run once, before the loop
(`Cia402Drive.startup`), so the slaves must already answer; the test waits for the plant's
load-cell frames before it starts the controller. Timing is relaxed for emulated guests (see
tests/vcan/closed_loop.py): the drives' heartbeats, watchdogs and SDO answers get seconds.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from drivers.drives.cia402.codec import (
    SYNC_ID,
    cia402_frame_ids,
)
from drivers.drives.odrive.codec import (
    odrive_frame_ids,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.vcan.closed_loop import (
    EXIT_S,
    FAULT_S,
    LOOP_RATE_HZ,
    STALE_S,
    STARTUP_S,
    WATCHDOG_S,
    Beat,
    BusWatch,
    Child,
    LoopConfigs,
    exact_filters,
    start_controller,
    start_plant,
    wait_for,
    write_loop_configs,
)
from tests.vcan.conftest import BusFactory
from tests.vcan.processes import ProcessGroup

NODES = {"cia402": (1, 2), "odrive": (10, 11)}
#: What a killed plant may show as first: its frames stale, or its drives' heartbeats missing.
# A dead plant shows as stale data, a drive heartbeat lost, or (if the loop is still moving
# the target when it dies) a pulley that no longer follows its command or a tension that no
# longer follows its setpoint: whichever window expires first under TCG.
KILLED_REASONS = (FaultReason.DRIVE_STALE, FaultReason.LOADCELL_STALE, FaultReason.DRIVE_FAULT,
                  FaultReason.FOLLOWING_ERROR, FaultReason.TENSION_TRACKING)
HOLD_S = 2.0
#: The drive's heartbeat period; missing for STALE_S, the drive is FAULTED.
HEARTBEAT_PERIOD_S = 0.1


def write_backend_configs(folder: Path, channel: str, protocol: str) -> LoopConfigs:
    """The relaxed loop configs, with both drives on ``protocol`` and TCG-proof drive timing."""
    configs = write_loop_configs(folder, channel)
    bus: dict[str, Any] = yaml.safe_load(configs.bus.read_text(encoding="utf-8"))
    # cycle_period_s is CiA 402's alone (SYNC period): an ODrive entry may not carry it
    cycle = {"cycle_period_s": 1.0 / LOOP_RATE_HZ} if protocol == "cia402" else {}
    bus["drives"] = [{
        "node_id": node_id, "protocol": protocol, **cycle,
        "heartbeat_period_s": HEARTBEAT_PERIOD_S,
        "heartbeat_timeout_s": STALE_S,
        "watchdog_timeout_s": WATCHDOG_S,
    } for node_id in NODES[protocol]]
    configs.bus.write_text(yaml.safe_dump(bus, sort_keys=False), encoding="utf-8")
    return configs


def drive_heartbeat_ids(protocol: str) -> list[int]:
    """The frame id of each drive's own heartbeat (CANopen NMT heartbeat, ODrive Heartbeat)."""
    if protocol == "cia402":
        return [cia402_frame_ids(n)["Heartbeat"] for n in NODES[protocol]]
    return [odrive_frame_ids(n)["HEARTBEAT"] for n in NODES[protocol]]


@pytest.fixture(params=sorted(NODES))
def protocol(request: pytest.FixtureRequest) -> str:
    value: str = request.param
    return value


@pytest.fixture
def configs(tmp_path: Path, vcan0: str, protocol: str) -> LoopConfigs:
    return write_backend_configs(tmp_path, vcan0, protocol)


@pytest.fixture
def watch(open_bus: BusFactory, configs: LoopConfigs, protocol: str) -> Iterator[BusWatch]:
    ids = configs.frame_ids()
    watched = (ids.heartbeat, *ids.tension, SYNC_ID, *drive_heartbeat_ids(protocol))
    reader = BusWatch(open_bus(can_filters=exact_filters(watched)), ids.heartbeat)
    yield reader
    reader.close()  # before open_bus shuts the bus down


def test_backend_loop_reaches_run_and_faults_when_the_plant_dies(
    protocol: str, configs: LoopConfigs, watch: BusWatch, processes: ProcessGroup,
    tmp_path: Path, vcan0: str,
) -> None:
    """Plant up (its load-cell frames seen), then the controller: start-up (CiA 402: NMT + SDO
    + PDO mapping against the plant process) -> RUN, held; the drives' own heartbeats are on
    the bus (and, for CiA 402, the controller's SYNC). SIGKILL the plant: FAULT, and it holds."""
    ids = configs.frame_ids()
    started = time.monotonic()
    plant = start_plant(processes, configs, vcan0, tmp_path)
    wait_for("the plant's load-cell frames",
             lambda: watch.last_seen_s(ids.tension[-1]), STARTUP_S, [plant], watch,
             must_run=[plant])
    controller = start_controller(processes, configs, vcan0, tmp_path)
    children: list[Child] = [controller, plant]

    def in_run() -> Beat | None:
        beat = watch.last_beat()
        if beat is not None and beat.state in (State.FAULT, State.ESTOP):
            pytest.fail(f"{protocol}: controller went to {beat.state.name} ({beat.fault.name}) "
                        f"before RUN\n{watch.describe()}\n"
                        + "\n".join(c.describe() for c in children), pytrace=False)
        return beat if beat is not None and beat.state is State.RUN else None

    wait_for(f"{protocol}: the controller to reach RUN", in_run, STARTUP_S, children, watch,
             must_run=children)
    print(f"{protocol}: controller in RUN {time.monotonic() - started:.1f} s after the plant "
          "started")

    held_from = time.monotonic()
    time.sleep(HOLD_S)
    held = watch.beats(held_from)
    assert len(held) >= HOLD_S * 10 / 4, "the 10 Hz heartbeat stalled"
    assert {(b.state, b.fault) for b in held} == {(State.RUN, FaultReason.NONE)}
    recent = [watch.last_seen_s(i) for i in drive_heartbeat_ids(protocol)]
    assert all(t is not None and t >= held_from for t in recent), (
        f"{protocol}: drive heartbeats missing in RUN\n{watch.describe()}")
    if protocol == "cia402":
        sync_s = watch.last_seen_s(SYNC_ID)
        assert sync_s is not None and sync_s >= held_from, "no SYNC from the controller in RUN"

    ProcessGroup.kill(plant.proc)
    killed_at = time.monotonic()
    assert plant.proc.wait(timeout=EXIT_S) == -signal.SIGKILL

    def faulted() -> Beat | None:
        return next((b for b in watch.beats(killed_at) if b.state is State.FAULT), None)

    fault = wait_for(f"{protocol}: a FAULT heartbeat after the plant was killed", faulted,
                     FAULT_S, children, watch, must_run=[controller])
    print(f"{protocol}: FAULT ({fault.fault.name}) {fault.at_s - killed_at:.2f} s after the kill")
    assert fault.fault in KILLED_REASONS, fault
    time.sleep(HOLD_S)
    after = watch.beats(fault.at_s)
    assert len(after) >= HOLD_S * 10 / 4, "the controller stopped sending heartbeats"
    assert {(b.state, b.fault) for b in after} == {(State.FAULT, fault.fault)}
    assert controller.running(), controller.describe()
