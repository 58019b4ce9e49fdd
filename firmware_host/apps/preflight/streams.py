"""Checks every periodic stream shares: presence, period against its window, counters, decoding.

Each function returns findings for one id of one device; the device modules decide which
windows apply (bus.yaml's freshness windows, a drive's heartbeat timeout, the jog window).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

from firmware_host.apps.preflight.findings import Finding, error, warning
from firmware_host.apps.preflight.traffic import Traffic, counter_steps, fmt_period

MIN_INTERVALS = 3  # fewer intervals than this say nothing about a period
INTERLEAVED_FRACTION = 0.3  # this share of bad counter steps: two senders, not a lossy link
LOSS_WARNING_FRACTION = 0.01
# A stream silent this long before the window ends has stopped (shorter silences are within
# what a loaded host's scheduling stalls can do to the end of the window itself).
STOPPED_MIN_S = 0.3


def period_findings(traffic: Traffic, frame_id: int, device: str, what: str,
                    window_s: float, window_name: str, consequence: str) -> list[Finding]:
    """The stream's median period and its worst gap against the window the controller uses
    (a stream slower than its window is stale every time; one gap longer than it faults)."""
    heard = traffic.heard(frame_id)
    if heard is None or heard.count < MIN_INTERVALS + 1:
        return []
    period_s, gap_s = heard.median_period_s(), heard.max_gap_s()
    assert period_s is not None and gap_s is not None
    findings: list[Finding] = []
    if period_s >= window_s:
        findings.append(error(
            "frame-period", device,
            f"{what} every {fmt_period(period_s)}: not faster than {window_name} "
            f"({fmt_period(window_s)}), so `wirearm run` sees it stale: {consequence}",
            f"make the device send faster than every {fmt_period(window_s)} (the loop period "
            f"is best), or raise {window_name} in the config"))
    elif gap_s > window_s:
        findings.append(warning(
            "frame-gap", device,
            f"{what} every {fmt_period(period_s)}, but one gap of {fmt_period(gap_s)} exceeds "
            f"{window_name} ({fmt_period(window_s)}): one such gap in a run is {consequence}",
            "look for a loaded bus (bus load line), error frames or a device that pauses; "
            "listen longer (--listen) to see how often"))
    silent_s = traffic.gap_to_end_s(frame_id)
    if silent_s > max(window_s, 2 * period_s, STOPPED_MIN_S) and silent_s > gap_s:
        findings.append(error(
            "stopped", device,
            f"{what} stopped {silent_s:.3f} s before the end of the window",
            "the device went silent while listening: power, wiring, a reset or a crash"))
    return findings


def counter_findings(counters: Sequence[int], frame_id: int, device: str, what: str,
                     max_step: int) -> list[Finding]:
    """Two senders on one id interleave their counters; a hung one repeats; a lossy link
    skips. Judged from the 4-bit rolling counter of our protected frames."""
    steps = counter_steps(counters)
    if len(steps) < MIN_INTERVALS:
        return []
    repeats = sum(step == 0 for step in steps)
    bad = sum(not 1 <= step <= max_step for step in steps)
    lost = sum(step - 1 for step in steps if 1 < step <= max_step)
    where = f"{what} 0x{frame_id:03X}"
    if repeats == len(steps):
        return [error("counter-frozen", device,
                      f"{where}: the counter never advances ({len(counters)} frames, all "
                      f"{counters[0]}): a hung sender, stale for the controller",
                      "restart the device; a gateway replaying one buffer looks the same")]
    if bad >= INTERLEAVED_FRACTION * len(steps):
        common = ", ".join(f"{step}" for step, _ in Counter(steps).most_common(4))
        return [error("duplicate-sender", device,
                      f"{where}: {bad} of {len(steps)} counter steps are repeats or jumps "
                      f"(common steps {common}): two senders on one id interleave like this",
                      "two devices with the same node id? power them one at a time and "
                      "check which answers on this id")]
    findings: list[Finding] = []
    if bad or lost > LOSS_WARNING_FRACTION * len(counters):
        findings.append(warning(
            "frames-lost", device,
            f"{where}: {lost + bad} of about {len(counters) + lost} frames lost or out of "
            f"sequence ({bad} rejected steps)",
            "a lossy link: error frames, an overloaded bus or receive queue, loose wiring"))
    return findings


def decode_findings(failures: Counter[str], total: int, frame_id: int, device: str,
                    what: str) -> list[Finding]:
    """Frames on the device's id that its decoder refuses, by reason."""
    if not failures:
        return []
    bad = sum(failures.values())
    reasons = ", ".join(f"{reason} {count}" for reason, count in failures.most_common())
    advice = _DECODE_ADVICE.get(failures.most_common(1)[0][0],
                                "another device or protocol on this id?")
    severity = error if bad > 0.05 * total or bad == total else warning
    return [severity("undecodable" if "bad_crc" not in failures else "bad-crc", device,
                     f"{what} 0x{frame_id:03X}: {bad} of {total} frames refused ({reasons})",
                     advice)]


_DECODE_ADVICE = {
    "bad_crc": "a corrupted link, or a sender on the wrong id (the CRC covers the id): check "
               "the device's node id and firmware, then termination and wiring",
    "wrong_dlc": "another device or protocol uses this id: check node ids (bus.yaml) and "
                 "each device's configured frame ids",
    "out_of_range": "values the controller refuses (an unknown state or flag, a value beyond "
                    "bus.yaml limits): firmware of another version, or scaling",
}
