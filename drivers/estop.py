"""The maintained e-stop (ISO 13850): pressed, or its stream lost, means stopped.

A pendant sends its e-stop state continuously (an EStop frame with `stop` = 1 or 0 on every
jog tick, its own rolling counter per `source_node`). The supervisor keeps, per node:

- any valid (CRC-checked) frame with `stop` = 1 presses, whatever its counter: a replayed or
  repeated stop is harmless, and a lost one is followed by the next 20 ms later;
- a release counts only from `RELEASE_FRAMES` consecutive released frames of that node whose
  counters each advance by 1..max_step from the frame before, spanning at least
  `RELEASE_SPAN_S`: a replayed recorded release (one frame, a burst of several, or a forger's
  frames interleaved with the real pressed stream) never gets there while the pendant is
  pressed, because its pressed frames come every 20 ms and each one starts the count again;
- a repeated counter with other data (two senders with one node id) presses;
- a node named in `maintained_nodes` that has been heard and then falls silent for
  `stale_after_s` presses (its stream is lost), until it is heard releasing again.

Releasing only ends the press: the executive still needs an explicit RESET to restart.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import can

from drivers.wirearm_codec import COUNTER_MODULO, EStop

log = logging.getLogger("drivers")

RELEASE_FRAMES = 3  # consecutive advancing released frames that make a release
# ... over at least this long (two 50 Hz ticks, less rounding): a burst in one drain is not one
RELEASE_SPAN_S = 0.039


@dataclass
class _Node:
    counter: int
    data: bytes | bytearray
    heard_s: float
    released_run: int = 0  # consecutive advancing released frames
    released_since_s: float = 0.0  # the first of them


class EStopSupervisor:
    """Which nodes hold the e-stop pressed (module docstring)."""

    def __init__(self, *, max_counter_step: int, stale_after_s: float,
                 maintained_nodes: Iterable[int] = ()) -> None:
        self.max_counter_step = max_counter_step
        self.stale_after_s = stale_after_s
        self.maintained_nodes = frozenset(maintained_nodes)
        self._nodes: dict[int, _Node] = {}
        self.pressed_by: set[int] = set()
        self.presses = 0  # press events (a stop frame or a lost stream): the executive diffs it
        self.last_pressed_by: int | None = None
        self.conflicts = 0
        self.streams_lost = 0

    def handle(self, estop: EStop, msg: can.Message, now: float) -> None:
        """One valid (decoded, CRC-checked) EStop frame."""
        node_id = estop.source_node
        node = self._nodes.get(node_id)
        if node is None or now - node.heard_s > self.stale_after_s:
            # First frame (or first after silence): the start of a run, no counter before it.
            node = self._nodes[node_id] = _Node(estop.counter, msg.data, now,
                                                released_run=0 if estop.stop else 1,
                                                released_since_s=now)
            if estop.stop:
                self._press(node_id)
            return
        step = (estop.counter - node.counter) % COUNTER_MODULO
        conflict = step == 0 and msg.data != node.data
        if conflict:
            self.conflicts += 1
            log.error("e-stop of node %d: two senders (counter %d repeated with other data)",
                      node_id, estop.counter)
        if estop.stop or conflict:
            node.released_run = 0
            self._press(node_id)
        elif 1 <= step <= self.max_counter_step:
            if node.released_run == 0:
                node.released_since_s = now
            node.released_run += 1
            if (node.released_run >= RELEASE_FRAMES
                    and now - node.released_since_s >= RELEASE_SPAN_S
                    and node_id in self.pressed_by):
                self.pressed_by.discard(node_id)
                log.warning("e-stop of node %d released (a RESET restarts)", node_id)
        else:
            node.released_run = 0  # a repeat, a jump or a replay: the count starts again
        # The reference follows the sender (a jump costs a restarted count, not the stream);
        # a replayed sequence gains nothing from it: the pressed frames keep resetting.
        node.counter, node.data, node.heard_s = estop.counter, msg.data, now

    def supervise(self, now: float) -> None:
        """Once per cycle: a maintained node heard before and silent now presses."""
        for node_id in self.maintained_nodes:
            node = self._nodes.get(node_id)
            if node is None or now - node.heard_s <= self.stale_after_s:
                continue
            if node_id not in self.pressed_by:
                self.streams_lost += 1
                log.error("e-stop stream of node %d lost (%.3f s silent): stopping", node_id,
                          now - node.heard_s)
                self._press(node_id)
            node.released_run = 0

    def acknowledge_keyless(self, keyed_nodes: Iterable[int]) -> list[int]:
        """Under authentication, a signed RESET ends the presses of nodes that hold no key.

        The release rule (only the node that pressed releases, and under auth only with its
        own key) cannot be met by a node without a key: its press, a device left out of the
        key config or a garbage frame whose CRC passed naming a random node, would hold the
        arm until the controller restarts. The operator's signed RESET is then the deliberate
        act that ends it; a device still held keeps sending its pressed frames and presses
        again within one frame period. Without authentication it is never called: there
        every node can release its own press with its frames alone, so the rule holds as
        stated. Returns the nodes acknowledged.
        """
        keyless = sorted(self.pressed_by.difference(keyed_nodes))
        for node_id in keyless:
            self.pressed_by.discard(node_id)
            log.warning("e-stop of node %d (no operator key) ended by a signed RESET", node_id)
        return keyless

    def _press(self, node_id: int) -> None:
        self.pressed_by.add(node_id)
        self.presses += 1
        self.last_pressed_by = node_id
