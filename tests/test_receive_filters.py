"""The controller's kernel filter (socketcan) passes every frame its devices consume.

`wirearm run` opens its bus with `FrameIds.controller_receive_ids()`; on socketcan the kernel
drops any other id. A frame a driver listens for but the filter lacks is silently never seen:
an ODrive's Iq (the torque cross-check never runs) or the operator frames' Auth tags (every
jog and RESET refused with authentication on)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drivers.config import AuthConfig, BusConfig, FrameIds
from drivers.dispatch import Receiver
from drivers.drives.registry import make_drives, protocol_names
from drivers.jog import OperatorInput
from drivers.loadcell import LoadCell
from firmware_host.commands.demo import with_drive_protocol
from tests.loop_support import BUS


def consumed_ids(config: BusConfig) -> set[int]:
    devices: list[Receiver] = [*make_drives(config),
                               *(LoadCell.from_config(config, i) for i in range(2)),
                               OperatorInput.from_config(config)]
    return {frame_id for device in devices for frame_id in device.receive_ids()}


def signed(config: BusConfig, tmp_path: Path) -> BusConfig:
    """Auth on: the pendant's key, and each wirearm drive's (its commands are signed)."""
    keys = []
    for name in ("pendant", "drive1", "drive2"):
        key = tmp_path / f"{name}.key"
        key.write_text(bytes(range(32)).hex() + "\n", encoding="ascii")
        key.chmod(0o600)
        keys.append(str(key))
    return dataclasses.replace(config, auth=AuthConfig(enabled=True, key_file=keys[0],
                                                       drive_key_files=(keys[1], keys[2])))


@pytest.mark.parametrize("protocol", protocol_names())
@pytest.mark.parametrize("auth", [False, True])
def test_the_controller_filter_passes_every_frame_its_devices_consume(
        protocol: str, auth: bool, tmp_path: Path) -> None:
    config = BUS if protocol == "wirearm" else with_drive_protocol(BUS, protocol)
    if auth:
        config = signed(config, tmp_path)
    missing = consumed_ids(config) - set(FrameIds(config).controller_receive_ids())
    assert not missing, f"{protocol}: consumed but filtered out: {sorted(map(hex, missing))}"


def test_the_auth_tag_is_only_let_through_when_authentication_is_on(tmp_path: Path) -> None:
    auth_id = AuthConfig().auth_id
    assert auth_id not in FrameIds(BUS).controller_receive_ids()
    assert auth_id in FrameIds(signed(BUS, tmp_path)).controller_receive_ids()
