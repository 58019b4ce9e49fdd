"""The plant's scalar O(N) equilibrium solve against the dense projected Newton it replaced
(`CoupledArm.solve_reference`), on states with stops, slack and broken wires, friction and
tip loads, cold and warm started."""

from __future__ import annotations

import numpy as np
import pytest

from controller.statics import NO_LOAD, TipLoad
from sim.config import TRUTH_ARM
from sim.equilibrium import CoupledArm, Equilibrium, wire_stiffness_n_per_m

K = wire_stiffness_n_per_m(TRUTH_ARM, 2e-5)
N = TRUTH_ARM.link_count
STOP = TRUTH_ARM.joint_stop_rad
# (name, wire stiffness, slack, reel-in, friction ratio, tip load)
STATES = [
    ("both taut, friction", (K, K), (5e-4, 2e-4), (0.003, 0.0), (0.93, 1.07), NO_LOAD),
    ("stops engaged", (K, K), (0.0, 0.0), (0.01, -0.008), (1.0, 1.0), NO_LOAD),
    ("stops, friction, load", (K, K), (0.0, 0.0), (0.008, -0.006), (0.95, 1.05),
     TipLoad(0.05, -0.2, 0.001)),
    ("wire 2 slack", (K, K), (0.0, 0.05), (0.002, 0.0), (1.0, 1.0), NO_LOAD),
    ("both slack: gravity", (K, K), (0.0, 0.0), (-0.01, -0.01), (1.0, 1.0), NO_LOAD),
    ("tip load, friction", (K, K), (1e-4, 1e-4), (0.002, 0.001), (1.08, 0.92),
     TipLoad(-0.1, -0.3, -0.002)),
    ("wire 1 broken", (0.0, K), (0.0, 0.0), (0.004, 0.002), (1.0, 0.95), TipLoad(fey_n=-0.1)),
]


def _arm(stiffness: tuple[float, float], slack: tuple[float, float]) -> CoupledArm:
    return CoupledArm(TRUTH_ARM, np.array(stiffness), np.array(slack))


