"""Inverse statics: a tip target and tip loads -> wire tensions, arm shape and wire motion.

One actuation input: the bending moment M = (T1 - T2) d/2. Wire 2 holds the pretension and
wire 1 is pulled for M >= 0 (T1 = Tp + M / (d/2)); for M < 0 wire 1 holds Tp and wire 2 is
pulled. The reachable tips form a 1-D curve, so a target is one scalar (tip angle, tip x,
tip y) or a tip position met in the least-squares sense.

The unknowns (theta, M) satisfy dV/dtheta = 0 on the free joints and the target equation.
Linearising both gives a bordered Newton step: with u = H^-1 g and v = H^-1 dg/dM,
d theta = -u - v dM and dM minimises |e - J u - J v dM|^2. `InverseStatics.update` takes a
bounded number of these steps from the previous solution (one per control cycle is usual);
`InverseStatics.solve` follows M from the previous (or the unloaded) state with a trust region
and an exact equilibrium at each M, so it stays on the branch reached by continuity.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from controller.config import ArmConfig
from controller.errors import ConvergenceError
from controller.forward import (
    active_sides,
    descent_direction,
    sides_at_bounds,
    solve_equilibrium,
)
from controller.inverse_types import (
    TARGET_KINDS,
    InverseSolution,
    Target,
    TargetKind,
    solution_of,
    target_error,
    target_error_jacobian,
)
from controller.kinematics import (
    FloatArray,
    TipPose,
    tip_pose_of,
    wire_length_change_from_half_sum,
)
from controller.statics import NO_LOAD, Evaluation, Geometry, StaticsModel, TipLoad
from controller.tracking_step import ScalarPose, TrackingKernel, TrackingStep

__all__ = ["TARGET_KINDS", "InverseSolution", "InverseStatics", "Target", "TargetKind"]


class _State(NamedTuple):
    """Where an update iteration starts: read-only angles, M, and their cached trigonometry."""

    theta: FloatArray
    moment_nm: float
    cache: Geometry | ScalarPose | None


class _Step(NamedTuple):
    """A bordered Newton step: the new state, and what was measured before it (at
    `geometry`)."""

    geometry: Geometry
    theta: FloatArray
    moment_nm: float
    equilibrium_residual_nm: float
    target_residual: float
    evaluation: Evaluation
    error: FloatArray
    sides: np.ndarray
    clear_of_stops: bool  # clear at the evaluation, and the step put no joint on a stop


MOMENT_TRUST_NM = 0.01
SENSITIVITY_FLOOR = 1e-12
STOP_CLEARANCE_RAD = 0.02


class InverseStatics:
    """Inverse statics of one arm at a fixed pretension and tension limit."""

    def __init__(
        self,
        arm: ArmConfig,
        pretension_n: float | None = None,
        max_tension_n: float | None = None,
        target_tolerance: float = 1e-7,
        equilibrium_tolerance_nm: float = 1e-9,
    ) -> None:
        self.arm = arm
        self.model = StaticsModel(arm)
        self.pretension_n = arm.pretension_n if pretension_n is None else float(pretension_n)
        self.max_tension_n = arm.max_tension_n if max_tension_n is None else float(max_tension_n)
        if not (0.0 <= self.pretension_n < self.max_tension_n) or not math.isfinite(
            self.max_tension_n
        ):
            raise ValueError(
                f"need 0 <= pretension_n < max_tension_n, got {self.pretension_n} and "
                f"{self.max_tension_n}"
            )
        self.half_spacing_m = 0.5 * arm.wire_spacing_m
        self.moment_limit_nm = (self.max_tension_n - self.pretension_n) * self.half_spacing_m
        self.target_tolerance = target_tolerance
        self.equilibrium_tolerance_nm = equilibrium_tolerance_nm
        self._lower_stop, self._upper_stop = self.model.stop_band_rad
        # Joints this far inside their stops are certainly free (no contact to decide).
        self._lower_margin = self._lower_stop + STOP_CLEARANCE_RAD
        self._upper_margin = self._upper_stop - STOP_CLEARANCE_RAD
        self._kernel = TrackingKernel(self.model)
        self._no_stops = np.zeros(self.model.link_count, dtype=np.int8)
        self._no_stops.flags.writeable = False
        self._ones = np.ones((1, self.model.link_count))
        self._ones.flags.writeable = False
        # What a control cycle needs: 1 urad of tip angle (or 1 um), 1e-7 N*m of joint torque.
        self.tracking_tolerance = 1e-6
        self.tracking_equilibrium_nm = 1e-7
        self._wire_compliance_m_per_n = arm.wire_compliance_m_per_n
        self._pulley_radius_m = arm.pulley_radius_m

    # -- actuation ------------------------------------------------------------------------
    def tensions_for_moment(self, moment_nm: float) -> tuple[float, float]:
        """(T1, T2) in N: the pulled wire carries Tp + |M| / (d/2), the other Tp."""
        pull = abs(moment_nm) / self.half_spacing_m
        if moment_nm >= 0.0:
            return self.pretension_n + pull, self.pretension_n
        return self.pretension_n, self.pretension_n + pull

    def tension_rates_for_moment(self, moment_nm: float) -> tuple[float, float]:
        """(dT1/dM, dT2/dM): only the pulled wire's tension moves with M."""
        rate = 1.0 / self.half_spacing_m
        return (rate, 0.0) if moment_nm >= 0.0 else (0.0, -rate)

    # -- the bordered Newton step ---------------------------------------------------------
    def _bordered_step(
        self, target: Target, geometry: Geometry, moment_nm: float, load: TipLoad,
        trust_nm: float,
    ) -> _Step:
        """Evaluate at (theta, M) and take one Newton step on (theta, M) toward the target.

        Scalars go through Python floats (`tolist`): on N = 9 a numpy reduction costs more
        than the arithmetic it does.
        """
        theta = geometry.theta
        evaluation = self.model.evaluate_geometry(
            geometry, self.tensions_for_moment(moment_nm), load, with_energy=False,
            tension_rates=self.tension_rates_for_moment(moment_nm))
        gradient, hessian = evaluation.gradient, evaluation.hessian
        assert hessian is not None
        lower, upper = self.model.lower_rad, self.model.upper_rad
        error, jacobian = target_error_jacobian(target, evaluation, self._ones)
        rhs = np.empty((2, gradient.size))
        rhs[0] = gradient
        rhs[1] = evaluation.tension_derivative  # d(dV/dtheta)/dM
        # Fast path, the usual case in a control cycle: no joint near a stop, all free.
        theta_list = theta.tolist()
        clear = self._lower_margin < min(theta_list) and max(theta_list) < self._upper_margin
        sides = self._no_stops if clear else active_sides(theta, gradient, lower, upper)
        free = None if clear or not sides.any() else sides == 0
        if free is None:
            solved = descent_direction(hessian, rhs.T)  # = -H^-1 [g, b], (N, 2)
            jac_free = jacobian
            residual = max(map(abs, gradient.tolist()))
        else:
            solved = descent_direction(hessian[free][:, free], rhs.T[free])
            jac_free = jacobian[:, free]
            residual = max(map(abs, gradient[free].tolist()), default=0.0)
        # Per target row: (e - J u, c = -J v); dM minimises |e - J u + c dM|^2.
        gain = 0.0
        correlation = 0.0
        error_list = error.tolist()
        for (base_row, response_row), error_row in zip(
                (jac_free @ solved).tolist(), error_list, strict=True):
            gain += response_row * response_row
            correlation += response_row * (error_row + base_row)
        delta_moment = 0.0 if gain < SENSITIVITY_FLOOR else -correlation / gain
        delta_moment = max(-trust_nm, min(trust_nm, delta_moment))
        new_moment = max(-self.moment_limit_nm,
                         min(self.moment_limit_nm, moment_nm + delta_moment))
        step = solved.dot((1.0, new_moment - moment_nm))
        if free is None:
            new_theta = theta + step
        else:
            new_theta = theta.copy()
            new_theta[free] += step
        angles = new_theta.tolist()
        new_theta, clipped = self._within_stops(new_theta, min(angles), max(angles))
        return _Step(
            geometry=geometry,
            theta=new_theta,
            moment_nm=new_moment,
            equilibrium_residual_nm=residual,
            target_residual=max(map(abs, error_list)),
            evaluation=evaluation,
            error=error,
            sides=sides,
            clear_of_stops=clear and not clipped,
        )

    # -- public solvers -------------------------------------------------------------------
    def update(
        self, previous: InverseSolution, target: Target, load: TipLoad = NO_LOAD,
        max_iterations: int = 1,
    ) -> InverseSolution:
        """Per-cycle update from the previous solution, with bounded work.

        Each iteration evaluates the statics at the current state and, unless that state already
        meets the tolerances, takes one bordered Newton step. With the default single iteration
        the returned state is the stepped one (`converged` False) and its quality shows in the
        residuals measured at the next call; a slowly moving target is tracked to round-off by
        the quadratic convergence across cycles. A tip-angle target with every joint clear of
        its stops takes the O(N) scalar step (controller.tracking_step), the same step to
        round-off; anything else the general one.
        """
        # The cache is keyed by the identity of a read-only theta: one the caller can still
        # change in place is recomputed.
        cache = None if previous.theta_rad.flags.writeable else previous.geometry
        state = _State(previous.theta_rad, previous.moment_nm, cache)
        for iteration in range(1, max_iterations + 1):
            last = iteration == max_iterations
            outcome = None
            if target.kind is TargetKind.TIP_ANGLE:
                outcome = self._tracking_iteration(state, target, load, iteration, last)
            if outcome is None:
                outcome = self._general_iteration(state, target, load, iteration, last)
            if isinstance(outcome, InverseSolution):
                return outcome
            state = outcome
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")

    def _general_iteration(self, state: _State, target: Target, load: TipLoad, iteration: int,
                           last: bool) -> InverseSolution | _State:
        geometry = state.cache
        if not isinstance(geometry, Geometry) or geometry.theta is not state.theta:
            geometry = self.model.geometry(state.theta)
        step = self._bordered_step(target, geometry, state.moment_nm, load,
                                   trust_nm=self.moment_limit_nm)
        if self._met(step.equilibrium_residual_nm, step.target_residual,
                     state.moment_nm, step.moment_nm, self.tracking_tolerance):
            return self._package(target, geometry, state.moment_nm, step, True, iteration)
        stepped = self.model.geometry(step.theta)
        if last:
            return self._package(target, stepped, step.moment_nm, step, False, iteration)
        return _State(step.theta, step.moment_nm, stepped)

    def _tracking_iteration(self, state: _State, target: Target, load: TipLoad,
                            iteration: int, last: bool) -> InverseSolution | _State | None:
        """One scalar step, or None where it does not apply (a joint near a stop, or a
        Hessian that is not positive definite)."""
        pose = state.cache
        if not isinstance(pose, ScalarPose) or pose.theta is not state.theta:
            pose = self._kernel.pose(state.theta)
        if not (self._lower_margin < pose.lowest_rad and pose.highest_rad < self._upper_margin):
            return None
        moment = state.moment_nm
        tensions = self.tensions_for_moment(moment)
        step = self._kernel.step(pose, moment, tensions, self.tension_rates_for_moment(moment),
                                 target.value[0], load, self.moment_limit_nm,
                                 self.moment_limit_nm, SENSITIVITY_FLOOR)
        if step is None:
            return None
        if self._met(step.equilibrium_residual_nm, abs(step.target_error), moment,
                     step.moment_nm, self.tracking_tolerance):
            return self._package_pose(target, pose, moment, tensions, step, True, iteration,
                                      self._no_stops)
        stepped = step.pose  # with its read-only theta: only a clip makes a new one
        clipped = stepped.lowest_rad < self._lower_stop or stepped.highest_rad > self._upper_stop
        if clipped:
            theta, _ = self._within_stops(stepped.theta, stepped.lowest_rad,
                                          stepped.highest_rad)
            stepped = self._kernel.pose(theta)
        if last:
            sides = (sides_at_bounds(stepped.theta, self.model.lower_rad, self.model.upper_rad)
                     if clipped else self._no_stops)
            return self._package_pose(target, stepped, step.moment_nm,
                                      self.tensions_for_moment(step.moment_nm), step, False,
                                      iteration, sides)
        return _State(stepped.theta, step.moment_nm, stepped)

    def _within_stops(self, theta: FloatArray, lowest_rad: float,
                      highest_rad: float) -> tuple[FloatArray, bool]:
        """A stepped theta (N,) clipped into the stops and made read-only, and whether the
        clip moved a joint; its lowest and highest angle are a cheap test of the usual case."""
        clipped = lowest_rad < self._lower_stop or highest_rad > self._upper_stop
        if clipped:
            theta = np.minimum(np.maximum(theta, self.model.lower_rad), self.model.upper_rad)
        theta.flags.writeable = False
        return theta, clipped

    def _met(self, eq_res: float, tgt_res: float, moment: float, new_moment: float,
             tolerance: float | None = None) -> bool:
        target_tolerance = self.target_tolerance if tolerance is None else tolerance
        equilibrium_tolerance = (self.equilibrium_tolerance_nm if tolerance is None
                                 else self.tracking_equilibrium_nm)
        if eq_res > equilibrium_tolerance:
            return False
        if tgt_res <= target_tolerance:
            return True
        # Unreachable: M pinned at its limit, or the target no longer responds to M.
        return abs(new_moment - moment) <= 1e-12

    def solve(
        self, target: Target, load: TipLoad = NO_LOAD,
        previous: InverseSolution | None = None, max_steps: int = 200,
    ) -> InverseSolution:
        """Robust solve by continuation in M from `previous` (or from M = 0, straight start).

        Each step moves M by at most MOMENT_TRUST_NM and re-solves the equilibrium exactly,
        so the arm follows one branch as a slow real actuation would. Raises ConvergenceError
        if the steps run out.
        """
        if previous is None:
            moment = 0.0
            theta = np.zeros(self.model.link_count)
        else:
            moment, theta = previous.moment_nm, previous.theta_rad
        geometry = self._equilibrium(theta, moment, load)
        trust = MOMENT_TRUST_NM
        step = self._bordered_step(target, geometry, moment, load, trust_nm=trust)
        for step_index in range(1, max_steps + 1):
            if self._met(0.0, step.target_residual, moment, step.moment_nm):
                return self._package(target, geometry, moment, step, True, step_index)
            candidate = self._equilibrium(geometry.theta, step.moment_nm, load)
            trial = self._bordered_step(target, candidate, step.moment_nm, load, trust_nm=trust)
            if trial.target_residual < step.target_residual:
                moment, geometry, step = step.moment_nm, candidate, trial
                trust = min(2.0 * trust, MOMENT_TRUST_NM)
                continue
            # The linear model over-promised (an extremum of the target along M, or a
            # joint meeting its stop): shrink the trust region; when it is exhausted the
            # current M is the nearest reachable solution.
            trust *= 0.25
            if trust < 1e-10:
                return self._package(target, geometry, moment, step, True, step_index)
            step = self._bordered_step(target, geometry, moment, load, trust_nm=trust)
        raise ConvergenceError("inverse statics did not converge", max_steps,
                               step.target_residual)

    def _equilibrium(self, theta: FloatArray, moment_nm: float, load: TipLoad) -> Geometry:
        """The equilibrium at M from theta, as the geometry of its (read-only) joint angles."""
        tensions = self.tensions_for_moment(moment_nm)
        equilibrium = solve_equilibrium(self.model, tensions, load, theta).theta_rad.copy()
        equilibrium.flags.writeable = False
        return self.model.geometry(equilibrium)

    def _package(
        self, target: Target, geometry: Geometry, moment_nm: float, step: _Step,
        converged: bool, iterations: int,
    ) -> InverseSolution:
        """The solution at (theta, M) = (geometry.theta, moment_nm), with the residuals of
        `step`'s evaluation there (or, for an unverified update, before its last step)."""
        if converged:
            evaluation = step.evaluation
            tip = TipPose(evaluation.tip.real, evaluation.tip.imag, evaluation.tip_angle_rad)
            error, sides = step.error, step.sides
        else:
            tip_point = complex(sum(geometry.link.tolist()))
            tip = TipPose(tip_point.real, tip_point.imag, geometry.tip_angle_rad)
            error = target_error(target, tip)
            sides = (self._no_stops if step.clear_of_stops
                     else sides_at_bounds(geometry.theta, self.model.lower_rad,
                                             self.model.upper_rad))
        reachable = max(map(abs, error.tolist())) <= self._reach_tolerance(error.size)
        return self._solution(geometry.theta, moment_nm, self.tensions_for_moment(moment_nm),
                              sides, tip, error, reachable,
                              complex(sum(geometry.half_angle.tolist())), converged, iterations,
                              step.equilibrium_residual_nm, geometry)

    def _package_pose(self, target: Target, pose: ScalarPose, moment_nm: float,
                      tensions: tuple[float, float], step: TrackingStep, converged: bool,
                      iterations: int, sides: np.ndarray) -> InverseSolution:
        """`_package` for the scalar path: the solution at (pose.theta, M), whose tensions
        are `tensions`; a tip-angle error is one float, so no array is measured here."""
        tip_point = pose.tip
        error_rad = pose.tip_angle_rad - target.value[0]
        return self._solution(pose.theta, moment_nm, tensions, sides,
                              tip_pose_of(tip_point.real, tip_point.imag, pose.tip_angle_rad),
                              np.array((error_rad,)), abs(error_rad) <= self._reach_tolerance(1),
                              pose.half_sum, converged, iterations,
                              step.equilibrium_residual_nm, pose)

    def _solution(self, theta: FloatArray, moment_nm: float, tensions: tuple[float, float],
                  sides: np.ndarray, tip: TipPose, error: FloatArray, reachable: bool,
                  half_sum: complex, converged: bool, iterations: int, residual_nm: float,
                  cache: Geometry | ScalarPose) -> InverseSolution:
        """The solution at (theta, M) with tensions (T1, T2) = `tensions_for_moment(M)`;
        `half_sum` is sum exp(i theta/2), for the wire lengths."""
        # On floats, one array per output: on a pair, numpy arithmetic costs more than it does.
        tension1, tension2 = tensions
        change1, change2 = wire_length_change_from_half_sum(half_sum, theta.size, self.arm)
        # `pulley_reel_in_m` per wire on floats, the wire compliance read once (a property)
        compliance = self._wire_compliance_m_per_n
        reel_in1 = tension1 * compliance - change1
        reel_in2 = tension2 * compliance - change2
        radius = self._pulley_radius_m
        return solution_of(
            moment_nm=moment_nm, tension_n=np.array(tensions), theta_rad=theta,
            stop_side=sides, tip=tip, target_error=error, reachable=reachable,
            converged=converged, iterations=iterations, equilibrium_residual_nm=residual_nm,
            wire_length_change_m=np.array((change1, change2)),
            pulley_reel_in_m=np.array((reel_in1, reel_in2)),
            pulley_angle_rad=np.array((reel_in1 / radius, reel_in2 / radius)), geometry=cache)

    def _reach_tolerance(self, target_size: int) -> float:
        # A least-squares position target is met when within a tenth of a millimetre.
        return 1e-4 if target_size == 2 else max(10.0 * self.target_tolerance, 1e-6)
