"""The robot's pose error as a random and a systematic part (solver.robot_error)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.calibrate import SolveOptions, calibrate
from solver.refine import refine, se3_exp_many
from solver.robot_error import absorb_systematic, adjoint, field_rms, position_field_basis
from solver.synthetic import realistic_scene
from solver.transforms import se3_exp, transform_error


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    F = se3_exp_many(np.hstack([rng.normal(scale=0.6, size=(n, 3)),
                                rng.normal(scale=0.3, size=(n, 3))]))
    F[:, :3, 3] += [0.4, 0.0, 0.3]
    return F


def _inputs(scene):
    pr = scene.problem
    return (pr.setup, [s.T_base_flange for s in pr.samples],
            [s.detection.points_target_m for s in pr.samples],
            [s.detection.corners_px for s in pr.samples], pr.intrinsics)


def test_the_field_is_a_base_frame_twist_linear_in_the_flange_position():
    F = _poses(7, 0)
    field = position_field_basis(F)
    beta = np.random.default_rng(1).normal(scale=1e-6, size=field.basis.shape[2])
    A = beta.reshape(6, 3)
    for Fi, Bi in zip(F, field.basis, strict=True):
        u = (Fi[:3, 3] - field.centre_m) / field.spread_m
        expected = se3_exp(A @ u) @ Fi
        np.testing.assert_allclose(Fi @ se3_exp(Bi @ beta), expected, atol=1e-11)


def test_the_field_in_the_base_frame_averages_to_zero_over_the_samples():
    """Its constant part, which X and Y absorb exactly, is left out."""
    F = _poses(9, 2)
    field = position_field_basis(F)
    base = np.array([adjoint(Fi) @ Bi for Fi, Bi in zip(F, field.basis, strict=True)])
    np.testing.assert_allclose(base.sum(axis=0), 0.0, atol=1e-12)
    assert np.count_nonzero(field.rotational) == 9


def test_absorbing_no_systematic_error_keeps_the_transforms():
    scene = realistic_scene("eye_to_hand", 8, np.random.default_rng(3))
    setup, F, pts, _, intr = _inputs(scene)
    X, Y = absorb_systematic(setup, F, pts, intr, scene.X_true, scene.Y_true,
                             np.zeros((len(F), 6)))
    assert X is scene.X_true and Y is scene.Y_true


@pytest.mark.parametrize("setup", ["eye_to_hand", "eye_in_hand"])
def test_a_constant_flange_twist_is_handed_to_the_transforms_exactly(setup):
    scene = realistic_scene(setup, 8, np.random.default_rng(4))
    _, F, pts, _, intr = _inputs(scene)
    twist = np.array([2e-3, -1e-3, 1.5e-3, 1e-3, 2e-3, -1e-3])
    X, Y = absorb_systematic(setup, F, pts, intr, scene.X_true, scene.Y_true,
                             np.tile(twist, (len(F), 1)))
    if setup == "eye_to_hand":  # F exp(s) Y = F (exp(s) Y)
        X_want, Y_want = scene.X_true, se3_exp(twist) @ scene.Y_true
    else:  # (F exp(s))^-1 = exp(-s) F^-1, and X^-1 exp(-s) = (exp(s) X)^-1
        X_want, Y_want = se3_exp(twist) @ scene.X_true, scene.Y_true
    for got, want in ((X, X_want), (Y, Y_want)):
        rot_deg, trans_m = transform_error(got, want)
        assert rot_deg < 1e-6 and trans_m < 1e-8


def test_a_random_robot_error_gives_a_systematic_part_smaller_than_the_random_one():
    scene = realistic_scene("eye_in_hand", 20, np.random.default_rng(5),
                            systematic_fraction=0.0)
    setup, F, pts, uv, intr = _inputs(scene)
    field = position_field_basis(F)
    fit = refine(setup, F, pts, uv, intr, scene.X_true, scene.Y_true,
                 systematic_basis=field.basis, systematic_rot=field.rotational)
    rot, trans = field_rms(fit.systematic)
    assert trans < 0.5 * np.sqrt(3) * fit.noise.sigma_robot_trans_m
    assert rot < 0.5 * np.sqrt(3) * fit.noise.sigma_robot_rot_rad


def test_a_robot_error_that_grows_across_the_workspace_is_found_systematic():
    """Reported poses off by a base-frame twist linear in the position (0.5 mm
    across the spread), with a tenth of that as random error."""
    rng = np.random.default_rng(6)
    scene = realistic_scene("eye_to_hand", 16, rng, robot_rot_noise_rad=0.0,
                            robot_trans_noise_m=0.0, systematic_fraction=0.0)
    setup, F_true, pts, uv, intr = _inputs(scene)
    field = position_field_basis(F_true)
    beta = np.zeros(18)
    beta[9:] = rng.normal(scale=0.5e-3, size=9)
    noise = np.hstack([rng.normal(scale=5e-6, size=(16, 3)), rng.normal(scale=5e-5, size=(16, 3))])
    F = [Ft @ se3_exp(-(Bi @ beta) - e) for Ft, Bi, e in zip(F_true, field.basis, noise,
                                                             strict=True)]
    basis = position_field_basis(F)
    fit = refine(setup, F, pts, uv, intr, scene.X_true, scene.Y_true,
                 systematic_basis=basis.basis, systematic_rot=basis.rotational)
    _, trans = field_rms(fit.systematic)
    assert trans > 3 * np.sqrt(3) * fit.noise.sigma_robot_trans_m


def test_the_field_solve_reports_its_systematic_part_in_the_noise_figures():
    scene = realistic_scene("eye_to_hand", 12, np.random.default_rng(7))
    result = calibrate(scene.problem, SolveOptions(robot_error="field"))
    assert result.noise["robot_systematic_translation_mm"] >= 0.0
    assert "robot_prior_factor" not in result.noise
