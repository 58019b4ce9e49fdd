"""The bus side of `wirearm check`: listen for a window, and the polite probe (SDO reads).

Frames are stamped with `msg.timestamp` when the interface gives one (socketcan: the kernel's
receive time, so a stall of this process does not distort the periods it measures), else with
`clock()` at receipt; the probe's timeouts are real time. Nothing is sent except SDO upload
requests to configured CiA 402 nodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import can

from firmware_host.preflight.sdo import (
    PROBE_OBJECTS,
    NodeProbe,
    SdoAnswer,
    decode_upload_response,
    encode_upload_request,
)
from firmware_host.preflight.traffic import Heard

DUPLICATE_WAIT_S = 0.01  # after an SDO answer, wait this long for a second node's answer


def _stamp(msg: can.Message, clock: Callable[[], float]) -> float:
    return msg.timestamp if msg.timestamp else clock()


def listen(bus: can.BusABC, duration_s: float,
           clock: Callable[[], float] = time.time) -> list[Heard]:
    """Every frame received for `duration_s` (of `clock`), with its receive time."""
    heard: list[Heard] = []
    end = clock() + duration_s
    while (left := end - clock()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is not None:
            heard.append((_stamp(msg, clock), msg))
    return heard


def probe_cia402(bus: can.BusABC, node_ids: Iterable[int], timeout_s: float,
                 clock: Callable[[], float] = time.time,
                 ) -> tuple[dict[int, NodeProbe], list[Heard]]:
    """Read `PROBE_OBJECTS` from each node, one request at a time; every other frame that
    arrives meanwhile is returned with the answers (it is part of what was heard)."""
    probes: dict[int, NodeProbe] = {}
    heard: list[Heard] = []
    for node_id in node_ids:
        probe = probes[node_id] = NodeProbe(node_id)
        for index, subindex in PROBE_OBJECTS:
            probe.asked.append((index, subindex))
            try:
                bus.send(encode_upload_request(node_id, index, subindex), timeout=timeout_s)
            except can.CanError as err:
                probe.send_error = str(err)
                break
            answers = _answers(bus, node_id, index, subindex, timeout_s, clock, heard)
            probe.answers[(index, subindex)] = answers
            if not answers and index == 0x1000:
                break  # nobody there: do not wait out every other object too
    return probes, heard


def _answers(bus: can.BusABC, node_id: int, index: int, subindex: int, timeout_s: float,
             clock: Callable[[], float], heard: list[Heard]) -> list[SdoAnswer]:
    answers: list[SdoAnswer] = []
    # Waiting is real time whatever `clock` stamps with (a simulated clock may stand still).
    deadline = time.monotonic() + timeout_s
    response_id = 0x580 + node_id
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is None:
            if answers:
                break
            continue
        answer = decode_upload_response(msg) if msg.arbitration_id == response_id else None
        if answer is None or (answer.index, answer.subindex) != (index, subindex):
            heard.append((_stamp(msg, clock), msg))
            continue
        answers.append(answer)
        deadline = min(deadline, time.monotonic() + DUPLICATE_WAIT_S)
    return answers
