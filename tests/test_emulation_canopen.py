# mypy: disable-error-code="no-untyped-call"
# (canopen's client API is untyped)
"""Acceptance: the simulated CiA 402 drive driven by python canopen's own `BaseNode402` client
(EDS import, NMT, SDO, PDO mapping, the power state machine with and without SYNC, CSP, fault
and reset, node reset and boot-up) over a python-can virtual bus."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers.drives.cia402.states import State402
from drivers.wirearm_codec import DriveFault, DriveState
from sim.cia402_slave import Cia402Slave
from sim.config import load_sim_config
from sim.devices import SimDrive
from tests.emulation_support import DeviceServer, wait_until

ROOT = Path(__file__).resolve().parent.parent
EDS = ROOT / "configs" / "cia402_servo.eds"
NODE_ID = 5
COUNTS_PER_RAD = 16384 / 6.283185307179586


@dataclass
class Session:
    server: DeviceServer
    slave: Cia402Slave
    node: BaseNode402
    network: canopen.Network


@pytest.fixture
def session() -> Iterator[Session]:
    motor = SimDrive(load_sim_config(ROOT / "configs" / "sim.yaml").drives, 0x7F0)
    slave = Cia402Slave(motor, NODE_ID, EDS, counts_per_rev=16384, gear_ratio=1.0)
    with DeviceServer(slave, motor) as server:
        network = canopen.Network(server.client_bus)
        node = BaseNode402(NODE_ID, str(EDS))
        network.add_node(node)
        # canopen blocks on the wall clock: generous limits on a shared machine
        node.sdo.RESPONSE_TIMEOUT = 2.0
        node.TIMEOUT_SWITCH_STATE_FINAL = 5.0
        node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
        node.TIMEOUT_CHECK_TPDO = 2.0
        node.TIMEOUT_SWITCH_OP_MODE = 2.0
        notifier = can.Notifier(server.client_bus, network.listeners, timeout=0.01)
        try:
            assert wait_until(lambda: server.call(lambda: slave.link.ready))
            yield Session(server, slave, node, network)
        finally:
            network.sync.stop()
            for pdo_map in (*node.rpdo.values(), *node.tpdo.values()):
                pdo_map.stop()
            notifier.stop(0.5)


def _map(session: Session, control_kind: int = 255) -> None:
    """canopen's advice: controlword + mode in an event-driven RPDO, statusword in an
    event-driven TPDO (or both on every SYNC: `control_kind` 1); CSP target synchronous,
    position on every SYNC."""
    node = session.node
    node.rpdo.read()
    node.tpdo.read()
    rpdo1, rpdo2, tpdo1, tpdo2 = node.rpdo[1], node.rpdo[2], node.tpdo[1], node.tpdo[2]
    for pdo_map, objects, kind in ((rpdo1, (0x6040, 0x6060), control_kind),
                                   (rpdo2, (0x607A,), 1),
                                   (tpdo1, (0x6041, 0x6061), control_kind),
                                   (tpdo2, (0x6064,), 1)):
        pdo_map.clear()
        for index in objects:
            pdo_map.add_variable(index)
        pdo_map.trans_type = kind
        pdo_map.enabled = True
    tpdo1.inhibit_time = 10  # x 100 us
    tpdo1.event_timer = 50  # ms: the statusword also when nothing changes
    for pdo_map in (rpdo1, rpdo2, tpdo1, tpdo2):
        pdo_map.save()
    node.setup_402_state_machine(read_pdos=False)


def test_nmt_sdo_and_the_state_machine_by_sdo_in_pre_operational_without_sync(
        session: Session) -> None:
    node, slave = session.node, session.slave
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = 10
    assert node.nmt.wait_for_heartbeat(timeout=2.0) == "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x6502].raw & 0x80  # CSP
    with pytest.raises(SdoAbortedError) as refused:
        node.sdo[0x6041].raw = 0
    assert refused.value.code == 0x06010002  # read-only
    node.setup_402_state_machine(read_pdos=True)  # nothing mapped: statusword by SDO
    node.state = "OPERATION ENABLED"  # no SYNC, not OPERATIONAL: the controlword acts
    assert session.server.call(lambda: slave.link.motor.state) is DriveState.ENABLED
    node.state = "SWITCH ON DISABLED"
    assert session.server.call(lambda: slave.link.motor.state) is DriveState.DISABLED
    node.sdo[0x6040].raw = 0x0F  # from SWITCH ON DISABLED, enable operation is not an edge
    assert node.state == "SWITCH ON DISABLED"


def test_pdo_mapping_is_validated_with_cia_301_abort_codes(session: Session) -> None:
    sdo = session.node.sdo
    with pytest.raises(SdoAbortedError) as valid_pdo:  # RPDO1 is valid: no remapping
        sdo[0x1600][0].raw = 0
    assert valid_pdo.value.code == 0x06010000
    sdo[0x1400][1].raw = 0x80000200 + NODE_ID
    for entry in (0x12340010, 0x60410010, 0x10000020, 0x60400020):  # missing, ro, not
        with pytest.raises(SdoAbortedError) as bad:  # mappable, wrong length
            sdo[0x1600][1].raw = entry
        assert bad.value.code == 0x06040041, hex(entry)
    for sub in (1, 2, 3):
        sdo[0x1600][sub].raw = 0x607A0020
    with pytest.raises(SdoAbortedError) as too_long:  # 96 bits
        sdo[0x1600][0].raw = 3
    assert too_long.value.code == 0x06040042
    with pytest.raises(SdoAbortedError) as restricted:
        sdo[0x1400][1].raw = 0x601  # an SDO id
    assert restricted.value.code == 0x06090030
    sdo[0x1600][0].raw = 2
    sdo[0x1400][1].raw = 0x200 + NODE_ID
    assert session.slave.pdos[0][0].entries == ((0x607A, 0, 4), (0x607A, 0, 4))
    counted = session.server.call(lambda: dict(session.slave.rejections))
    assert counted == {"SDO abort 0x06010000": 1, "SDO abort 0x06040041": 4,
                       "SDO abort 0x06040042": 1, "SDO abort 0x06090030": 1}


def test_state_machine_over_event_pdos_then_csp_with_sync(session: Session) -> None:
    node, slave, server = session.node, session.slave, session.server
    node.nmt.state = "PRE-OPERATIONAL"
    _map(session)
    node.nmt.state = "OPERATIONAL"
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"  # in the event-driven RPDO, on arrival
    assert server.call(lambda: slave._i(0x6061)) == 8
    node.state = "OPERATION ENABLED"  # without SYNC: event RPDO in, event TPDO out
    assert node.statusword & 0x1000  # CSP: the drive follows the target
    start = int(node.tpdo_values.get(0x6064, 0))
    target = start + 2000
    node.rpdo[2]["Target position"].raw = target
    node.rpdo[2].start(0.002)  # the target every 2 ms, applied at the SYNCs
    session.network.sync.start(0.002)
    assert wait_until(lambda: abs(int(node.tpdo_values[0x6064]) - target) < 20)
    assert server.call(lambda: slave.syncs) > 0
    node.state = "SWITCHED ON"
    assert server.call(lambda: slave.link.motor.state) is DriveState.DISABLED


def test_state_machine_over_synchronous_pdos(session: Session) -> None:
    """Controlword in an RPDO on every SYNC, statusword in a TPDO on every SYNC: canopen
    then waits for each TPDO, and the drive acts on the controlword at its SYNC."""
    node, slave, server = session.node, session.slave, session.server
    node.nmt.state = "PRE-OPERATIONAL"
    _map(session, control_kind=1)
    node.nmt.state = "OPERATIONAL"
    node.rpdo[1].start(0.002)
    session.network.sync.start(0.002)
    node.state = "OPERATION ENABLED"
    assert server.call(lambda: slave.link.motor.state) is DriveState.ENABLED
    node.state = "READY TO SWITCH ON"
    assert server.call(lambda: slave.state) is State402.READY_TO_SWITCH_ON


def test_fault_emcy_and_reset_from_fault(session: Session) -> None:
    node, slave, server = session.node, session.slave, session.server
    node.nmt.state = "PRE-OPERATIONAL"
    _map(session)
    node.nmt.state = "OPERATIONAL"
    node.state = "OPERATION ENABLED"
    server.call(lambda: slave.link.motor.raise_fault(DriveFault.OVERCURRENT))
    emcy = node.emcy.wait(0x2310, timeout=2.0)
    assert emcy is not None and emcy.register & 0x02
    assert wait_until(lambda: node.state == "FAULT")
    node.reset_from_fault()
    assert node.state == "OPERATION ENABLED"
    assert server.call(lambda: slave.link.motor.state) is DriveState.ENABLED


def test_reset_node_boots_up_with_defaults_and_switch_on_disabled(session: Session) -> None:
    node, slave, server = session.node, session.slave, session.server
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = 10
    _map(session)
    node.nmt.state = "OPERATIONAL"
    node.state = "OPERATION ENABLED"
    node.nmt.state = "RESET"
    node.nmt.wait_for_bootup(timeout=2.0)
    assert node.sdo[0x1017].raw == 0  # communication parameters are the defaults again
    assert node.sdo[0x1600][0].raw == 0 and node.sdo[0x1800][2].raw == 255
    assert node.sdo[0x6041].raw & 0x4F == 0x40  # SWITCH ON DISABLED
    assert server.call(lambda: (slave.state, slave.link.motor.state)) == (
        State402.SWITCH_ON_DISABLED, DriveState.DISABLED)
    node.sdo[0x1017].raw = 10
    node.nmt.state = "RESET COMMUNICATION"
    node.nmt.wait_for_bootup(timeout=2.0)
    assert node.sdo[0x1017].raw == 0


def test_no_sdo_answer_in_stopped(session: Session) -> None:
    node = session.node
    node.sdo.RESPONSE_TIMEOUT = 0.2
    node.nmt.state = "STOPPED"
    with pytest.raises(SdoCommunicationError):
        node.sdo[0x1000].raw  # noqa: B018 - the read is the test
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw == 0x00020192