def _assert_same(got: Equilibrium, expected: Equilibrium) -> None:
    assert got.converged and expected.converged
    np.testing.assert_allclose(got.theta_rad, expected.theta_rad, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(got.spring_tension_n, expected.spring_tension_n, atol=1e-6)
    np.testing.assert_allclose(got.arm_tension_n, expected.arm_tension_n, atol=1e-6)
    np.testing.assert_allclose(got.stretch_m, expected.stretch_m, atol=1e-12)
    assert got.residual_nm <= 1e-10
    assert got.tip.angle_rad == pytest.approx(expected.tip.angle_rad, abs=1e-9)
    assert got.tip.x_m == pytest.approx(expected.tip.x_m, abs=1e-10)
    assert got.tip.y_m == pytest.approx(expected.tip.y_m, abs=1e-10)


@pytest.mark.parametrize(("name", "stiffness", "slack", "reel_in", "ratio", "load"), STATES,
                         ids=[state[0] for state in STATES])
def test_scalar_solve_matches_the_dense_reference_from_cold_and_warm_starts(
        name, stiffness, slack, reel_in, ratio, load):
    arm = _arm(stiffness, slack)
    rng = np.random.default_rng(len(name))
    # Far from the equilibrium the Hessian may be indefinite (a straight arm with the
    # pulleys far in: hundreds of newtons soften the chord joints) and the kernel hands
    # over to the reference; either way the answer must be the reference's.
    for start in (np.zeros(N), rng.uniform(-0.05, 0.05, N), np.full(N, STOP)):
        expected = arm.solve_reference(np.array(reel_in), np.array(ratio), load, start)
        _assert_same(arm.solve(reel_in, ratio, load, start), expected)
    handed_over = arm.reference_solves
    near = np.clip(expected.theta_rad + rng.uniform(-2e-3, 2e-3, N), -STOP, STOP)
    _assert_same(arm.solve(reel_in, ratio, load, near),
                 arm.solve_reference(reel_in, ratio, load, near))
    assert arm.reference_solves == handed_over  # near the equilibrium: the kernel alone


def test_the_states_cover_stops_slack_and_broken_wires():
    """The table above is only worth its name if the states really are what they say."""
    solved = {name: _arm(k, slack).solve(reel, ratio, load, np.zeros(N))
              for name, k, slack, reel, ratio, load in STATES}
    assert np.sum(np.abs(solved["stops engaged"].theta_rad) >= STOP - 1e-12) >= 2
    assert np.sum(np.abs(solved["stops, friction, load"].theta_rad) >= STOP - 1e-12) >= 1
    assert solved["wire 2 slack"].stretch_m[1] < 0.0 < solved["wire 2 slack"].stretch_m[0]
    assert np.all(solved["both slack: gravity"].spring_tension_n == 0.0)
    assert solved["wire 1 broken"].spring_tension_n[0] == 0.0
    assert solved["wire 1 broken"].stretch_m[0] > 0.0  # stretched, but carries nothing
    taut = solved["tip load, friction"]
    np.testing.assert_allclose(taut.arm_tension_n, np.array([1.08, 0.92]) * taut.spring_tension_n)


def test_a_warm_started_trajectory_follows_the_reference_tick_by_tick():
    """Plant-like stepping: the pulleys sweep (with a reversal), friction turns round and a
    tip load comes on; the kernel extrapolates its starts, the reference starts from its
    own previous shape, and both stay on the same equilibria."""
    arm = _arm((K, K), (3e-4, 2e-4))
    got = expected = arm.solve((0.0, 0.0), (1.0, 1.0), NO_LOAD, np.zeros(N))
    iterations = [0, 0]  # kernel, reference
    for tick in range(1, 301):
        t_s = 1e-3 * tick
        reel_in = (0.004 * np.sin(8.0 * t_s), -0.002 * np.sin(8.0 * t_s))
        ratio = (0.93, 1.07) if np.cos(8.0 * t_s) > 0.0 else (1.07, 0.93)
        load = TipLoad(fey_n=-0.2) if t_s > 0.15 else NO_LOAD
        got = arm.solve(reel_in, ratio, load, got.theta_rad)
        expected = arm.solve_reference(reel_in, ratio, load, expected.theta_rad)
        _assert_same(got, expected)
        iterations[0] += got.iterations
        iterations[1] += expected.iterations
    assert arm.reference_solves == 0
    # An exact Newton step from an extrapolated start: mostly one iteration a tick, where
    # the reference from the previous shape takes two.
    assert iterations[0] < 0.6 * iterations[1]


def test_an_unchanged_problem_returns_the_previous_equilibrium_as_a_resolve_would():
    arm = _arm((K, K), (5e-4, 2e-4))
    first = arm.solve((0.003, 0.001), (0.95, 1.05), NO_LOAD, np.zeros(N))
    again = arm.solve((0.003, 0.001), (0.95, 1.05), NO_LOAD, first.theta_rad)
    resolved = arm.solve_reference((0.003, 0.001), (0.95, 1.05), NO_LOAD, first.theta_rad)
    assert arm.skipped_solves == 1 and again.iterations == resolved.iterations == 0
    np.testing.assert_array_equal(again.theta_rad, first.theta_rad)
    _assert_same(again, resolved)
    moved = arm.solve((0.003 + 1e-7, 0.001), (0.95, 1.05), NO_LOAD, again.theta_rad)
    assert arm.skipped_solves == 1 and moved.iterations >= 1  # any change is solved again


def test_a_hessian_that_is_not_positive_definite_goes_to_the_reference():
    """A tip force pushing the slack arm back along itself buckles it: the Newton matrix
    must be shifted, which the scalar step leaves to the dense reference."""
    arm = _arm((K, K), (0.0, 0.0))
    load = TipLoad(fex_n=-1.0)
    start = np.full(N, 0.01)
    got = arm.solve((-0.01, -0.01), (1.0, 1.0), load, start)
    assert arm.reference_solves == 1
    expected = arm.solve_reference((-0.01, -0.01), (1.0, 1.0), load, start)
    np.testing.assert_array_equal(got.theta_rad, expected.theta_rad)
    assert got.converged and abs(got.tip.angle_rad) > 0.1  # it really buckled


def test_results_are_read_only_so_snapshots_may_share_them():
    equilibrium = _arm((K, K), (0.0, 0.0)).solve((0.002, 0.0), (1.0, 1.0), NO_LOAD,
                                                 np.zeros(N))
    with pytest.raises(ValueError, match="read-only"):
        equilibrium.theta_rad[0] = 1.0
