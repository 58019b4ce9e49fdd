"""The drive protocols by name: what `protocol:` in a `drives:` entry of bus.yaml can say.

One `DriveProtocol` entry per protocol (`drivers.drives.base`), each defined next to its
back-end; this table is the only list of them (as python-can's `can.interfaces.BACKENDS`).
The config schema, the frame-id table, `make_drives`, the simulated plant and `wirearm demo
--drive` all ask it, so a new protocol is one package and one line here
(docs/architecture.md, "Adding a drive protocol").
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from drivers.drives import cia402, odrive, wirearm
from drivers.drives.base import DriveProtocol, MotorDrive

if TYPE_CHECKING:
    from drivers.config import BusConfig

PROTOCOLS: dict[str, DriveProtocol] = {
    entry.name: entry for entry in (wirearm.PROTOCOL, cia402.PROTOCOL, odrive.PROTOCOL)}


def protocol_names() -> tuple[str, ...]:
    return tuple(PROTOCOLS)


def drive_protocol(name: str) -> DriveProtocol:
    """The entry of protocol `name` (KeyError naming the known ones if there is none)."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        known = ", ".join(repr(n) for n in PROTOCOLS)
        raise KeyError(f"no drive protocol {name!r}; known: {known}") from None


@contextmanager
def registered(entry: DriveProtocol) -> Iterator[DriveProtocol]:
    """`entry` in the table for the duration (a protocol defined outside this package)."""
    if entry.name in PROTOCOLS:
        raise ValueError(f"drive protocol {entry.name!r} is already registered")
    PROTOCOLS[entry.name] = entry
    try:
        yield entry
    finally:
        del PROTOCOLS[entry.name]


def load_reference(reference: str) -> Any:
    """The object a "module:attribute" reference names (an entry's `emulation`)."""
    module, _, attribute = reference.partition(":")
    return getattr(importlib.import_module(module), attribute)


def make_drives(config: BusConfig) -> list[MotorDrive]:
    """The configured drives, each with the back-end its `protocol` names."""
    return [drive_protocol(drive.protocol).make_driver(config, index)
            for index, drive in enumerate(config.drives)]
