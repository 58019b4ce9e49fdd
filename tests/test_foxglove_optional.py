"""foxglove-sdk and mcap are optional: without them the core runs and writes its CSV, and asking
for MCAP or the live view is one clear error naming the extra to install."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from firmware_host.commands.telemetry_options import parse_address
from firmware_host.errors import UserError

pytestmark = pytest.mark.slow  # demo runs in a subprocess without the extra

# Run in a child whose imports of foxglove and mcap fail, as on a machine without the extra.
_WITHOUT_EXTRA = """
import sys
sys.modules["foxglove"] = None
sys.modules["mcap"] = None
from firmware_host.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _wirearm_without_extra(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _WITHOUT_EXTRA, *argv], capture_output=True,
                          text=True, timeout=300, check=False)


def test_without_the_extra_the_demo_runs_and_mcap_is_one_clear_error(tmp_path: Path) -> None:
    common = ("demo", "--lockstep", "--duration", "0.2", "--no-plot", "--json")
    plain = _wirearm_without_extra(*common, "--out", str(tmp_path / "csv"))
    assert plain.returncode == 0, plain.stderr
    assert (tmp_path / "csv" / "telemetry.csv").is_file()
    asked = _wirearm_without_extra(*common, "--out", str(tmp_path / "mcap"),
                                   "--log-format", "mcap")
    assert asked.returncode == 2
    assert "wirearm[foxglove]" in asked.stderr and "Traceback" not in asked.stderr
    live = _wirearm_without_extra(*common, "--out", str(tmp_path / "live"),
                                  "--foxglove", "0")
    assert live.returncode == 2 and "wirearm[foxglove]" in live.stderr


@pytest.mark.parametrize(("text", "address"), [
    ("8765", ("127.0.0.1", 8765)), (":0", ("127.0.0.1", 0)),
    ("0.0.0.0:9000", ("0.0.0.0", 9000)), ("[::1]:8765", ("::1", 8765)),
])
def test_foxglove_addresses_default_to_loopback(text: str, address: tuple[str, int]) -> None:
    assert parse_address(text) == address


@pytest.mark.parametrize("text", ["host:", "70000", "localhost:http"])
def test_a_bad_foxglove_address_is_a_user_error(text: str) -> None:
    with pytest.raises(UserError, match="--foxglove"):
        parse_address(text)
