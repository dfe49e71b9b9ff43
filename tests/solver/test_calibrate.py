"""The calibration pipeline end to end on synthetic data (solver.calibrate and helpers)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from solver.calibrate import (
    ISO9283_RP_PER_SIGMA,
    PRIOR_FACTORS,
    SolveOptions,
    allowed_prior_factors,
    calibrate,
    choose_prior_factor,
)
from solver.crossval import fold_assignment, holdout_reprojection
from solver.outliers import robust_linear, worst_outlier
from solver.problem import CalibrationError, Detection, mount_motion, unknown_names
from solver.refine import NoiseModel
from solver.synthetic import make_scene, realistic_scene
from solver.transforms import (
    invert_transform,
    make_transform,
    rotvec_to_matrix,
    se3_exp,
    transform_error,
)
from solver.uncertainty import pose_covariance_in_parent, pose_sigma

SETUPS = ["eye_to_hand", "eye_in_hand"]


ALWAYS_CHOOSE = {"prior_choice_min_robot_noise_mm": 0.0, "prior_choice_min_robot_noise_deg": 0.0}
"""Options that let held-out views choose the robot prior at any estimated noise."""


def _clean(setup, n=10, seed=0):
    return realistic_scene(setup, n, np.random.default_rng(seed), pixel_noise_px=0.0,
                           robot_rot_noise_rad=0.0, robot_trans_noise_m=0.0)


def _truth_C(scene, i):
    F = scene.T_base_flange_true[i]
    return invert_transform(scene.X_true) @ mount_motion(scene.problem.setup, F) @ scene.Y_true


@pytest.mark.parametrize("setup", SETUPS)
def test_noise_free_calibration_recovers_truth(setup):
    scene = _clean(setup)
    res = calibrate(scene.problem)
    np.testing.assert_allclose(res.X, scene.X_true, atol=1e-6)
    np.testing.assert_allclose(res.Y, scene.Y_true, atol=1e-6)
    assert res.samples_rejected == [] and res.samples_used == list(range(10))


@pytest.mark.parametrize("setup", SETUPS)
def test_realistic_noise_errors_stay_within_four_predicted_sigmas(setup):
    for seed in range(4):
        scene = realistic_scene(setup, 15, np.random.default_rng(20 + seed))
        res = calibrate(scene.problem)
        u = res.uncertainty
        ex, ey = transform_error(res.X, scene.X_true), transform_error(res.Y, scene.Y_true)
        assert ex[0] <= 4 * u.rotation_deg_1sigma and ex[1] <= 4 * u.translation_mm_1sigma
        assert ey[0] <= 4 * u.rotation_deg_1sigma_target
        assert ey[1] <= 4 * u.translation_mm_1sigma_target


def test_estimated_noise_scales_are_reported_in_user_units():
    scene = realistic_scene("eye_to_hand", 20, np.random.default_rng(1), pixel_noise_px=0.25)
    noise = calibrate(scene.problem, SolveOptions(robot_prior="estimated")).noise
    assert noise["pixel_px"] == pytest.approx(0.25, rel=0.15)
    assert 0.005 < noise["robot_rotation_deg"] < 0.05
    assert 0.05 < noise["robot_translation_mm"] < 0.5


@pytest.mark.parametrize("setup", SETUPS)
def test_a_stale_frame_is_rejected_with_a_reason_and_the_rest_solve(setup):
    scene = realistic_scene(setup, 15, np.random.default_rng(2))
    samples = scene.problem.samples
    samples[4].detection = samples[3].detection
    res = calibrate(scene.problem)
    assert [r.index for r in res.samples_rejected] == [4]
    assert "sigma above the median" in res.samples_rejected[0].reason
    assert 4 not in res.samples_used
    deg, mm = transform_error(res.X, scene.X_true)
    assert deg < 0.1 and mm < 1.0
    shown = {q.index: q for q in res.per_sample}
    assert shown[4].reprojection_rms_px > 5 * shown[3].reprojection_rms_px


def _six_with_sample_4_stale(setup, seed):
    scene = realistic_scene(setup, 6, np.random.default_rng(seed))
    samples = scene.problem.samples
    samples[4].detection = samples[3].detection
    return scene, calibrate(scene.problem)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("seed", [0, 4])
def test_a_stale_frame_among_six_samples_is_rejected_and_does_not_drag_the_solve(setup, seed):
    scene, res = _six_with_sample_4_stale(setup, seed)
    assert [r.index for r in res.samples_rejected] == [4]
    deg, mm = transform_error(res.X, scene.X_true)
    assert deg < 0.2 and mm < 1.0


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("seed", [101, 102])
def test_every_sample_is_used_or_rejected_with_a_reason_when_one_is_held_aside(setup, seed):
    _, res = _six_with_sample_4_stale(setup, seed)
    assert res.samples_used == [0, 1, 2, 3, 5]
    assert [r.index for r in res.samples_rejected] == [4]


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("seed", [102, 104])
def test_three_stale_frames_among_fifteen_are_all_rejected(setup, seed):
    scene = realistic_scene(setup, 15, np.random.default_rng(seed))
    samples = scene.problem.samples
    for i in (1, 3, 5):
        samples[i].detection = samples[i - 1].detection
    res = calibrate(scene.problem)
    assert {1, 3, 5} <= {r.index for r in res.samples_rejected}
    deg, mm = transform_error(res.X, scene.X_true)
    assert deg < 0.2 and mm < 1.5


@pytest.mark.parametrize("setup", SETUPS)
def test_a_sample_whose_robot_had_not_settled_is_rejected(setup):
    scene = realistic_scene(setup, 15, np.random.default_rng(2))
    moved = scene.problem.samples[6]
    moved.T_base_flange = moved.T_base_flange @ se3_exp([0.0, 0.0, 0.0, 3e-3, 0.0, 0.0])
    res = calibrate(scene.problem)
    assert [r.index for r in res.samples_rejected] == [6]
    deg, mm = transform_error(res.X, scene.X_true)
    assert deg < 0.1 and mm < 0.5


def test_robust_start_ignores_a_grossly_wrong_target_pose():
    scene = _clean("eye_to_hand", n=12, seed=3)
    cams = [_truth_C(scene, i) for i in range(12)]
    cams[5] = cams[5] @ se3_exp([0.5, 0.2, -0.3, 0.1, 0.05, 0.2])
    start = robust_linear(scene.problem.motions(), cams)
    assert not start.inliers[5] and start.inliers.sum() == 11
    assert transform_error(start.solution.X, scene.X_true)[1] < 1e-6


def test_too_few_samples_raise_a_calibration_error():
    scene = _clean("eye_in_hand", n=5)
    for s in scene.problem.samples[2:]:
        s.detection = None
    with pytest.raises(CalibrationError, match="at least 3 usable samples"):
        calibrate(scene.problem)


def test_samples_without_a_detection_are_rejected_with_the_reason():
    scene = _clean("eye_to_hand", n=8)
    scene.problem.samples[2].detection = None
    scene.problem.samples[6].detection = Detection(np.zeros((3, 2)), np.zeros((3, 3)))
    res = calibrate(scene.problem)
    reasons = {r.index: r.reason for r in res.samples_rejected}
    assert reasons[2] == "target not found in the image"
    assert "only 3 target points" in reasons[6]


def _single_axis_scene(setup, axis_angles):
    scene = _clean(setup, n=1)
    F0 = scene.T_base_flange_true[0]
    flanges = [F0 @ make_transform(rotvec_to_matrix(a), [0.01 * k, 0.0, 0.0])
               for k, a in enumerate(axis_angles)]
    return make_scene(setup, scene.problem.intrinsics, scene.problem.target, scene.X_true,
                      scene.Y_true, flanges, rng=np.random.default_rng(0))


@pytest.mark.parametrize("setup", SETUPS)
def test_rotations_about_parallel_axes_raise_a_calibration_error(setup):
    angles = [[0.0, 0.0, 0.1 * k] for k in range(6)]
    scene = _single_axis_scene(setup, angles)
    with pytest.raises(CalibrationError, match="parallel axes"):
        calibrate(scene.problem)


def test_no_rotation_at_all_raises_a_calibration_error():
    scene = _single_axis_scene("eye_to_hand", [[0.0, 0.0, 0.0]] * 5)
    with pytest.raises(CalibrationError, match="barely changes"):
        calibrate(scene.problem)


@pytest.mark.parametrize("setup", SETUPS)
def test_result_json_has_the_keys_of_the_spec(setup):
    res = calibrate(realistic_scene(setup, 8, np.random.default_rng(4)).problem)
    out = res.to_json_dict()
    x_name, y_name = unknown_names(setup)
    for key in ("setup", x_name, y_name, "camera", "samples_used", "samples_rejected",
                "residuals", "uncertainty"):
        assert key in out
    assert set(out["camera"]) >= {"K", "dist", "width", "height"}
    assert set(out["residuals"]) == {"reprojection_rms_px", "rotation_rms_deg",
                                     "translation_rms_mm"}
    assert {"rotation_deg_1sigma", "translation_mm_1sigma"} <= set(out["uncertainty"])
    assert np.asarray(out[x_name]).shape == (4, 4)
    assert all(np.isfinite(v) for v in out["uncertainty"].values() if not isinstance(v, dict))


def test_samples_with_only_a_target_pose_still_solve():
    scene = _clean("eye_in_hand", n=8, seed=5)
    for i, s in enumerate(scene.problem.samples):
        s.T_camera_target = _truth_C(scene, i)
        s.detection = None
    res = calibrate(scene.problem)
    assert transform_error(res.X, scene.X_true)[1] < 1e-6


def test_linear_only_solve_names_its_method_and_reports_an_uncertainty():
    scene = realistic_scene("eye_to_hand", 10, np.random.default_rng(6))
    res = calibrate(scene.problem, SolveOptions(refine=False))
    assert res.method == "dual_quaternion"
    assert 0 < res.uncertainty.translation_mm_1sigma < 10


def test_per_sample_quality_reports_the_chain_residual_of_each_sample():
    scene = realistic_scene("eye_in_hand", 10, np.random.default_rng(7))
    res = calibrate(scene.problem)
    assert [q.index for q in res.per_sample] == list(range(10))
    rms = np.sqrt(np.mean([q.translation_mm**2 for q in res.per_sample]))
    assert rms == pytest.approx(res.residuals.translation_rms_mm)
    assert all(0 < q.reprojection_rms_px < 5 for q in res.per_sample)


@pytest.mark.parametrize("seed", [8, 12])
def test_a_weaker_robot_prior_rejects_no_sample_the_estimated_noise_accepts(seed):
    scene = realistic_scene("eye_in_hand", 10, np.random.default_rng(seed))
    accepted = calibrate(scene.problem, SolveOptions(robot_prior="estimated"))
    res = calibrate(scene.problem, SolveOptions(**ALWAYS_CHOOSE))
    assert accepted.samples_rejected == []
    assert res.noise["robot_prior_factor"] < 1.0
    assert res.samples_rejected == []


@pytest.mark.parametrize("setup", SETUPS)
def test_few_samples_with_plausible_robot_noise_keep_the_estimated_noise(setup):
    problem = realistic_scene(setup, 8, np.random.default_rng(30)).problem
    res = calibrate(problem, SolveOptions(refine_intrinsics=False))
    estimated = calibrate(problem, SolveOptions(refine_intrinsics=False, robot_prior="estimated"))
    assert res.noise["robot_translation_mm"] < 1.0 and res.noise["robot_rotation_deg"] < 0.1
    assert res.noise["robot_prior_factor"] == 1.0
    assert not any(k.startswith("cv_rms_px_prior_") for k in res.noise)
    np.testing.assert_allclose(res.X, estimated.X)


def test_few_samples_with_implausibly_large_robot_noise_ask_held_out_views():
    problem = realistic_scene("eye_in_hand", 8, np.random.default_rng(31),
                              robot_rot_noise_rad=np.radians(0.3),
                              robot_trans_noise_m=3e-3).problem
    res = calibrate(problem, SolveOptions(refine_intrinsics=False))
    assert res.noise["robot_translation_mm"] > 1.0
    assert "cv_rms_px_prior_0" in res.noise


def test_prior_factor_stays_at_the_estimated_noise_without_clear_evidence():
    base = np.random.default_rng(0).uniform(0.5, 1.5, size=12)
    wobble = np.where(np.arange(12) % 2 == 0, 1.05, 0.95)
    per_view = {1.0: base, 0.1: base * wobble, 0.0: base * 1.05}
    assert choose_prior_factor(per_view) == 1.0


def test_prior_factor_drops_when_a_weaker_prior_predicts_clearly_better():
    rng = np.random.default_rng(1)
    base = rng.uniform(0.5, 1.5, size=12)
    exact = base * 0.5 * rng.uniform(0.97, 1.03, 12)
    per_view = {1.0: base, 0.3: base * 0.9, 0.0: exact}
    assert choose_prior_factor(per_view) == 0.0
    per_view[0.3] = exact * np.where(np.arange(12) % 2 == 0, 1.05, 0.95)
    assert choose_prior_factor(per_view) == 0.3


def test_prior_factor_ignores_a_fit_that_wins_on_large_errors_but_ruins_small_ones():
    ref = np.array([10.0, 8.0, 0.2, 3.0, 6.0, 5.0])
    fluke = ref * np.array([0.5, 0.37, 13.1, 1.01, 0.82, 0.94])
    per_view = {1.0: ref, 0.0: fluke}
    paired = ref - fluke
    assert paired.mean() / (paired.std(ddof=1) / np.sqrt(6)) > 1.0
    assert choose_prior_factor(per_view) == 1.0


def test_prior_change_statistic_weighs_the_move_by_the_covariance_difference():
    from types import SimpleNamespace

    from solver.calibrate import prior_change_statistic

    estimated = SimpleNamespace(X=np.eye(4), Y=np.eye(4), covariance=np.diag(np.full(12, 1e-6)))
    cov = np.diag(np.r_[np.full(6, 2e-6), np.full(6, 5e-6)])
    weaker = SimpleNamespace(X=se3_exp([0.002, 0, 0, 0, 0, 0]), Y=se3_exp([0, 0, 0, 0, 0, 0.004]),
                             covariance=cov)
    statistic, dof = prior_change_statistic(estimated, weaker)
    assert dof == 12
    assert statistic == pytest.approx(0.002**2 / 1e-6 + 0.004**2 / 4e-6)


def test_prior_change_statistic_has_no_degrees_of_freedom_without_a_finite_covariance():
    from types import SimpleNamespace

    from solver.calibrate import prior_change_statistic

    estimated = SimpleNamespace(X=np.eye(4), Y=np.eye(4), covariance=np.diag(np.full(12, 1e-6)))
    weaker = SimpleNamespace(X=se3_exp([0.002, 0, 0, 0, 0, 0]), Y=np.eye(4),
                             covariance=np.full((12, 12), np.inf))
    assert prior_change_statistic(estimated, weaker) == (0.0, 0)


def _noisy_robot_scene(setup, seed, systematic_fraction):
    return realistic_scene(setup, 16, np.random.default_rng(seed),
                           systematic_fraction=systematic_fraction,
                           robot_rot_noise_rad=np.radians(0.05), robot_trans_noise_m=0.5e-3)


def test_k_fold_choice_of_a_weaker_prior_is_undone_when_the_estimate_moves_by_chance():
    from solver.calibrate import PRIOR_TEST_LEVEL

    problem = _noisy_robot_scene("eye_in_hand", 21, 0.0).problem
    res = calibrate(problem, SolveOptions(refine_intrinsics=False))
    estimated = calibrate(problem, SolveOptions(refine_intrinsics=False, robot_prior="estimated"))
    assert res.noise["cv_rms_px_prior_1"] > min(
        v for k, v in res.noise.items() if k.startswith("cv_rms_px_prior_"))
    assert res.noise["robot_prior_factor"] == 1.0
    assert res.noise["robot_prior_specification_p"] > PRIOR_TEST_LEVEL
    np.testing.assert_allclose(res.X, estimated.X)


def test_k_fold_choice_of_a_weaker_prior_stands_when_the_estimate_moves_beyond_chance():
    from solver.calibrate import PRIOR_TEST_LEVEL

    res = calibrate(_noisy_robot_scene("eye_in_hand", 20, 1.0).problem,
                    SolveOptions(refine_intrinsics=False))
    assert res.noise["robot_prior_factor"] < 1.0
    assert res.noise["robot_prior_specification_p"] < PRIOR_TEST_LEVEL


def test_every_prior_factor_is_tried_without_a_declared_repeatability():
    estimated = NoiseModel(0.1, 1e-4, 1e-5)
    assert allowed_prior_factors(estimated, 0.0) == PRIOR_FACTORS


def test_prior_factors_below_the_arms_repeatability_are_not_tried():
    estimated = NoiseModel(0.1, 1e-4, 0.1e-3)
    floor_mm = 0.03 / ISO9283_RP_PER_SIGMA
    allowed = allowed_prior_factors(estimated, 0.03)
    assert 0.0 not in allowed and 1.0 in allowed
    assert all(f * 0.1 >= floor_mm for f in allowed if f != 1.0)
    assert [f for f in PRIOR_FACTORS if f * 0.1 >= floor_mm] == list(allowed)


def test_an_estimate_at_the_arms_repeatability_keeps_only_itself():
    estimated = NoiseModel(0.1, 1e-4, 0.5 * 0.03e-3 / ISO9283_RP_PER_SIGMA)
    assert allowed_prior_factors(estimated, 0.03) == (1.0,)


def test_a_declared_repeatability_keeps_robot_poses_from_being_taken_as_exact():
    problem = _noisy_robot_scene("eye_in_hand", 20, 1.0).problem
    free = calibrate(problem, SolveOptions(refine_intrinsics=False))
    floored = calibrate(problem, SolveOptions(refine_intrinsics=False,
                                              robot_repeatability_mm=0.1))
    assert "cv_rms_px_prior_0" in free.noise
    assert "cv_rms_px_prior_0" not in floored.noise
    assert "cv_rms_px_prior_0.3" in floored.noise


def test_a_repeatability_above_every_weaker_prior_skips_the_choice():
    problem = _noisy_robot_scene("eye_in_hand", 20, 1.0).problem
    res = calibrate(problem, SolveOptions(refine_intrinsics=False, robot_repeatability_mm=20.0))
    estimated = calibrate(problem, SolveOptions(refine_intrinsics=False, robot_prior="estimated"))
    assert res.noise["robot_prior_factor"] == 1.0
    assert not any(k.startswith("cv_rms_px_prior_") for k in res.noise)
    np.testing.assert_allclose(res.X, estimated.X)


def test_robot_repeatability_may_not_be_negative():
    with pytest.raises(ValueError, match="robot_repeatability_mm"):
        SolveOptions(robot_repeatability_mm=-0.1)


def test_worst_outlier_ignores_ordinary_spread_and_flags_a_gross_value():
    ordinary = np.array([0.30, 0.34, 0.28, 0.41, 0.36, 0.31, 0.29, 0.38])
    assert worst_outlier(ordinary) is None
    found = worst_outlier(np.r_[ordinary, 4.0])
    assert found.position == 8 and "4.00 px" in found.reason


def test_pose_sigma_is_the_largest_axis_in_the_parent_frame():
    cov = np.diag([1e-6, 4e-6, 9e-6, 1e-8, 1e-8, 4e-8])
    T = make_transform(rotvec_to_matrix([0.0, 0.0, np.pi / 2]), [0.1, 0.2, 0.3])
    rot_deg, trans_mm, parent = pose_sigma(cov, T)
    assert rot_deg == pytest.approx(np.degrees(3e-3))
    assert trans_mm == pytest.approx(0.2)
    assert parent[0, 0] == pytest.approx(4e-6) and parent[1, 1] == pytest.approx(1e-6)
    np.testing.assert_allclose(pose_covariance_in_parent(cov, np.eye(4)), cov)


def test_fold_assignment_deals_every_sample_to_one_fold_evenly():
    folds = fold_assignment(10, 4, seed=1)
    assert sorted(np.bincount(folds)) == [2, 2, 3, 3]


def test_cross_validation_of_the_truth_on_clean_data_is_zero():
    scene = _clean("eye_to_hand", n=8)
    cv = holdout_reprojection(scene.problem, lambda p: (scene.X_true, scene.Y_true), k=4)
    assert cv.rms_px < 1e-6 and len(cv.per_fold_rms_px) == 4 and len(cv.per_view_rms_px) == 8


def test_cross_validation_scores_only_held_out_views():
    scene = realistic_scene("eye_in_hand", 8, np.random.default_rng(8))
    seen = []

    def fit(p):
        seen.append({s.index for s in p.samples})
        return scene.X_true, scene.Y_true

    holdout_reprojection(replace(scene.problem), fit, k=4, seed=0)
    assert all(len(s) == 6 for s in seen)
    assert set.union(*[set(range(8)) - s for s in seen]) == set(range(8))


def test_prior_selection_asks_more_evidence_with_k_fold_than_leave_one_out():
    from solver.calibrate import default_prior_min_z

    assert default_prior_min_z(20) > default_prior_min_z(8)


def _with_wrong_lens(scene):
    intr = scene.problem.intrinsics
    wrong = replace(intr, K=intr.K * np.array([[1.01, 1, 1], [1, 1.01, 1], [1, 1, 1]]),
                    dist=intr.dist + np.array([0.04, 0.0, 0.0, 0.0, 0.0]))
    return replace(scene.problem, intrinsics=wrong)


@pytest.mark.parametrize("setup", SETUPS)
def test_default_solve_keeps_intrinsics_that_are_right(setup):
    scene = realistic_scene(setup, 12, np.random.default_rng(40))
    res = calibrate(scene.problem)
    assert res.noise["intrinsics_refined"] == 0.0
    np.testing.assert_array_equal(res.intrinsics.K, scene.problem.intrinsics.K)
    assert "+intrinsics" not in res.method


@pytest.mark.parametrize(("setup", "seed"), [("eye_to_hand", 6), ("eye_in_hand", 5)])
def test_a_weaker_robot_prior_does_not_make_right_intrinsics_look_wrong(setup, seed):
    scene = realistic_scene(setup, 6, np.random.default_rng(seed))
    res = calibrate(scene.problem, SolveOptions(**ALWAYS_CHOOSE))
    assert res.noise["robot_prior_factor"] < 1.0
    assert res.noise["intrinsics_refined"] == 0.0
    np.testing.assert_array_equal(res.intrinsics.K, scene.problem.intrinsics.K)


@pytest.mark.parametrize("setup", SETUPS)
def test_default_solve_refines_intrinsics_whose_lens_model_is_off(setup):
    scene = realistic_scene(setup, 12, np.random.default_rng(40))
    problem = _with_wrong_lens(scene)
    res = calibrate(problem)
    kept = calibrate(problem, SolveOptions(refine_intrinsics=False))
    assert res.noise["intrinsics_refined"] == 1.0 and res.method.endswith("+intrinsics")
    assert transform_error(res.X, scene.X_true)[1] < 0.2 * transform_error(kept.X, scene.X_true)[1]
    assert abs(res.intrinsics.K[0, 0] - 1150.0) < abs(problem.intrinsics.K[0, 0] - 1150.0) / 3


def test_refine_intrinsics_accepts_only_true_false_or_auto():
    with pytest.raises(ValueError, match="refine_intrinsics"):
        SolveOptions(refine_intrinsics="sometimes")


def test_robot_prior_accepts_only_auto_or_estimated():
    with pytest.raises(ValueError, match="robot_prior"):
        SolveOptions(robot_prior="exact")


def test_robot_exact_solve_that_refines_the_intrinsics_reports_a_finite_uncertainty():
    import warnings

    problem = _with_wrong_lens(realistic_scene("eye_in_hand", 12, np.random.default_rng(40)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = calibrate(problem, SolveOptions(model_robot_noise=False))
    assert res.method.endswith("+intrinsics")
    assert np.isfinite(res.uncertainty.translation_mm_1sigma)
    assert np.isfinite(res.uncertainty.rotation_deg_1sigma)
