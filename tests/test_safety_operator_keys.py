"""Authenticated operator frames, per node: each operator node's own key file, and an e-stop
release only with the key of the node it names."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drivers import wirearm_codec as codec
from drivers.config import AuthConfig, BusConfig
from drivers.jog import OperatorInput
from drivers.operator_auth import FrameAuthenticator, FrameSigner, OperatorKeyError
from drivers.wirearm_codec import EStop, Jog
from tests.loop_support import BUS, IDS
from tests.test_safety_auth import AUTH_ID, KEY, key_file

PENDANT, SECOND = BUS.pendant_node_id, 14
SECOND_KEY = bytes(range(50, 82))


def two_operator_bus(tmp_path: Path, mode: int = 0o600) -> BusConfig:
    second = tmp_path / "node14.key"
    second.write_text(SECOND_KEY.hex(), encoding="ascii")
    second.chmod(mode)
    return dataclasses.replace(BUS, auth=AuthConfig(
        enabled=True, key_file=str(key_file(tmp_path)), other_operator_node_ids=(SECOND,),
        other_operator_key_files=(str(second),)))


def test_each_operator_node_key_file_is_checked_at_start_up(tmp_path: Path) -> None:
    with pytest.raises(OperatorKeyError,
                       match=r"auth\.other_operator_key_files\[0\] .* mode 0640"):
        OperatorInput.from_config(two_operator_bus(tmp_path, 0o640))
    operator = OperatorInput.from_config(two_operator_bus(tmp_path))
    assert operator.auth is not None and operator.auth.keys == {PENDANT: KEY,
                                                                SECOND: SECOND_KEY}
    unpaired = dataclasses.replace(BUS, auth=AuthConfig(
        enabled=True, key_file="k", other_operator_node_ids=(SECOND, 13),
        other_operator_key_files=("a",)))
    assert [key for key, _, _ in unpaired.validate()] == ["auth.other_operator_key_files"]


def test_any_operator_key_signs_a_jog_but_only_its_own_node_releases_an_estop() -> None:
    auth = FrameAuthenticator({PENDANT: KEY, SECOND: SECOND_KEY}, AUTH_ID,
                              (IDS.jog, IDS.target, IDS.command, IDS.estop), IDS.estop,
                              freshness_floor=1000)
    second = FrameSigner(SECOND_KEY, AUTH_ID, start_freshness=5000)
    pendant = FrameSigner(KEY, AUTH_ID, start_freshness=6000)
    jog, tag = second.signed(codec.encode_jog(IDS.jog, Jog(0.3, True, 1)))
    assert auth.hold(jog) and auth.verify(tag) is jog
    # Node 14 signs a release of the pendant's e-stop: authentic, but not the pendant's.
    release, tag = second.signed(codec.encode_estop(IDS.estop, EStop(False, PENDANT, 2)))
    assert auth.hold(release) and auth.verify(tag) is None
    own, tag = second.signed(codec.encode_estop(IDS.estop, EStop(False, SECOND, 3)))
    assert auth.hold(own) and auth.verify(tag) is own
    release, tag = pendant.signed(codec.encode_estop(IDS.estop, EStop(False, PENDANT, 4)))
    assert auth.hold(release) and auth.verify(tag) is release
    assert auth.verified == 3 and auth.rejected == 1


def test_a_signed_reset_ends_a_keyless_nodes_press_but_never_a_keyed_one(
        tmp_path: Path) -> None:
    """Under auth a press from a node with no key could never be released (its release needs
    that node's key): the operator's signed RESET ends it; a keyed node's press stays."""
    operator = OperatorInput.from_config(two_operator_bus(tmp_path))
    pendant = FrameSigner(KEY, AUTH_ID)
    stranger = 159
    operator.handle(codec.encode_estop(IDS.estop, EStop(True, stranger, 1)), 1.0)
    assert operator.estop_pressed_by == [stranger]
    unsigned = codec.encode_controller_command(
        IDS.command, codec.ControllerCommand(codec.ControllerCommandKind.RESET, 1))
    assert not operator.handle(unsigned, 1.01)  # held for its tag: nothing acknowledged
    assert operator.estop_pressed_by == [stranger]
    reset, tag = pendant.signed(codec.encode_controller_command(
        IDS.command, codec.ControllerCommand(codec.ControllerCommandKind.RESET, 2)))
    operator.handle(reset, 1.02)
    assert operator.handle(tag, 1.02)
    assert operator.estop_pressed_by == [] and not operator.estop_asserted
    # The second operator node presses: a signed RESET does not end a keyed node's press.
    operator.handle(codec.encode_estop(IDS.estop, EStop(True, SECOND, 1)), 1.1)
    operator.handle(codec.encode_estop(IDS.estop, EStop(True, stranger, 2)), 1.1)
    reset, tag = pendant.signed(codec.encode_controller_command(
        IDS.command, codec.ControllerCommand(codec.ControllerCommandKind.RESET, 3)))
    operator.handle(reset, 1.12)
    assert operator.handle(tag, 1.12)
    assert operator.estop_pressed_by == [SECOND]


def test_without_auth_a_reset_never_ends_a_press_its_node_did_not_release() -> None:
    """Without auth any node can release its own press (ISO 13850: at the device), so a RESET
    ends no press, not even one of a node the config does not name."""
    operator = OperatorInput.from_config(BUS)
    stranger = 159
    operator.handle(codec.encode_estop(IDS.estop, EStop(True, stranger, 1)), 1.0)
    operator.handle(codec.encode_controller_command(
        IDS.command, codec.ControllerCommand(codec.ControllerCommandKind.RESET, 1)), 1.01)
    assert operator.estop_pressed_by == [stranger]
