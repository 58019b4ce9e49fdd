"""Remote jog (Foxglove's Teleop panel) and authenticated operator frames: its messages carry
no tag, so while auth is on it is refused, at the command line and in the executive."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from drivers.config import AuthConfig
from firmware_host.apps.foxglove.remote_jog import RemoteJog
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.commands.telemetry_options import open_telemetry
from firmware_host.errors import UserError
from tests.loop_support import ARM, BUS, CONTROL, SIM
from tests.test_safety_auth import auth_bus, key_file


def test_remote_jog_is_refused_while_authenticated_operator_frames_are_on(
        tmp_path: Path) -> None:
    """Foxglove's Teleop messages carry no tag: with auth on they would bypass it."""
    bus = dataclasses.replace(BUS, auth=AuthConfig(enabled=True,
                                                   key_file=str(key_file(tmp_path))))
    args = argparse.Namespace(log_format=None, mcap=None, foxglove="0",
                              allow_remote_jog=True)
    with pytest.raises(UserError, match=r"--allow-remote-jog with auth\.enabled"), \
            open_telemetry(args, None, arm=ARM, control=CONTROL, bus=bus):
        pass
    remote = RemoteJog(allowed=True, jog_rate_limit_rad_s=2.0, stale_after_s=0.08)
    with pytest.raises(ValueError, match="remote jog is refused while auth is on"):
        LockstepLoop(ARM, CONTROL, auth_bus(tmp_path), SIM, remote_jog=remote)
    LockstepLoop(ARM, CONTROL, BUS, SIM, remote_jog=remote).close()  # auth off: as before
