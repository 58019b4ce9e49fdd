"""Fixtures of the vcan tier: real SocketCAN interfaces, buses that are always shut down, child
processes that are always stopped.

Every test under ``tests/vcan/`` is marked ``vcan`` and skipped, with the reason, when the machine
has no usable ``vcan0``. Inside ``tools/run-in-vcan-vm`` (which sets ``WIREARM_IN_VCAN_VM=1``) or
with ``WIREARM_REQUIRE_VCAN=1`` (``make test-vcan`` on a native vcan0), a missing ``vcan0`` fails
the tests instead: there the tier must run, not be skipped quietly.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from can.interfaces.socketcan import SocketcanBus

from tests.vcan.processes import ProcessGroup

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent

HOW_TO_GET_VCAN = (
    "create it with `sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && "
    "sudo ip link set up vcan0`, or run `make test-vcan` (a QEMU guest: tools/run-in-vcan-vm)"
)

BusFactory = Callable[..., SocketcanBus]


def vcan_unavailable_reason(channel: str) -> str | None:
    """Why ``channel`` cannot be used for SocketCAN tests, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    sysfs = Path("/sys/class/net") / channel
    if not sysfs.exists():
        return f"no {channel} interface ({sysfs} is absent)"
    try:
        flags = int((sysfs / "flags").read_text(), 16)
    except (OSError, ValueError) as err:
        return f"cannot read {sysfs}/flags: {err}"
    if not flags & 0x1:  # IFF_UP
        return f"{channel} is down (`sudo ip link set up {channel}`)"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except OSError as err:
        return f"cannot open a CAN_RAW socket on {channel}: {err}"
    return None


def _require(channel: str, *, required_by: tuple[str, ...]) -> str:
    """Skip without ``channel``, or fail when one of the ``required_by`` variables is set."""
    reason = vcan_unavailable_reason(channel)
    if reason is not None:
        if any(os.environ.get(name) for name in required_by):
            pytest.fail(f"vcan tier required here, but {reason}")
        pytest.skip(f"needs SocketCAN {channel}: {reason}; {HOW_TO_GET_VCAN}")
    return channel


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test of this folder ``vcan``, so ``-m vcan`` selects the whole tier."""
    for item in items:
        if HERE in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.vcan)


def require_vcan0() -> str:
    """"vcan0" when it is usable; skips (or fails, see the module doc) without it. For
    fixtures of a wider scope than `vcan0`'s."""
    return _require("vcan0", required_by=("WIREARM_IN_VCAN_VM", "WIREARM_REQUIRE_VCAN"))


@pytest.fixture(autouse=True)
def vcan0() -> str:
    """The name of a usable vcan interface; skips (or fails, see the module doc) without one."""
    return require_vcan0()


@pytest.fixture
def vcan1() -> str:
    """A second vcan interface, for tests about traffic between interfaces (native set-ups
    often have only vcan0: there it skips; tools/run-in-vcan-vm always has it)."""
    return _require("vcan1", required_by=("WIREARM_IN_VCAN_VM",))


@pytest.fixture
def open_bus(vcan0: str) -> Iterator[BusFactory]:
    """``open_bus(channel=vcan0, **kwargs)`` opens a python-can socketcan bus; all are shut down
    after the test. Plain python-can on purpose: this tier tests the kernel, not ``drivers/``."""
    buses: list[SocketcanBus] = []

    def _open(channel: str = vcan0, **kwargs: Any) -> SocketcanBus:
        bus = SocketcanBus(channel=channel, **kwargs)
        buses.append(bus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Child processes (controller, plant, injectors) that are stopped after the test, however
    it ends; ``processes.kill(proc)`` kills one mid-run."""
    group = ProcessGroup(cwd=REPO)
    try:
        yield group
    finally:
        group.stop_all()


def _net_admin_reason() -> str | None:
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"no `{tool}` command (iproute2)"
    probe = subprocess.run(
        ["ip", "link", "add", "dev", "wa-probe", "type", "vcan"],
        check=False,
        capture_output=True,
        text=True,
    )
    if probe.returncode != 0:
        return f"cannot add a vcan interface (needs root/CAP_NET_ADMIN): {probe.stderr.strip()}"
    subprocess.run(["ip", "link", "del", "dev", "wa-probe"], check=True)
    return None


@pytest.fixture
def scratch_vcan(vcan0: str) -> Iterator[str]:
    """A fresh vcan interface of this test's own (it may change its qdisc), deleted afterwards.
    Needs CAP_NET_ADMIN: root, as in tools/run-in-vcan-vm; skipped otherwise."""
    reason = _net_admin_reason()
    if reason is not None:
        pytest.skip(reason)
    name = f"wa{uuid.uuid4().hex[:8]}"
    subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], check=True)
    try:
        subprocess.run(["ip", "link", "set", "up", name], check=True)
        yield name
    finally:
        subprocess.run(["ip", "link", "del", "dev", name], check=False)
