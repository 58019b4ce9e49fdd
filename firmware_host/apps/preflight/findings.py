"""Findings, the verdict and the report of `wirearm check`: values, their JSON and their text.

A finding is one line: a severity, a stable `code`, the `device` it is about (`bus`,
`interface`, `drive1`, `loadcell2`, `pendant`, `0x123` for an unexpected id, ...), what was
seen (`message`) and, for a problem, what to do (`advice`). The verdict follows from the
severities alone: any ERROR is "not ready", and a check that could not look at the bus (no
interface, the bus would not open) says so instead of guessing.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any


class Severity(enum.IntEnum):
    """Ordered: a report's worst finding decides its verdict."""

    OK = 0
    INFO = 1
    WARNING = 2
    ERROR = 3


class Verdict(enum.Enum):
    """What `wirearm run` can expect; the value is the JSON `verdict`."""

    READY = "ready"
    NOT_READY = "not_ready"
    COULD_NOT_LOOK = "could_not_look"

    @property
    def exit_code(self) -> int:
        return _EXIT_CODES[self]


_EXIT_CODES = {Verdict.READY: 0, Verdict.NOT_READY: 1, Verdict.COULD_NOT_LOOK: 2}


@dataclass(frozen=True)
class Finding:
    severity: Severity
    code: str
    device: str
    message: str
    advice: str = ""

    def to_json(self) -> dict[str, str]:
        return {"severity": self.severity.name.lower(), "code": self.code,
                "device": self.device, "message": self.message, "advice": self.advice}

    def line(self) -> str:
        text = f"{self.severity.name:<7} {self.device:<10} {self.message}"
        return f"{text}\n{'':18}-> {self.advice}" if self.advice else text


def ok(code: str, device: str, message: str) -> Finding:
    return Finding(Severity.OK, code, device, message)


def info(code: str, device: str, message: str, advice: str = "") -> Finding:
    return Finding(Severity.INFO, code, device, message, advice)


def warning(code: str, device: str, message: str, advice: str) -> Finding:
    return Finding(Severity.WARNING, code, device, message, advice)


def error(code: str, device: str, message: str, advice: str) -> Finding:
    return Finding(Severity.ERROR, code, device, message, advice)


@dataclass(frozen=True)
class Report:
    """Everything `wirearm check` says; `to_json` is its `--json` contract (docs/hardware.md).

    `could_not_look` is set when the bus could not be observed at all (interface absent or
    down, open failed); the findings then say why.
    """

    findings: tuple[Finding, ...]
    nodes: tuple[Mapping[str, Any], ...] = ()
    bus_load: Mapping[str, Any] | None = None
    interface: Mapping[str, Any] | None = None
    listen_s: float = 0.0
    probed: bool = False
    could_not_look: bool = False

    @property
    def verdict(self) -> Verdict:
        if self.could_not_look:
            return Verdict.COULD_NOT_LOOK
        if any(f.severity is Severity.ERROR for f in self.findings):
            return Verdict.NOT_READY
        return Verdict.READY

    def problems(self, severity: Severity = Severity.WARNING) -> list[Finding]:
        return [f for f in self.findings if f.severity >= severity]

    def codes(self, severity: Severity = Severity.OK) -> set[str]:
        return {f.code for f in self.findings if f.severity >= severity}

    def to_json(self) -> dict[str, Any]:
        counts = {s.name.lower(): sum(f.severity is s for f in self.findings) for s in Severity}
        return {"verdict": self.verdict.value, "exit_code": self.verdict.exit_code,
                "listen_s": self.listen_s, "probed": self.probed, "counts": counts,
                "findings": [f.to_json() for f in self.findings],
                "nodes": [dict(n) for n in self.nodes],
                "bus_load": None if self.bus_load is None else dict(self.bus_load),
                "interface": None if self.interface is None else dict(self.interface)}

    def text(self) -> str:
        lines = [f.line() for f in sorted_findings(self.findings)]
        worst = self.problems()
        summary = {Verdict.READY: "ready: `wirearm run` should start on this bus",
                   Verdict.NOT_READY: "NOT READY: fix the errors above before `wirearm run`",
                   Verdict.COULD_NOT_LOOK: "COULD NOT LOOK at the bus (see above)"}
        lines.append(f"verdict: {summary[self.verdict]} ({len(worst)} problem"
                     f"{'' if len(worst) == 1 else 's'}, exit {self.verdict.exit_code})")
        return "\n".join(lines)


def sorted_findings(findings: Iterable[Finding]) -> list[Finding]:
    """Errors first, then warnings, info and OK lines; in the order found within each."""
    return sorted(findings, key=lambda f: -f.severity)


def worst(findings: Sequence[Finding]) -> Severity:
    return max((f.severity for f in findings), default=Severity.OK)
