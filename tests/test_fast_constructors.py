"""The one-step constructors of per-cycle frozen values build the same instances as the
dataclasses' own `__init__`: every field, equal, frozen (a field added to the class but not to
its constructor fails here)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.control_types import ControlInput, ControlOutput, Mode, input_of, output_of
from controller.inverse_types import Target, TargetKind
from controller.kinematics import TipPose, tip_pose_of


def _fields(value: object) -> dict[str, object]:
    return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}  # type: ignore[arg-type]


def test_input_of_is_control_input() -> None:
    args = dict(mode=Mode.TRACK, target_tip_angle_rad=0.25, tension_n=(11.0, 12.5),
                tension_valid=True, pulley_angle_rad=(0.1, -0.2))
    fast, slow = input_of(**args), ControlInput(**args)  # type: ignore[arg-type]
    assert fast == slow and type(fast) is ControlInput
    assert set(vars(fast)) == {f.name for f in dataclasses.fields(ControlInput)}
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.mode = Mode.HOLD  # type: ignore[misc]


@pytest.mark.parametrize("estimated", [0.31, None])
def test_output_of_is_control_output(estimated: float | None) -> None:
    args: dict[str, object] = dict(
        pulley_command_rad=(1.0, 2.0), pulley_velocity_rad_s=(0.5, -0.5),
        desired_tension_n=(10.0, 14.0), feedforward_rad=(0.9, 2.1),
        correction_rad=(0.1, -0.1), target_tip_angle_rad=0.3, model_tip_angle_rad=0.29,
        reachable=True, rate_limited=False)
    if estimated is not None:
        args["estimated_tip_angle_rad"] = estimated
    fast, slow = output_of(**args), ControlOutput(**args)  # type: ignore[arg-type]
    assert _fields(fast) == _fields(slow) and type(fast) is ControlOutput
    assert set(vars(fast)) == {f.name for f in dataclasses.fields(ControlOutput)}
    if estimated is None:
        assert math.isnan(fast.estimated_tip_angle_rad)
    else:
        assert fast == slow
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.reachable = False  # type: ignore[misc]


def test_tip_pose_of_is_tip_pose() -> None:
    fast, slow = tip_pose_of(0.4, -0.1, 0.7), TipPose(0.4, -0.1, 0.7)
    assert fast == slow and type(fast) is TipPose and fast.as_dict() == slow.as_dict()
    assert set(vars(fast)) == {f.name for f in dataclasses.fields(TipPose)}
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.x_m = 0.0  # type: ignore[misc]


def test_tip_angle_target_is_target() -> None:
    fast = Target.tip_angle(0.25)
    slow = Target(TargetKind.TIP_ANGLE, (0.25,))
    assert fast == slow and hash(fast) == hash(slow) and type(fast) is Target
    assert set(vars(fast)) == {f.name for f in dataclasses.fields(Target)}
    assert fast.kind is TargetKind.TIP_ANGLE and fast.value == (0.25,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.value = (0.0,)  # type: ignore[misc]
    with pytest.raises(ValueError, match="finite"):  # still checked on the fast path
        Target.tip_angle(math.nan)
