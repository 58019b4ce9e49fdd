"""What every drive protocol's check shares: the reset advice, the pulley position against
bus.yaml's limits, and a heartbeat's period against the drive's timeout."""

from __future__ import annotations

from drivers.config import DriveConfig
from firmware_host.apps.preflight.findings import Finding, error, warning
from firmware_host.apps.preflight.rig import STANDSTILL_RAD_S, RigConfigs
from firmware_host.apps.preflight.traffic import Traffic, fmt_period

RESET_ADVICE = ("find and remove the cause, then RESET (pendant `r`, or `wirearm jog "
                "--sequence reset`): `wirearm run` clears drive faults on RESET")


def position_findings(device: str, position_rad: float, velocity_rad_s: float | None,
                      rig: RigConfigs) -> list[Finding]:
    """A pulley beyond bus.yaml's plausibility limit makes every frame implausible (stale in
    the run); one within the pulley travel of the limit will get there while tracking."""
    limit = rig.bus.limits.pulley_position_limit_rad
    travel = rig.control.pulley_travel_rad
    findings: list[Finding] = []
    if abs(position_rad) > limit:
        findings.append(error(
            "position-limit", device,
            f"position {position_rad:.3f} rad beyond limits.pulley_position_limit_rad "
            f"({limit:g} rad): every frame would be rejected as implausible (DRIVE_STALE)",
            "re-zero the drive's encoder (or home it), or check gear_ratio/counts_per_rev"))
    elif abs(position_rad) + travel > limit:
        findings.append(warning(
            "position-limit", device,
            f"position {position_rad:.3f} rad: within the pulley travel ({travel:g} rad) of "
            f"limits.pulley_position_limit_rad ({limit:g} rad)",
            "re-zero the drive's encoder before running"))
    if velocity_rad_s is not None and abs(velocity_rad_s) > STANDSTILL_RAD_S:
        findings.append(warning(
            "drive-moving", device,
            f"the pulley turns at {velocity_rad_s:.3f} rad/s before any command",
            "someone else commands the drive, or the arm is moving it: stop and look"))
    return findings


def heartbeat_timing(traffic: Traffic, heartbeat_id: int, device: str, drive: DriveConfig,
                      protocol: str) -> list[Finding]:
    """The heartbeat against the drive's `heartbeat_timeout_s` and configured period."""
    heard = traffic.heard(heartbeat_id)
    period_s = None if heard is None else heard.median_period_s()
    if period_s is None:
        return []
    timeout_s = drive.settings.heartbeat_timeout_s
    configured_s = drive.settings.heartbeat_period_s
    setting = ("axis.config.can.heartbeat_msg_rate_ms" if protocol == "odrive"
               else "0x1017 (start-up writes it from heartbeat_period_s)")
    findings: list[Finding] = []
    if period_s >= 0.5 * timeout_s:
        severity = error if period_s >= 0.9 * timeout_s else warning
        findings.append(severity(
            "heartbeat-period", device,
            f"Heartbeat every {fmt_period(period_s)} against heartbeat_timeout_s "
            f"{fmt_period(timeout_s)}: "
            + ("jitter alone faults the drive (DRIVE_FAULT, heartbeat lost)"
               if period_s >= 0.9 * timeout_s else "one lost heartbeat faults the drive"),
            f"set {setting} to {configured_s * 1e3:g} ms (heartbeat_period_s), or raise "
            "heartbeat_timeout_s to at least 3 periods"))
    elif abs(period_s - configured_s) > 0.25 * configured_s and protocol == "odrive":
        findings.append(warning(
            "heartbeat-period", device,
            f"Heartbeat every {fmt_period(period_s)}, bus.yaml says heartbeat_period_s "
            f"{fmt_period(configured_s)}"
            + (" (twice as often: two axes on one node id?)"
               if abs(2 * period_s - configured_s) < 0.25 * configured_s else ""),
            f"set {setting} = {configured_s * 1e3:g}, or bus.yaml to what the drive does; "
            "each axis needs its own axis.config.can.node_id"))
    return findings
