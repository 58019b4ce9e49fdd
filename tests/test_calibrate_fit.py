"""The statics fit on synthetic data: exact without noise, within its stated std with noise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.calibration.fit import NAMES, StaticsFit, _Predictor, fit_statics
from controller.calibration.points import CalibrationSample, FitPoints, fit_points
from controller.calibration.result import FitRefusedError, check_fit
from tests.loop_support import ARM

TRUE = {"joint_stiffness_nm_per_rad": 0.1046, "wire_spacing_m": 0.01044,
        "vertebra_mass_kg": 0.00294, "wire_compliance_m_per_n": 3.27e-5,
        "routing_friction_exponent": 0.0785, "reel_in_offset1_m": 0.0015,
        "reel_in_offset2_m": 0.0012, "loadcell_offset_difference_n": 0.05}


def _x(values: dict[str, float]) -> np.ndarray:
    logged = {"joint_stiffness_nm_per_rad", "wire_spacing_m", "vertebra_mass_kg",
              "wire_compliance_m_per_n"}
    return np.array([math.log(values[n]) if n in logged else values[n] for n in NAMES])


def _synthetic(noise_n: float = 0.0, noise_m: float = 0.0, seed: int = 0) -> list[FitPoints]:
    """An equal sweep (1-8 N) and a differential loop (-5..7 N at 5.5 N mean) as the fit's
    measurement model predicts them at TRUE, plus white noise on tensions and reel-ins."""
    rng = np.random.default_rng(seed)
    common = np.concatenate([np.linspace(2, 8, 12), np.linspace(8, 1, 14), np.linspace(1, 5, 8)])
    equal_t = np.column_stack([common, common])
    equal_dir = np.repeat(np.sign(np.gradient(common))[:, None], 2, axis=1)
    difference = np.concatenate([np.linspace(0, 7, 20), np.linspace(7, -5, 34),
                                 np.linspace(-5, 0, 14)])
    diff_t = np.column_stack([5.5 + difference / 2, 5.5 - difference / 2])
    up = np.sign(np.gradient(difference))
    diff_dir = np.column_stack([up, -up])
    points = []
    for name, tension, direction, common_only in (("equal", equal_t, equal_dir, True),
                                                  ("differential", diff_t, diff_dir, False)):
        bare = FitPoints(name, np.arange(len(tension), dtype=float), tension,
                         np.zeros_like(tension), direction, max(noise_n, 1e-3),
                         max(noise_m, 1e-6), common_only)
        predictor = _Predictor(ARM, [bare])
        x = _x(TRUE)
        reel_in = predictor.predict(x, predictor.path_change(x))
        points.append(dataclasses.replace(
            bare, tension_n=tension + noise_n * rng.standard_normal(tension.shape),
            reel_in_m=reel_in + noise_m * rng.standard_normal(reel_in.shape)))
    return points


def test_noise_free_synthetic_data_gives_the_parameters_back_exactly() -> None:
    fit = fit_statics(ARM, _synthetic(), compliance_start_m_per_n=3e-5)
    assert fit.converged
    for name in ("joint_stiffness_nm_per_rad", "wire_spacing_m", "vertebra_mass_kg",
                 "wire_compliance_m_per_n", "routing_friction_exponent"):
        assert fit.value(name) == pytest.approx(TRUE[name], rel=1e-5), name
    assert fit.residual_rms_m < 1e-9 < fit.residual_rms_before_m


@pytest.fixture(scope="module")
def noisy_fit() -> StaticsFit:
    """One fit of noisy synthetic data (a few seconds), read by the two tests below."""
    return fit_statics(ARM, _synthetic(noise_n=0.003, noise_m=1e-6, seed=3),
                       compliance_start_m_per_n=3e-5)


def test_noisy_data_lands_within_four_of_its_own_std_and_the_stated_tolerances(
        noisy_fit: StaticsFit) -> None:
    fit = noisy_fit
    tolerances = {"joint_stiffness_nm_per_rad": 0.03, "wire_spacing_m": 0.03,
                  "vertebra_mass_kg": 0.10, "wire_compliance_m_per_n": 0.03}
    for name, tolerance in tolerances.items():
        value = fit.values[name]
        assert abs(value.value - TRUE[name]) <= 4.0 * value.std, name
        assert value.value == pytest.approx(TRUE[name], rel=tolerance), name
    friction = fit.values["routing_friction_exponent"]
    assert abs(friction.value - TRUE["routing_friction_exponent"]) <= 4.0 * friction.std
    check_fit(fit)  # a good fit is accepted


def test_a_too_uncertain_parameter_is_refused_by_name(noisy_fit: StaticsFit) -> None:
    fit = noisy_fit  # any converged fit: the test makes one parameter vague
    spacing = fit.values["wire_spacing_m"]
    vague = dataclasses.replace(fit, values={**fit.values, "wire_spacing_m": dataclasses.replace(
        spacing, std=0.5 * spacing.value)})
    with pytest.raises(FitRefusedError, match="wire_spacing_m"):
        check_fit(vague)
    with pytest.raises(FitRefusedError, match="did not converge"):
        check_fit(dataclasses.replace(fit, converged=False))


def test_fit_points_average_blocks_and_drop_the_travel_after_a_turn() -> None:
    samples = []
    for i in range(200):  # wire 1 reels in for 100 cycles, then pays out
        pulley = 0.001 * (i if i < 100 else 200 - i)  # 10 um of wire per cycle
        samples.append(CalibrationSample(i * 0.002, "differential", 0 if i < 100 else 1,
                                         (5.0 + pulley, 5.0 - pulley), (pulley, -pulley)))
    points = fit_points(samples, "differential", 0.01, block=10, settle_m=2e-4)
    assert points.count == 20 - 2 - 2  # two blocks after the start, two after the turn
    assert set(points.direction[:, 0].tolist()) == {1.0, -1.0}
    assert np.all(points.direction[:, 0] == -points.direction[:, 1])
    assert points.reel_in_m[0, 0] == pytest.approx(0.001 * 0.01 * 24.5)  # cycles 20-29
