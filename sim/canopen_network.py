"""canopen's network without a bus on plant time, the PDOs, and CiA 301's write checks.

`SimNetwork` is what `canopen.LocalNode` sends through: frames go to an outbox the plant
returns from `outgoing`, and periodic sends (the heartbeat) are emitted on plant time instead
of python-can's threads, so an emulated node is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import canopen
from canopen import objectdictionary
from canopen.network import PeriodicMessageTask
from canopen.sdo.exceptions import SdoAbortedError

ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_VALUE_RANGE = 0x06090030
INVALID = 0x80000000  # COB-ID bit 31: PDO not valid
EXTENDED = 0x20000000  # COB-ID bit 29: 29-bit id (not offered)
RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
_TRANSMISSION_TYPES = frozenset((*range(241), 254, 255))  # 252/253 (RTR only): not offered


def restricted_cob_id(cob_id: int) -> bool:
    """CiA 301 Table 'restricted CAN-IDs': never a PDO's (NMT, SYNC/EMCY range, TIME, SDO,
    NMT error control, LSS)."""
    return (cob_id <= 0x07F or 0x101 <= cob_id <= 0x180 or 0x581 <= cob_id <= 0x5FF
            or 0x601 <= cob_id <= 0x67F or 0x6E0 <= cob_id <= 0x6FF
            or 0x701 <= cob_id <= 0x77F or cob_id >= 0x780)


class SimPeriodicTask(PeriodicMessageTask):
    """canopen's periodic send on plant time (first frame one period after the start)."""

    def __init__(self, network: SimNetwork, can_id: int, data: bytes, period_s: float) -> None:
        # No super().__init__: it would start a python-can thread on a bus we do not have.
        self.msg = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
        self.period = period_s
        self.next_s = network.now_s + period_s
        self.active = True

    def stop(self) -> None:
        self.active = False

    def update(self, data: bytes) -> None:
        self.msg = can.Message(arbitration_id=self.msg.arbitration_id, data=bytes(data),
                               is_extended_id=False)


class SimNetwork(canopen.Network):
    """A canopen network with no bus: an outbox and plant-time periodic tasks."""

    def __init__(self) -> None:
        super().__init__(bus=None)
        self.now_s = 0.0
        self.outbox: list[can.Message] = []
        self.tasks: list[SimPeriodicTask] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.outbox.append(can.Message(arbitration_id=can_id, data=bytes(data),
                                       is_extended_id=False, is_remote_frame=remote))

    def send_periodic(self, can_id: int, data: bytes, period: float,
                      remote: bool = False) -> PeriodicMessageTask:
        del remote
        task = SimPeriodicTask(self, can_id, data, period)
        self.tasks = [t for t in self.tasks if t.active] + [task]
        return task

    def take(self, now_s: float) -> list[can.Message]:
        """Periodic frames due by now_s (one per task even if late), then the outbox."""
        frames: list[can.Message] = []
        for task in self.tasks:
            if task.active and task.next_s <= now_s + 1e-9:
                frames.append(task.msg)
                task.next_s = max(task.next_s + task.period, now_s)
        frames.extend(self.outbox)
        self.outbox = []
        return frames


@dataclass(frozen=True)
class Pdo:
    """One valid PDO as the object dictionary configures it; `entries`: (index, sub, bytes)."""

    number: int
    cob_id: int
    transmission_type: int
    event_timer_ms: int
    inhibit_100us: int
    entries: tuple[tuple[int, int, int], ...]

    @property
    def size(self) -> int:
        return sum(size for _, _, size in self.entries)

    @property
    def synchronous(self) -> bool:
        return self.transmission_type <= 240


# -- CiA 301's checks of writes to the communication objects (raising the SDO abort) ----------
def _u(node: canopen.LocalNode, index: int, subindex: int = 0) -> int:
    stored = node.data_store.get(index)
    data = stored[subindex] if stored is not None and subindex in stored else (
        node.get_data(index, subindex))
    return int.from_bytes(data, "little")


def mapping_entry_problem(node: canopen.LocalNode, entry: int, *, receive: bool) -> str | None:
    """Why a PDO mapping entry (index << 16 | sub << 8 | bits) cannot be mapped, or None."""
    index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
    whole = node.object_dictionary.get(index)
    obj = node.object_dictionary.get_variable(index, subindex)
    if obj is None or (isinstance(whole, objectdictionary.ODVariable) and subindex):
        return "no such object"
    if not obj.pdo_mappable:
        return "not mappable"
    if (receive and not obj.writable) or (not receive and not obj.readable):
        return "wrong access type"
    if bits == 0 or bits % 8 or bits != len(obj):
        return "wrong length"
    return None


def check_communication_write(node: canopen.LocalNode, index: int, subindex: int,
                              value: int) -> None:
    """Raise `SdoAbortedError` for a write to 0x1005 or the PDO parameters CiA 301 refuses."""
    if index == 0x1005 and value & (0x40000000 | EXTENDED):
        raise SdoAbortedError(ABORT_VALUE_RANGE)  # SYNC consumer, 11-bit, only
    comm_base = next((b for b in (RPDO_COMM, TPDO_COMM) if b <= index < b + 0x200), None)
    map_base = next((b for b in (RPDO_MAP, TPDO_MAP) if b <= index < b + 0x200), None)
    if comm_base is not None:
        _check_comm_parameter(node, index, subindex, value)
    elif map_base is not None:
        comm_index = index - map_base + (RPDO_COMM if map_base == RPDO_MAP else TPDO_COMM)
        _check_mapping(node, index, subindex, value, comm_index, map_base == RPDO_MAP)


def _check_comm_parameter(node: canopen.LocalNode, index: int, subindex: int,
                          value: int) -> None:
    if subindex == 1:
        current = _u(node, index, 1)
        if not value & INVALID:
            if value & EXTENDED or restricted_cob_id(value & 0x7FF):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if not current & INVALID and (current ^ value) & 0x7FF:
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # a valid PDO keeps its COB-ID
    elif subindex == 2 and value not in _TRANSMISSION_TYPES:
        raise SdoAbortedError(ABORT_VALUE_RANGE)


def _check_mapping(node: canopen.LocalNode, index: int, subindex: int, value: int,
                   comm_index: int, receive: bool) -> None:
    if comm_index in node.object_dictionary and not _u(node, comm_index, 1) & INVALID:
        raise SdoAbortedError(ABORT_UNSUPPORTED_ACCESS)  # remap only a disabled PDO
    if subindex != 0:
        if _u(node, index, 0) != 0:
            raise SdoAbortedError(ABORT_UNSUPPORTED_ACCESS)  # sub-index 0 first to 0
        if value and mapping_entry_problem(node, value, receive=receive) is not None:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        return
    if node.object_dictionary.get_variable(index, value) is None or value > 64:
        raise SdoAbortedError(ABORT_VALUE_RANGE)
    bits = 0
    for sub in range(1, value + 1):
        entry = _u(node, index, sub)
        if mapping_entry_problem(node, entry, receive=receive) is not None:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        bits += entry & 0xFF
    if bits > 64:
        raise SdoAbortedError(ABORT_PDO_LENGTH)
