"""`wirearm check`: a pre-flight of the bus and its devices before `wirearm run`.

Pure finding-builders (`report.build_report` and the modules it calls) take the frames heard,
with their timestamps, the SDO answers of the probe and the interface's state, and judge them
against the configuration `wirearm run` would load. The command (`commands/check.py`) does the
listening, the probe and `ip`. Keys of the JSON report: docs/hardware.md.
"""

from firmware_host.apps.preflight.findings import Finding, Report, Severity, Verdict
from firmware_host.apps.preflight.report import build_report
from firmware_host.apps.preflight.rig import RigConfigs

__all__ = ["Finding", "Report", "RigConfigs", "Severity", "Verdict", "build_report"]
