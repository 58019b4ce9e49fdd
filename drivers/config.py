"""Bus configuration (`configs/bus.yaml`): interface, frame IDs, node IDs, freshness and limits.

Loaded by the one config loader (`controller.config.schema.load_yaml`). `FrameIds`
(`drivers.frame_ids`, re-exported here) turns the bases and node IDs into the concrete 11-bit
IDs every other module uses.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.config.schema import ConfigError, load_section, load_yaml, spec
from drivers.drives.registry import PROTOCOLS, drive_protocol, protocol_names
from drivers.frame_ids import FrameIds

DRIVE_PROTOCOLS = protocol_names()  # the registered protocols when this module was loaded
MAX_STD_ID = 0x7FF
log = logging.getLogger("drivers.config")


@dataclass(frozen=True)
class InterfaceConfig:
    interface: str = spec(default="virtual", doc="python-can interface: virtual, socketcan, ...")
    channel: str = spec(default="wirearm",
                        doc="can0/vcan0 on socketcan, any name on virtual")
    bitrate: int = spec(default=1_000_000, unit="bit/s", min=10_000, max=1_000_000,
                        doc="nominal bitrate (ignored by virtual and socketcan: set by ip link)")
    send_timeout_s: float = spec(default=0.0, unit="s", min=0.0, max=0.01,
                                 doc="how long send may wait for TX queue space; 0 = never block")
    receive_own_messages: bool = spec(default=False, doc="see our own frames (monitoring only)")


@dataclass(frozen=True)
class IdConfig:
    estop_id: int = spec(default=0x010, min=0, max=MAX_STD_ID, doc="e-stop, highest priority")
    drive_command_base: int = spec(default=0x020, min=0, max=MAX_STD_ID,
                                   doc="drive command id = base + drive node id")
    jog_id: int = spec(default=0x030, min=0, max=MAX_STD_ID, doc="jog (tip-angle rate)")
    target_id: int = spec(default=0x031, min=0, max=MAX_STD_ID, doc="absolute tip-angle target")
    command_id: int = spec(default=0x032, min=0, max=MAX_STD_ID,
                           doc="controller command (reset, run, stop)")
    tension_base: int = spec(default=0x040, min=0, max=MAX_STD_ID,
                             doc="tension id = base + load-cell node id")
    drive_status_base: int = spec(default=0x050, min=0, max=MAX_STD_ID,
                                  doc="drive status id = base + drive node id")
    heartbeat_id: int = spec(default=0x070, min=0, max=MAX_STD_ID, doc="controller heartbeat")
    truth_base: int = spec(default=0x780, min=0, max=MAX_STD_ID - 15,
                           doc="debug/truth range base..base+15 (simulated plant only)")


@dataclass(frozen=True)
class DriveConfig:
    """One `drives:` entry: node id, protocol, and that protocol's own keys (`settings`, an
    instance of its registry entry's `settings` dataclass, defaults if not given).

    In YAML the protocol's keys stand beside `node_id` and `protocol` (as they always have), or
    in a section named after the protocol: `{node_id: 1, protocol: cia402, cia402: {...}}`.
    A key no protocol has is an error naming it; so is, in the section, a key of another
    protocol. Beside `node_id` (the old form) another protocol's key is ignored with a
    warning, as old files had them (every entry used to take every protocol's keys).
    """

    node_id: int = spec(min=1, max=15, doc="drive node id (low nibble of its frame ids)")
    protocol: str = spec(default="wirearm",
                         doc="drive back-end, a name in drivers.drives.registry (wirearm, "
                             "cia402, odrive)")
    settings: Any = spec(default=None,  # noqa: RUF009 - a frozen dataclass or None
                         doc="the protocol's own keys (its defaults if None)")

    def __post_init__(self) -> None:
        entry = drive_protocol(self.protocol)
        if self.settings is None:
            object.__setattr__(self, "settings", entry.settings())
        elif not isinstance(self.settings, entry.settings):
            raise TypeError(f"a {self.protocol} drive takes {entry.settings.__name__} settings, "
                            f"got {type(self.settings).__name__}")

    @classmethod
    def of(cls, node_id: int, protocol: str = "wirearm", **settings: Any) -> DriveConfig:
        """A drive with these keys of its protocol (as a bus.yaml entry would give them)."""
        return cls(node_id, protocol, drive_protocol(protocol).settings(**settings))

    @classmethod
    def from_config_mapping(cls, data: Mapping[str, Any], *, source: str,
                            prefix: str) -> DriveConfig:
        """The schema loader's hook: node_id and protocol, then the protocol's own section."""
        name = data.get("protocol", "wirearm")
        if name not in PROTOCOLS:
            raise ConfigError(source, f"{prefix}protocol", name,
                              "one of " + ", ".join(repr(n) for n in protocol_names()))
        head = load_section(cls, {k: data[k] for k in _HEAD_KEYS if k in data},
                            source=source, prefix=prefix)
        entry = drive_protocol(name)
        section = {k: v for k, v in data.items() if k not in _HEAD_KEYS}
        section_prefix = prefix
        if name in section:  # the section form
            nested = section.pop(name)
            if section:
                key, value = next(iter(section.items()))
                raise ConfigError(source, f"{prefix}{key}", value,
                                  f"beside a `{name}:` section, only node_id and protocol")
            if not isinstance(nested, Mapping):
                raise ConfigError(source, f"{prefix}{name}", nested, "must be a mapping")
            section, section_prefix = dict(nested), f"{prefix}{name}."
        known = [f.name for f in dataclasses.fields(entry.settings)]
        if section_prefix == prefix:
            section = _without_other_protocols_keys(section, name, known, source, prefix)
        for key, value in section.items():
            if key not in known:
                raise ConfigError(source, f"{section_prefix}{key}", value,
                                  _unknown_drive_key(key, name, known))
        settings = load_section(entry.settings, section, source=source, prefix=section_prefix)
        return dataclasses.replace(head, settings=settings)

    def on_protocol(self, protocol: str, node_id: int) -> DriveConfig:
        """This drive speaking `protocol` at `node_id`: the keys both protocols have keep
        their values, the others take the new protocol's defaults."""
        new = drive_protocol(protocol).settings
        kept = {f.name: getattr(self.settings, f.name) for f in dataclasses.fields(new)
                if hasattr(self.settings, f.name)}
        return DriveConfig(node_id, protocol, new(**kept))

    def protocol_frame_ids(self) -> dict[str, int]:
        """The frame ids this drive's own protocol uses (empty for wirearm: in `FrameIds`)."""
        return drive_protocol(self.protocol).frame_ids(self.node_id)

    def claimed_frame_ids(self) -> dict[str, int]:
        """Every id this drive's protocol reacts to (for the clash check): its frames, or the
        whole id block a node of its protocol takes as its own (an ODrive's node_id << 5 ..
        + 31: all of them are commands to it)."""
        id_block = drive_protocol(self.protocol).id_block
        return self.protocol_frame_ids() if id_block is None else id_block(self.node_id)


_HEAD_KEYS = ("node_id", "protocol")


def _without_other_protocols_keys(section: dict[str, Any], protocol: str, known: list[str],
                                  source: str, prefix: str) -> dict[str, Any]:
    """The flat form without the keys only other protocols have, each logged as ignored.

    Before each protocol had its own section, every drive entry accepted every protocol's
    keys and ignored the others' (documented so): files written then keep loading. The
    section form, new, takes only the protocol's own keys."""
    kept = {}
    for key, value in section.items():
        owners = _owners(key, protocol)
        if key not in known and owners:
            log.warning("%s: %s%s = %r ignored: a key of %s, not of protocol %r (the `%s:` "
                        "section form refuses it)", source, prefix, key, value,
                        ", ".join(owners), protocol, protocol)
        else:
            kept[key] = value
    return kept


def _owners(key: str, protocol: str) -> list[str]:
    """The other registered protocols that have the drive key `key`."""
    return [name for name, entry in PROTOCOLS.items() if name != protocol
            and key in {f.name for f in dataclasses.fields(entry.settings)}]


def _unknown_drive_key(key: str, protocol: str, known: list[str]) -> str:
    if key in PROTOCOLS:
        return f"a section for protocol {key!r}, but this drive's protocol is {protocol!r}"
    owners = _owners(key, protocol)
    keys = ", ".join([*_HEAD_KEYS, *known])
    if owners:
        return f"a key of {', '.join(owners)}, not of protocol {protocol!r}; its keys: {keys}"
    return f"unknown key for protocol {protocol!r}; known keys: {keys}"


@dataclass(frozen=True)
class TimingConfig:
    drive_stale_after_s: float = spec(default=0.02, unit="s", min=0.0, min_exclusive=True,
                                      max=1.0, doc="drive status older than this is stale")
    tension_stale_after_s: float = spec(default=0.02, unit="s", min=0.0, min_exclusive=True,
                                        max=1.0, doc="tension older than this is stale")
    jog_stale_after_s: float = spec(default=0.08, unit="s", min=0.0, min_exclusive=True,
                                    max=1.0, doc="jog older than this means rate 0 (< 100 ms)")
    estop_stale_after_s: float = spec(default=0.1, unit="s", min=0.0, min_exclusive=True,
                                      max=1.0, doc="the pendant's e-stop stream silent this "
                                      "long means stopped (5 ticks at 50 Hz)")
    torque_stale_after_s: float = spec(
        default=0.05, unit="s", min=0.0, min_exclusive=True, max=1.0,
        doc="a drive's torque reading (CiA 402 0x6077, ODrive Get_Iq) older than this is not "
            "cross-checked against the load cell")
    max_counter_step: int = spec(default=2, min=1, max=14,
                                 doc="largest accepted counter advance (2: one lost frame ok)")
    log_interval_s: float = spec(default=1.0, unit="s", min=0.0, max=3600.0,
                                 doc="at most one log line per reason and device per interval")


@dataclass(frozen=True)
class LimitsConfig:
    tension_min_n: float = spec(default=-5.0, unit="N", min=-1e4, max=0.0,
                                doc="below this a tension is implausible (rejected)")
    tension_max_n: float = spec(default=200.0, unit="N", min=0.0, min_exclusive=True, max=1e4,
                                doc="above this a tension is implausible (rejected)")
    pulley_position_limit_rad: float = spec(default=300.0, unit="rad", min=0.0,
                                            min_exclusive=True, max=335.0,
                                            doc="|drive position| beyond this is implausible")
    pulley_velocity_limit_rad_s: float = spec(default=30.0, unit="rad/s", min=0.0,
                                              min_exclusive=True, max=32.0,
                                              doc="|drive velocity| beyond this is implausible")
    jog_rate_limit_rad_s: float = spec(default=2.0, unit="rad/s", min=0.0, min_exclusive=True,
                                       max=3.2, doc="|jog rate| beyond this is rejected")
    target_limit_rad: float = spec(default=3.14159, unit="rad", min=0.0, min_exclusive=True,
                                   max=3.2, doc="|target tip angle| beyond this is rejected")


@dataclass(frozen=True)
class AuthConfig:
    enabled: bool = spec(default=False,
                         doc="authenticated operator frames: jog, target, commands and e-stop "
                             "releases count only with a valid Auth frame (drivers.operator_auth)")
    auth_id: int = spec(default=0x033, min=0, max=MAX_STD_ID,
                        doc="the Auth frame's id (freshness + truncated HMAC, after each frame)")
    key_file: str = spec(default="",
                         doc="the operator node's key (hex, >= 16 bytes), a file only its user "
                             "can read (mode 600); the pendant signs with the same key")
    freshness_window_s: float = spec(
        default=5.0, unit="s", min=0.0, max=3600.0,
        doc="the first tag accepted may be this much older than the controller's start "
            "(the pendant's and the controller's wall clocks must agree that well)")
    other_operator_node_ids: tuple[int, ...] = spec(
        default=(), min=1, max=255,
        doc="operator nodes besides pendant_node_id whose signed frames count, each with its "
            "own key (other_operator_key_files, in the same order)")
    other_operator_key_files: tuple[str, ...] = spec(
        default=(), doc="the key file of each of other_operator_node_ids (mode 600 each)")
    drive_auth_base: int = spec(
        default=0x028, min=0, max=MAX_STD_ID,
        doc="+ drive node id: the DriveAuth frame (freshness + tag) after each DriveCommand "
            "to a wirearm drive")
    drive_key_files: tuple[str, str] = spec(
        default=("", ""), doc="the key of drive 1 and 2 (wirearm protocol: it acts only on "
                              "signed commands while auth is on; mode 600; the drive holds "
                              "the same key)")


_DEFAULT_AUTH = AuthConfig()
_DEFAULT_INTERFACE = InterfaceConfig()
_DEFAULT_IDS = IdConfig()
_DEFAULT_TIMING = TimingConfig()
_DEFAULT_LIMITS = LimitsConfig()


@dataclass(frozen=True)
class BusConfig:
    bus: InterfaceConfig = spec(default=_DEFAULT_INTERFACE)  # noqa: RUF009 - frozen, immutable
    ids: IdConfig = spec(default=_DEFAULT_IDS)  # noqa: RUF009 - frozen, immutable
    drives: tuple[DriveConfig, DriveConfig] = spec(
        default=(DriveConfig(node_id=1), DriveConfig(node_id=2)), doc="motor drives 1 and 2")
    load_cell_node_ids: tuple[int, int] = spec(default=(1, 2), min=1, max=15,
                                               doc="load cells on wire 1 and 2")
    pendant_node_id: int = spec(default=15, min=0, max=255,
                                doc="EStop source node of the pendant, whose maintained e-stop "
                                "stream, once heard, must not fall silent (0: none)")
    timing: TimingConfig = spec(default=_DEFAULT_TIMING)  # noqa: RUF009 - frozen, immutable
    limits: LimitsConfig = spec(default=_DEFAULT_LIMITS)  # noqa: RUF009 - frozen, immutable
    auth: AuthConfig = spec(default=_DEFAULT_AUTH)  # noqa: RUF009 - frozen, immutable

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        ids = FrameIds(self).named_ids()
        seen: dict[int, str] = {}
        for name, frame_id in ids.items():
            if frame_id > MAX_STD_ID:
                problems.append((f"ids ({name})", hex(frame_id), "must be an 11-bit id"))
            elif frame_id in seen:
                problems.append((f"ids ({name})", hex(frame_id),
                                 f"already used by {seen[frame_id]}"))
            seen[frame_id] = name
        truth = range(self.ids.truth_base, self.ids.truth_base + 16)
        for name, frame_id in ids.items():
            if frame_id in truth and not name.startswith("Truth"):
                problems.append(("ids.truth_base", hex(self.ids.truth_base),
                                 f"truth range must not contain {name} (0x{frame_id:03x})"))
        problems.extend(self._drive_problems(ids))
        if self.auth.enabled:
            if self.auth.auth_id in seen:
                problems.append(("auth.auth_id", hex(self.auth.auth_id),
                                 f"already used by {seen[self.auth.auth_id]}"))
            if not self.auth.key_file:
                problems.append(("auth.key_file", "", "needed when auth.enabled"))
            problems.extend(self._auth_problems(seen))
        return problems

    def _auth_problems(self, seen: dict[int, str]) -> list[tuple[str, object, str]]:
        auth = self.auth
        problems: list[tuple[str, object, str]] = []
        if len(auth.other_operator_key_files) != len(auth.other_operator_node_ids):
            problems.append(("auth.other_operator_key_files", auth.other_operator_key_files,
                             f"one key file per node of other_operator_node_ids "
                             f"{list(auth.other_operator_node_ids)}"))
        if self.pendant_node_id in auth.other_operator_node_ids:
            problems.append(("auth.other_operator_node_ids", auth.other_operator_node_ids,
                             f"must not repeat pendant_node_id {self.pendant_node_id} (its "
                             "key is auth.key_file)"))
        for name, frame_id in FrameIds(self).drive_auth_named().items():
            if frame_id > MAX_STD_ID or frame_id in seen or frame_id == auth.auth_id:
                other = seen.get(frame_id, "auth.auth_id")
                problems.append(("auth.drive_auth_base", hex(auth.drive_auth_base),
                                 f"{name} 0x{frame_id:03x} is not a free 11-bit id "
                                 f"({other})"))
        return problems

    def _drive_problems(self, ids: dict[str, int]) -> list[tuple[str, object, str]]:
        """Back-end settings, and the drives' protocol ids against every other id in use."""
        problems: list[tuple[str, object, str]] = []
        # Our own frames, minus the DriveCommand/DriveStatus of drives that do not speak them.
        used = {frame_id: name for name, frame_id in ids.items()
                if not any(name == f"Drive{kind}{i + 1}" for kind in ("Command", "Status")
                           for i, d in enumerate(self.drives)
                           if not drive_protocol(d.protocol).wirearm_frames)}
        truth = self.ids.truth_base
        for frame_id in range(truth, truth + 16):  # reserved whole, for the simulated plant
            used.setdefault(frame_id, f"the truth range 0x{truth:03x}-0x{truth + 15:03x}")
        shared = {"NMT", "SYNC"}  # CANopen broadcast objects: one per bus, shared by all nodes
        for index, drive in enumerate(self.drives):
            key = f"drives[{index}]"
            label, scope = f"drive{index + 1} {drive.protocol}", ""
            entry = drive_protocol(drive.protocol)
            claimed = drive.claimed_frame_ids()
            if entry.id_block is not None and claimed:
                span = f"0x{min(claimed.values()):03x}-0x{max(claimed.values()):03x}"
                label += f" node {drive.node_id} (ids {span})"
                scope = f" takes every id {span} as a command to itself:"
            clashes = []
            for name, frame_id in claimed.items():
                other = used.get(frame_id)
                if other is not None and not (name in shared and other.endswith(name)):
                    clashes.append(f"{name} 0x{frame_id:03x} is already used by {other}")
                used.setdefault(frame_id, f"{label} {name}")
            if clashes:
                more = f" (and {len(clashes) - 1} more)" if len(clashes) > 1 else ""
                problems.append((f"{key}.node_id", drive.node_id,
                                 f"{drive.protocol}{scope} {clashes[0]}{more}"))
            problems.extend(entry.validate(drive.settings, key))
        return problems


def load_bus_config(path: str | Path) -> BusConfig:
    """Read and check `configs/bus.yaml` (raises `ConfigError` naming file, key and value)."""
    return load_yaml(BusConfig, path)


__all__ = ["AuthConfig", "BusConfig", "DriveConfig", "FrameIds", "IdConfig",
           "InterfaceConfig", "LimitsConfig", "TimingConfig", "load_bus_config"]
