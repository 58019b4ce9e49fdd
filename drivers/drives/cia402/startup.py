"""The one-off CANopen start-up of a CiA 402 drive, with the `canopen` package, on our bus.

`configure_drive(bus, settings)` blocks (SDO round trips); it is called from
`Cia402Drive.startup`, before the loop, never from it. canopen attaches to the bus we were
given (`canopen.Network(bus)`, never `connect()`, which would open one). Its SDO client needs
the responses fed to `Network.notify`; during start-up nobody else reads the bus (the
executive's `BusReader` only drains it inside the loop), so a `can.Notifier` runs for exactly
the duration of this call and is stopped (its thread joined) before it returns. The loop then
owns the bus alone.

Sequence: NMT pre-operational; check the device profile (0x1000 = 402); PDO mapping by SDO
(RPDO1 controlword + target position, with the RPDO deadline 0x1400:05 as the drive-side
watchdog; TPDO1 statusword + position actual, TPDO2 velocity (+ torque), on every SYNC; the
other PDOs disabled); SYNC consumer 0x1005 and cycle period 0x1006; heartbeat producer 0x1017;
mode CSP (8), profile position (1) if the drive refuses CSP (each confirmed by reading the
mode display 0x6061 back, a few times over ~40 ms: a drive switches in its own time); in CSP
the interpolation time period 0x60C2 = the cycle period (the time the drive interpolates each
target over: a drive left at its default, often 1 ms, would move a 2 ms loop's steps at twice
the speed); NMT operational.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
from canopen.pdo.base import PdoMap
from canopen.sdo.exceptions import SdoError

from drivers.drives.cia402.codec import (
    RPDO1_BASE,
    SYNC_ID,
    TPDO1_BASE,
    TPDO2_BASE,
    interpolation_time_period,
)
from drivers.errors import DriverError

log = logging.getLogger("drivers.cia402")

MODE_PROFILE_POSITION = 1
MODE_CSP = 8
PROFILE_CIA402 = 402
TRANSMISSION_ON_EVERY_SYNC = 1
NOTIFIER_TIMEOUT_S = 0.02  # how long stopping the start-up notifier may wait for its thread
MODE_DISPLAY_READS = 5  # 0x6061 may show the new mode only a little after 0x6060 is written:
MODE_DISPLAY_WAIT_S = 0.01  # read it up to this often, this far apart (40 ms per mode)


class DriveStartupError(DriverError):
    """A CiA 402 drive did not complete its start-up (no answer, abort, wrong device)."""


@dataclass(frozen=True)
class StartupSettings:
    node_id: int
    eds_path: Path
    heartbeat_producer_ms: int  # 0x1017: the drive's heartbeat period
    rpdo_timeout_ms: int  # 0x1400:05: the drive faults without an RPDO this long (0: off)
    cycle_period_us: int  # 0x1006: our SYNC period, for the drive's interpolation
    profile_velocity: int  # 0x6081 in the drive's velocity unit: profile position only
    sdo_timeout_s: float = 0.3
    modes: tuple[int, ...] = (MODE_CSP, MODE_PROFILE_POSITION)  # in order of preference


@dataclass(frozen=True)
class StartupResult:
    mode: int  # the mode of operation the drive reports (0x6061)
    device_type: int


def configure_drive(bus: can.BusABC, settings: StartupSettings) -> StartupResult:
    """Run the start-up sequence; raise `DriveStartupError` naming the step that failed."""
    network = canopen.Network(bus)
    node = canopen.RemoteNode(settings.node_id, str(settings.eds_path))
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
    notifier = can.Notifier(bus, network.listeners, timeout=NOTIFIER_TIMEOUT_S)
    step = "NMT pre-operational"
    try:
        node.nmt.state = "PRE-OPERATIONAL"
        step = "device type 0x1000"
        device_type = int(node.sdo[0x1000].raw)
        if device_type & 0xFFFF != PROFILE_CIA402:
            raise DriveStartupError(
                f"node {settings.node_id}: device type 0x{device_type:08x} is not CiA 402")
        step = "PDO mapping"
        _map_pdos(node, settings)
        step = "SYNC 0x1005/0x1006"
        node.sdo[0x1005].raw = SYNC_ID  # consumer (bit 30 clear): the drive never makes SYNC
        node.sdo[0x1006].raw = settings.cycle_period_us
        step = "heartbeat producer 0x1017"
        node.sdo[0x1017].raw = settings.heartbeat_producer_ms
        step = "mode of operation 0x6060"
        mode = _select_mode(node, settings)
        if mode == MODE_CSP:
            step = "interpolation time period 0x60C2"
            _write_interpolation_period(node, settings)
        step = "NMT operational"
        node.nmt.state = "OPERATIONAL"
    except (SdoError, can.CanError, KeyError) as err:
        # KeyError: the EDS lacks an object this sequence needs (a configuration error).
        raise DriveStartupError(
            f"node {settings.node_id}: start-up failed at {step}: {err}") from err
    finally:
        notifier.stop(NOTIFIER_TIMEOUT_S * 5)
    log.info("node %d: operational in mode %d", settings.node_id, mode)
    return StartupResult(mode, device_type)


def _map_pdos(node: canopen.RemoteNode, settings: StartupSettings) -> None:
    node_id = settings.node_id
    rpdo = node.rpdo[1]
    _set_map(rpdo, RPDO1_BASE + node_id, (0x6040, 0x607A))
    rpdo.event_timer = settings.rpdo_timeout_ms  # RPDO: deadline monitoring, CiA 301 7.5.2.35
    tpdo1, tpdo2 = node.tpdo[1], node.tpdo[2]
    _set_map(tpdo1, TPDO1_BASE + node_id, (0x6041, 0x6064))
    # The torque actual value beside the velocity where the drive has it (the cross-check).
    torque = (0x6077,) if 0x6077 in node.object_dictionary else ()
    _set_map(tpdo2, TPDO2_BASE + node_id, (0x606C, *torque))
    configured = {id(rpdo), id(tpdo1), id(tpdo2)}
    for pdo_map in (*node.rpdo.values(), *node.tpdo.values()):
        if id(pdo_map) not in configured:
            # Whatever the drive had mapped must not share the bus with our traffic.
            cob_id = pdo_map.com_record[1].od.default
            pdo_map.clear()
            pdo_map.cob_id = int(cob_id) & 0x7FF
            pdo_map.enabled = False
        pdo_map.save()


def _set_map(pdo_map: PdoMap, cob_id: int, objects: tuple[int, ...]) -> None:
    pdo_map.clear()
    for index in objects:
        pdo_map.add_variable(index)
    pdo_map.cob_id = cob_id
    pdo_map.trans_type = TRANSMISSION_ON_EVERY_SYNC
    pdo_map.enabled = True


def _select_mode(node: canopen.RemoteNode, settings: StartupSettings) -> int:
    supported = _supported_modes(node)
    for mode in settings.modes:
        if supported is not None and not supported & (1 << (mode - 1)):
            continue
        try:
            node.sdo[0x6060].raw = mode
        except canopen.SdoAbortedError as err:
            log.warning("node %d: mode %d refused (%s)", settings.node_id, mode, err)
            continue
        shown = _mode_display(node, mode)
        if shown == mode:
            if mode == MODE_PROFILE_POSITION:
                node.sdo[0x6081].raw = settings.profile_velocity
            return mode
        log.warning("node %d: mode %d written, 0x6061 still shows %d after %d reads",
                    settings.node_id, mode, shown, MODE_DISPLAY_READS)
    raise DriveStartupError(
        f"node {settings.node_id}: none of the modes {settings.modes} is supported and shown "
        f"in 0x6061 "
        f"(0x6502 = {'unknown' if supported is None else hex(supported)})")


def _mode_display(node: canopen.RemoteNode, mode: int) -> int:
    """0x6061 once it shows `mode`, or as it is after MODE_DISPLAY_READS reads."""
    shown = int(node.sdo[0x6061].raw)
    for _ in range(MODE_DISPLAY_READS - 1):
        if shown == mode:
            break
        time.sleep(MODE_DISPLAY_WAIT_S)
        shown = int(node.sdo[0x6061].raw)
    return shown


def _write_interpolation_period(node: canopen.RemoteNode, settings: StartupSettings) -> None:
    """0x60C2:01 value, 0x60C2:02 index (value x 10^index s) = the cycle period. A drive whose
    EDS has no 0x60C2 interpolates over its own period: warned, not refused."""
    try:
        value, index = interpolation_time_period(settings.cycle_period_us)
    except ValueError as err:
        raise DriveStartupError(f"node {settings.node_id}: {err}") from err
    if 0x60C2 not in node.object_dictionary:
        log.warning("node %d: the EDS has no 0x60C2: the drive interpolates CSP targets over "
                    "its own period, not the %d us cycle", settings.node_id,
                    settings.cycle_period_us)
        return
    node.sdo[0x60C2][1].raw = value
    node.sdo[0x60C2][2].raw = index


def _supported_modes(node: canopen.RemoteNode) -> int | None:
    """0x6502 bit (mode - 1) per supported mode; None if the drive does not say."""
    if 0x6502 not in node.object_dictionary:
        return None
    try:
        return int(node.sdo[0x6502].raw)
    except canopen.SdoAbortedError:
        return None
