"""Pretension (mode PRETENSION): take up the slack, then ramp both tensions under feedback.

A slack wire does not answer a tension loop (its tension stays 0 whatever the pulley does),
and pulling the taut wire alone would only bend the arm away from the slack one: each slack
wire is reeled in at `pretension_take_up_rad_s` until it carries a quarter of the pretension,
the taut one held. Then both tensions ramp to the pretension at `pretension_ramp_n_per_s`
under the tension PI (always on here: `feedback_enabled` only switches the tracking feedback).
The cycle both wires are taut is remembered (controller.zero_pose anchors the zero pose there).
"""

from __future__ import annotations

from controller.control_config import ControlConfig
from controller.control_types import ControlInput, Pair
from controller.model_correction import ModelCorrection
from controller.tension_feedback import TensionFeedback, clamped, clipped
from controller.zero_pose import WireSnapshot

TAKE_UP_FRACTION = 0.25  # a wire carrying a quarter of the pretension is taut


class Pretension:
    """The pretension phase's state: setpoint, take-up travel, which wires are taut."""

    def __init__(self, control: ControlConfig, pretension_n: float) -> None:
        self.control = control
        self.pretension_n = pretension_n
        self.reset()

    def reset(self) -> None:
        self.setpoint_n: Pair | None = None  # None: the next PRETENSION cycle starts afresh
        self._base_rad: Pair = (0.0, 0.0)
        self._take_up_rad: Pair = (0.0, 0.0)
        self._engaged: tuple[bool, bool] = (False, False)
        self.engaged_snapshot: WireSnapshot | None = None  # the first cycle both were taut
        self.pulley_rad: Pair | None = None  # measured, the last PRETENSION cycle

    def stop(self) -> None:
        """Another mode ran: a later pretension starts again from where the drives are."""
        self.setpoint_n = None

    def step(self, inputs: ControlInput, dt: float, last_command_rad: Pair,
             feedback: TensionFeedback, correction: ModelCorrection) -> tuple[Pair, Pair, Pair]:
        """This cycle's (pulley command rad, tension setpoint N, feedback correction rad)."""
        measured1, measured2 = inputs.tension_n
        measured_tension = (float(measured1), float(measured2))
        self.pulley_rad = (float(inputs.pulley_angle_rad[0]), float(inputs.pulley_angle_rad[1]))
        if self.setpoint_n is None:
            start1, start2 = measured_tension if inputs.tension_valid else (0.0, 0.0)
            top = self.control.max_tension_n
            self.setpoint_n = (clipped(start1, 0.0, top), clipped(start2, 0.0, top))
            feedback.reset_integral()
            self._base_rad = last_command_rad
            self._take_up_rad = (0.0, 0.0)
            self._engaged = (False, False)
        if not (self._engaged[0] and self._engaged[1]):
            return self._take_up(inputs, measured_tension, dt)
        if self.engaged_snapshot is None and inputs.tension_valid:
            self.engaged_snapshot = WireSnapshot(self.pulley_rad, measured_tension,
                                                 correction.arm_tension(measured_tension))
        step = self.control.pretension_ramp_n_per_s * dt
        setpoint1, setpoint2 = self.setpoint_n
        setpoint = (setpoint1 + clamped(self.pretension_n - setpoint1, step),
                    setpoint2 + clamped(self.pretension_n - setpoint2, step))
        self.setpoint_n = setpoint
        pi = feedback.step(setpoint, inputs, dt, self.control.pulley_travel_rad,
                           take_up_slack=False)
        base1, base2 = self._base_rad
        take_up1, take_up2 = self._take_up_rad
        return (base1 + take_up1 + pi[0], base2 + take_up2 + pi[1]), setpoint, pi

    def _take_up(self, inputs: ControlInput, measured_tension: Pair,
                 dt: float) -> tuple[Pair, Pair, Pair]:
        """Reel in each slack wire at a fixed slow speed; hold the taut one."""
        tension1, tension2 = measured_tension
        engaged1, engaged2 = self._engaged
        if inputs.tension_valid:
            taut_n = TAKE_UP_FRACTION * self.pretension_n
            engaged1 = engaged1 or tension1 >= taut_n
            engaged2 = engaged2 or tension2 >= taut_n
            self._engaged = (engaged1, engaged2)
        step = self.control.pretension_take_up_rad_s * dt
        take_up1, take_up2 = self._take_up_rad
        take_up1 += 0.0 if engaged1 else step
        take_up2 += 0.0 if engaged2 else step
        self._take_up_rad = (take_up1, take_up2)
        setpoint = (clipped(tension1, 0.0, self.pretension_n),
                    clipped(tension2, 0.0, self.pretension_n))
        self.setpoint_n = setpoint
        base1, base2 = self._base_rad
        return (base1 + take_up1, base2 + take_up2), setpoint, (0.0, 0.0)
