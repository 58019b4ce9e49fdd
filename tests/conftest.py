"""Shared fixtures: the paper's arm, and guards that fail tests leaving buses open (python-can
virtual channels, the lock-step harness's in-process `sim.local_bus` ends)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from controller.config import ArmConfig, load_arm_config

if TYPE_CHECKING:
    from tests.loop_support import StartedLoops

REPO = Path(__file__).resolve().parent.parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """`make test` runs pytest-xdist with `--dist loadgroup`: each test file is one group, run
    on one worker, so what its tests share (module fixtures, the session's lock-step forks) is
    made once; except files that set ``SPREAD_OVER_WORKERS = True``, whose tests share nothing:
    each of those goes to whichever worker is free, so no one long file finishes alone on one
    worker while the others idle."""
    for item in items:
        module = getattr(item, "module", None)
        if module is not None and not getattr(module, "SPREAD_OVER_WORKERS", False):
            item.add_marker(pytest.mark.xdist_group(module.__name__))


@pytest.fixture
def arm() -> ArmConfig:
    return load_arm_config(REPO / "configs" / "arm.yaml")


@pytest.fixture(scope="session")
def started_loops() -> Iterator[StartedLoops]:
    """Lock-step start-ups shared by the whole session (`tests.loop_support.StartedLoops`)."""
    from tests.loop_support import StartedLoops

    loops = StartedLoops()
    yield loops
    loops.close()


@pytest.fixture(autouse=True)
def _no_virtual_bus_left_open() -> Iterator[None]:
    """python-can's virtual channels are process-global: a test that leaves one open leaks
    frames into the next test, so it fails here instead."""
    from can.interfaces import virtual

    before = {name: len(buses) for name, buses in virtual.channels.items()}
    yield
    leaked = {
        name: len(buses) - before.get(name, 0)
        for name, buses in virtual.channels.items()
        if len(buses) > before.get(name, 0)
    }
    if leaked:
        pytest.fail(f"test left virtual CAN buses open (receive queues per channel): {leaked}")


@pytest.fixture(autouse=True)
def _no_local_bus_left_open() -> Iterator[None]:
    """The same for the lock-step harness's in-process bus ends (`sim.local_bus`)."""
    from sim.local_bus import open_endpoints

    before = open_endpoints()
    yield
    leaked = open_endpoints() - before
    if leaked > 0:
        pytest.fail(f"test left {leaked} in-process LocalBus end(s) open")
