"""The rig `wirearm check` judges against: the three configs `wirearm run` would load.

`DeviceResult` is what each device module returns: its findings, its `nodes` entries (one per
id it owns and heard) and the ids it accounts for, so the rest can be called unexpected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from drivers.config import BusConfig, FrameIds
from firmware_host.apps.preflight.findings import Finding
from firmware_host.apps.preflight.traffic import Traffic, node_entry

# Below this |velocity| a pulley counts as standing still (encoder noise, quantisation).
STANDSTILL_RAD_S = 0.05


@dataclass(frozen=True)
class RigConfigs:
    bus: BusConfig
    control: ControlConfig
    arm: ArmConfig

    @property
    def ids(self) -> FrameIds:
        return FrameIds(self.bus)


@dataclass
class DeviceResult:
    findings: list[Finding] = field(default_factory=list)
    nodes: list[dict[str, Any]] = field(default_factory=list)
    claimed: set[int] = field(default_factory=set)

    def extend(self, other: DeviceResult) -> None:
        self.findings.extend(other.findings)
        self.nodes.extend(other.nodes)
        self.claimed |= other.claimed

    def node(self, traffic: Traffic, frame_id: int, name: str, device: str,
             protocol: str, **values: Any) -> None:
        """Claim `frame_id` and, if it was heard, list it under `nodes`."""
        self.claimed.add(frame_id)
        if traffic.heard(frame_id) is not None:
            self.nodes.append({**node_entry(traffic, frame_id, name, device, protocol),
                               **values})


def drive_name(index: int) -> str:
    return f"drive{index + 1}"


def cell_name(index: int) -> str:
    return f"loadcell{index + 1}"
