"""configs/bus.yaml through the one config loader: defaults, IDs, and named errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config.schema import ConfigError
from drivers.config import BusConfig, DriveConfig, FrameIds, load_bus_config
from drivers.drives.cia402.config import Cia402Config
from drivers.drives.odrive.config import OdriveConfig
from drivers.drives.wirearm import WirearmSettings

REPO = Path(__file__).resolve().parent.parent


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bus.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_committed_bus_yaml_loads_and_gives_the_documented_ids():
    config = load_bus_config(REPO / "configs" / "bus.yaml")
    ids = FrameIds(config)
    assert ids.named_ids() == {
        "EStop": 0x010, "DriveCommand1": 0x021, "DriveCommand2": 0x022, "Jog": 0x030,
        "Target": 0x031, "ControllerCommand": 0x032, "Tension1": 0x041, "Tension2": 0x042,
        "DriveStatus1": 0x051, "DriveStatus2": 0x052, "Heartbeat": 0x070, "TruthTipAngle": 0x780,
        "TruthTipPosition": 0x781}
    assert config.bus.interface == "virtual"


def test_priorities_estop_then_commands_then_sensors_then_heartbeat():
    ids = FrameIds(BusConfig())
    assert ids.estop < min(ids.drive_command) <= max(ids.drive_command) < ids.jog
    assert ids.target < ids.command < min(ids.tension)
    assert max(*ids.drive_command, ids.jog, ids.target, ids.command) < min(ids.tension)
    assert max(ids.tension + ids.drive_status) < ids.heartbeat < ids.truth_tip_angle


def test_node_ids_are_configurable(tmp_path):
    config = load_bus_config(write(tmp_path, "drives: [{node_id: 5}, {node_id: 6}]\n"
                                             "load_cell_node_ids: [3, 4]\n"))
    ids = FrameIds(config)
    assert ids.drive_command == (0x025, 0x026)
    assert ids.drive_status == (0x055, 0x056)
    assert ids.tension == (0x043, 0x044)


def test_colliding_ids_name_the_key_and_the_other_frame(tmp_path):
    with pytest.raises(ConfigError, match="already used by"):
        load_bus_config(write(tmp_path, "ids: {jog_id: 0x021}\n"))


def test_truth_range_overlapping_controller_ids_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="truth range"):
        load_bus_config(write(tmp_path, "ids: {truth_base: 0x068}\n"))


@pytest.mark.parametrize(("text", "key"), [
    ("bus: {bitrate: 2000000}\n", "bus.bitrate"),
    ("drives: [{node_id: 1, protocol: canopen}, {node_id: 2}]\n", "drives[0].protocol"),
    ("timing: {max_counter_step: 0}\n", "timing.max_counter_step"),
    ("ids: {estop_idd: 1}\n", "ids.estop_idd"),
])
def test_bad_values_fail_at_start_up_naming_file_and_key(tmp_path, text, key):
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, text))
    assert info.value.key == key
    assert "bus.yaml" in str(info.value)


@pytest.mark.parametrize(("text", "key", "value", "why"), [
    # TPDO1 of CiA 402 node 5 (0x185) is cmd 0x05 of ODrive node 12 (0x180-0x19f), a
    # command we never send but the ODrive still takes as one
    ("drives: [{node_id: 5, protocol: cia402}, {node_id: 12, protocol: odrive}]\n",
     "drives[1].node_id", 12, "odrive takes every id 0x180-0x19f as a command to itself: "
     "cmd 0x05 0x185 is already used by drive1 cia402 TPDO1"),
    ("drives: [{node_id: 12, protocol: odrive}, {node_id: 5, protocol: cia402}]\n",
     "drives[1].node_id", 5, "cia402 TPDO1 0x185 is already used by drive1 odrive node 12 "
     "(ids 0x180-0x19f) cmd 0x05"),
    # ODrive node 3 (0x060-0x07f) would take our heartbeat 0x070 as its cmd 0x10
    ("drives: [{node_id: 3, protocol: odrive}, {node_id: 11, protocol: odrive}]\n",
     "drives[0].node_id", 3, "odrive takes every id 0x060-0x07f as a command to itself: "
     "cmd 0x10 0x070 is already used by Heartbeat"),
    # the whole truth range is reserved, not only its two frames
    ("ids: {truth_base: 0x1d8}\n"
     "drives: [{node_id: 10, protocol: odrive}, {node_id: 15, protocol: odrive}]\n",
     "drives[1].node_id", 15, "odrive takes every id 0x1e0-0x1ff as a command to itself: "
     "cmd 0x00 0x1e0 is already used by the truth range 0x1d8-0x1e7 (and 7 more)"),
])
def test_an_odrive_node_claims_its_whole_id_block(tmp_path, text, key, value, why):
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, text))
    assert (info.value.key, info.value.value, info.value.allowed) == (key, value, why)



def test_a_cia402_cycle_period_the_interpolation_period_cannot_hold_is_refused(tmp_path):
    text = ("drives: [{node_id: 1, protocol: cia402, cycle_period_s: 0.001234},"
            " {node_id: 2, protocol: cia402}]\n")
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, text))
    assert (info.value.key, info.value.value) == ("drives[0].cycle_period_s", 0.001234)
    assert "1234 us is not value x 10^index s" in info.value.allowed


def test_the_cia402_velocity_unit_defaults_to_increments_per_second(tmp_path):
    config = load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: cia402,"
                                             " velocity_unit: 0.1rpm},"
                                             " {node_id: 2, protocol: cia402}]\n"))
    assert [d.settings.velocity_unit for d in config.drives] == ["0.1rpm", "inc/s"]
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: cia402,"
                                        " velocity_unit: rad/s},"
                                        " {node_id: 2}]\n"))
    assert (info.value.key, info.value.value) == ("drives[0].velocity_unit", "rad/s")


def test_a_drive_takes_its_protocol_keys_beside_node_id_or_in_a_section_named_after_it(
        tmp_path):
    flat = load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: cia402,"
                                           " gear_ratio: 35}, {node_id: 2}]\n"))
    nested = load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: cia402,"
                                             " cia402: {gear_ratio: 35}}, {node_id: 2}]\n"))
    assert flat == nested
    assert flat.drives[0].settings == Cia402Config(gear_ratio=35.0)
    assert flat.drives[1].settings == WirearmSettings()


def test_the_torque_check_keys_belong_to_the_protocols_that_report_a_torque(tmp_path):
    config = load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: cia402,"
                                             " rated_torque_nm: 0.3, torque_tolerance: 0.2},"
                                             " {node_id: 2, protocol: cia402, cia402:"
                                             " {friction_torque_nm: 0.01}}]\n"))
    assert config.drives[0].settings == Cia402Config(rated_torque_nm=0.3, torque_tolerance=0.2)
    assert config.drives[1].settings == Cia402Config(friction_torque_nm=0.01)
    odrive = load_bus_config(write(tmp_path, "drives: [{node_id: 10, protocol: odrive, odrive:"
                                             " {torque_constant_nm_per_a: 0.05}},"
                                             " {node_id: 11, protocol: odrive}]\n"))
    assert odrive.drives[0].settings == OdriveConfig(torque_constant_nm_per_a=0.05)
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, "drives: [{node_id: 10, protocol: odrive,"
                                        " odrive: {rated_torque_nm: 0.3}}, {node_id: 11}]\n"))
    assert info.value.key == "drives[0].odrive.rated_torque_nm"
    assert "a key of cia402, not of protocol 'odrive'" in info.value.allowed


@pytest.mark.parametrize(("drive", "key", "why"), [
    ("{node_id: 1, protocol: odrive, odrive: {counts_per_rev: 4096}}",
     "drives[0].odrive.counts_per_rev", "a key of cia402, not of protocol 'odrive'"),
    ("{node_id: 1, protocol: cia402, gear_ratoi: 35}", "drives[0].gear_ratoi",
     "unknown key for protocol 'cia402'"),
    ("{node_id: 1, protocol: cia402, cia402: {gear_ratoi: 35}}", "drives[0].cia402.gear_ratoi",
     "unknown key for protocol 'cia402'"),
    ("{node_id: 1, protocol: cia402, cia402: {}, gear_ratio: 2}", "drives[0].gear_ratio",
     "beside a `cia402:` section, only node_id and protocol"),
    ("{node_id: 1, protocol: odrive, cia402: {}}", "drives[0].cia402",
     "a section for protocol 'cia402', but this drive's protocol is 'odrive'"),
    ("{node_id: 1, protocol: canopen}", "drives[0].protocol", "one of 'wirearm', 'cia402'"),
])
def test_a_key_the_drive_protocol_does_not_have_is_named(tmp_path, drive, key, why):
    with pytest.raises(ConfigError) as info:
        load_bus_config(write(tmp_path, f"drives: [{drive}, {{node_id: 2}}]\n"))
    assert info.value.key == key
    assert why in info.value.allowed


def test_switching_a_drive_protocol_keeps_the_keys_both_have():
    drive = DriveConfig.of(1, "cia402", gear_ratio=35.0, counts_per_rev=4096)
    odrive = drive.on_protocol("odrive", 10)
    assert (odrive.node_id, odrive.protocol) == (10, "odrive")
    assert odrive.settings == OdriveConfig(gear_ratio=35.0)
    assert drive.on_protocol("wirearm", 1).settings == WirearmSettings()


def test_an_old_file_with_another_protocols_key_beside_node_id_loads_with_a_warning(
        tmp_path, caplog):
    # Every drive entry used to take every protocol's keys, documented as ignored.
    config = load_bus_config(write(tmp_path, "drives: [{node_id: 1, protocol: wirearm,"
                                             " gear_ratio: 35, counts_per_rev: 4096},"
                                             " {node_id: 11, protocol: odrive,"
                                             " cycle_period_s: 0.002}]\n"))
    assert config.drives[0].settings == WirearmSettings()
    assert config.drives[1].settings == OdriveConfig()
    warned = [r.getMessage() for r in caplog.records if r.name == "drivers.config"]
    assert len(warned) == 3
    assert "drives[1].cycle_period_s = 0.002 ignored: a key of cia402" in warned[2]
