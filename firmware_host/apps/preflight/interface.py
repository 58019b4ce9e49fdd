"""The network interface as the OS reports it: `ip -details -statistics link show CHANNEL`.

Parsed from text, tolerant of iproute2 versions: every field is optional (a vcan has no `can`
line, an old `ip` prints `RX: bytes packets errors dropped overrun mcast`, a new one `missed`),
and whatever is absent stays None. Only socketcan channels have such an interface; for other
python-can interfaces (virtual, pcan, kvaser) `wirearm check` says the OS reports nothing.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from firmware_host.apps.preflight.findings import Finding, error, info, ok, warning

_HEADER = re.compile(r"^\d+:\s+(?P<name>[^:@\s]+)[^:]*:\s+<(?P<flags>[^>]*)>(?P<rest>.*)$")
_STATE = re.compile(r"\bstate\s+(\S+)")
_CAN = re.compile(r"\bcan\s+(?:<[^>]*>\s+)?state\s+(?P<state>[A-Z-]+)"
                  r"(?:\s+\(berr-counter tx (?P<tx>\d+) rx (?P<rx>\d+)\))?"
                  r"(?:\s+restart-ms\s+(?P<restart>\d+))?")
_BITRATE = re.compile(r"\bbitrate\s+(\d+)(?:\s+sample-point\s+([\d.]+))?")
_XSTATS_HEAD = ("re-started", "bus-errors", "arbit-lost", "error-warn", "error-pass", "bus-off")


@dataclass(frozen=True)
class LinkState:
    name: str
    up: bool
    operstate: str | None = None
    kind: str | None = None  # "can", "vcan", ...
    can_state: str | None = None  # ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF, STOPPED
    bitrate: int | None = None
    sample_point: float | None = None
    tx_error_counter: int | None = None
    rx_error_counter: int | None = None
    restart_ms: int | None = None
    can_stats: dict[str, int] = field(default_factory=dict)  # re-started, bus-off, ...
    rx_stats: dict[str, int] = field(default_factory=dict)  # bytes, packets, errors, ...
    tx_stats: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def parse_ip_link(text: str) -> LinkState | None:
    """The first interface in `ip -details -statistics link show` output, or None."""
    lines = text.splitlines()
    header = next((m for m in map(_HEADER.match, lines) if m), None)
    if header is None:
        return None
    flags = header["flags"].split(",")
    state = _STATE.search(header["rest"])
    body = "\n".join(lines[1:])
    can = _CAN.search(body)
    bitrate = _BITRATE.search(body)
    kind = "can" if can else ("vcan" if re.search(r"^\s+vcan\b", body, re.M) else None)
    return LinkState(
        name=header["name"], up="UP" in flags, operstate=state[1] if state else None,
        kind=kind, can_state=can["state"] if can else None,
        bitrate=int(bitrate[1]) if bitrate else None,
        sample_point=float(bitrate[2]) if bitrate and bitrate[2] else None,
        tx_error_counter=int(can["tx"]) if can and can["tx"] else None,
        rx_error_counter=int(can["rx"]) if can and can["rx"] else None,
        restart_ms=int(can["restart"]) if can and can["restart"] else None,
        can_stats=_table(lines, _XSTATS_HEAD[0]), rx_stats=_table(lines, "RX:"),
        tx_stats=_table(lines, "TX:"))


def _table(lines: list[str], head: str) -> dict[str, int]:
    """A header line of names starting with `head` and the line of numbers under it."""
    for index, line in enumerate(lines[:-1]):
        words = line.split()
        if not words or words[0] != head:
            continue
        names = words[1:] if head.endswith(":") else words
        numbers = lines[index + 1].split()
        values = {}
        for name, number in zip(names, numbers, strict=False):
            if number.isdigit():
                values[name] = int(number)
        return values
    return {}


def read_link_state(channel: str) -> tuple[LinkState | None, str]:
    """Run `ip`; (the state, "") or (None, why not)."""
    try:
        done = subprocess.run(["ip", "-details", "-statistics", "link", "show", channel],
                              capture_output=True, text=True, timeout=5.0, check=False)
    except (OSError, subprocess.SubprocessError) as err:
        return _sysfs_link_state(channel), f"cannot run `ip` ({err}): only up/down known"
    if done.returncode != 0:
        return None, done.stderr.strip() or f"`ip link show {channel}` failed"
    state = parse_ip_link(done.stdout)
    return (state, "") if state else (None, f"cannot read `ip` output for {channel}")


def _sysfs_link_state(channel: str, root: Path = Path("/sys/class/net")) -> LinkState | None:
    """Up or down from sysfs alone (no iproute2 on the host), or None without the device."""
    try:
        flags = int((root / channel / "flags").read_text(encoding="ascii"), 16)
    except (OSError, ValueError):
        return None
    return LinkState(name=channel, up=bool(flags & 0x1))


def link_findings(link: LinkState, configured_bitrate: int) -> tuple[list[Finding], bool]:
    """(findings, could look): a down interface cannot be listened to at all."""
    name = link.name
    if not link.up:
        return [error("interface-down", "interface", f"{name} is down",
                      f"sudo ip link set {name} up type can bitrate {configured_bitrate} "
                      "restart-ms 100 (persistently: docs/hardware.md, systemd-networkd)")], False
    findings: list[Finding] = []
    if link.kind != "can":
        findings.append(info("interface-virtual", "interface",
                             f"{name} is up ({link.kind or 'no CAN details reported'}): no "
                             "bitrate, error counters or bus-off to report"))
        return findings, True
    text = f"{name} up, {link.can_state or 'state ?'}, bitrate {link.bitrate or '?'}"
    if link.tx_error_counter is not None:
        text += f", error counters tx {link.tx_error_counter} rx {link.rx_error_counter}"
    findings.append(ok("interface-up", "interface", text))
    findings.extend(_can_state(link))
    if link.bitrate is not None and link.bitrate != configured_bitrate:
        findings.append(error("bitrate-mismatch", "interface",
                              f"{name} runs at {link.bitrate} bit/s, bus.yaml says "
                              f"{configured_bitrate}",
                              f"every node must use one bitrate: sudo ip link set {name} down; "
                              f"sudo ip link set {name} up type can bitrate "
                              f"{configured_bitrate}, or fix bus.yaml"))
    if link.restart_ms == 0:
        findings.append(warning("no-restart", "interface",
                                f"{name}: restart-ms 0, so a bus-off stays off until down/up",
                                f"sudo ip link set {name} type can restart-ms 100 (while down)"))
    for key in ("bus-off", "error-pass"):
        if link.can_stats.get(key):
            findings.append(warning("error-history", "interface",
                                    f"{name}: {key} {link.can_stats[key]} times since it came up",
                                    "termination and wiring (docs/hardware.md); the counts "
                                    "reset with down/up"))
    lost = {k: v for k, v in link.rx_stats.items() if k in ("dropped", "overrun", "missed") and v}
    if lost:
        findings.append(warning("rx-dropped", "interface", f"{name}: receive {lost}",
                                "the host did not keep up with the bus: a larger rx queue, "
                                "--rt, or less traffic"))
    return findings, True


def _can_state(link: LinkState) -> list[Finding]:
    state, name = link.can_state, link.name
    advice = ("termination (120 ohm at both ends), wiring, and the bitrate of every node; "
              "no other node to ACK our frames looks the same")
    if state == "BUS-OFF":
        return [error("bus-off", "interface", f"{name} is BUS-OFF: it neither sends nor "
                      "receives", advice + f"; recover: sudo ip link set {name} down && up")]
    if state == "ERROR-PASSIVE":
        return [error("error-passive", "interface", f"{name} is ERROR-PASSIVE (error "
                      "counters >= 128)", advice)]
    if state == "ERROR-WARNING":
        return [warning("error-warning", "interface", f"{name} is ERROR-WARNING (error "
                        "counters >= 96)", advice)]
    if state == "STOPPED":
        return [error("interface-stopped", "interface", f"{name}: controller STOPPED",
                      f"sudo ip link set {name} up type can bitrate ...")]
    return []
