"""The kinematic error model in the solve (solver.kinematic_fit, solver.kinematic_solve)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.kinematic_correction import arm_geometry
from solver.calibrate import SolveOptions, calibrate
from solver.kinematic_fit import KinematicProblem, fit_kinematics, identifiable
from solver.kinematic_model import N_PARAMS, default_priors, parameter_names
from solver.kinematic_solve import with_kinematics
from solver.problem import CalibrationError, HandEyeProblem, TargetSpec
from solver.synthetic import (
    PhysicalArm,
    default_intrinsics,
    default_target,
    default_unknowns,
    exact_arm,
    make_joint_scene,
    random_joint_stations,
    random_physical_arm,
)

ARM = arm_geometry("ur5e", 0.6, (0.0, 0.0, 0.04))
TARGET = TargetSpec(type="checkerboard", squares_x=6, squares_y=5, square_size_m=0.04)


def _scene(setup, physical, seed, n=15):
    rng = np.random.default_rng(seed)
    intr = default_intrinsics()
    X, Y = default_unknowns(setup, rng)
    q = random_joint_stations(setup, intr, TARGET, X, Y, physical, n, rng)
    scene = make_joint_scene(setup, intr, TARGET, X, Y, physical, q, pixel_noise_px=0.1,
                             rng=rng)
    scene.problem.arm = ARM
    return scene


def _kinematic_problem(scene, X0=None, Y0=None):
    p = scene.problem
    return KinematicProblem(
        setup=p.setup, arm=ARM, joints=np.array([s.joints for s in p.samples]),
        T_base_flange=np.array([s.T_base_flange for s in p.samples]),
        points_target_m=[s.detection.points_target_m for s in p.samples],
        corners_px=[s.detection.corners_px for s in p.samples], intrinsics=p.intrinsics,
        X0=scene.X_true if X0 is None else X0, Y0=scene.Y_true if Y0 is None else Y0,
        priors=default_priors(ARM, 0.3), sigma_px=0.1, sigma_robot_rot_rad=1e-5,
        sigma_robot_trans_m=1e-5)


def _offsets_arm(offsets_rad):
    e = exact_arm(ARM)
    return PhysicalArm(ARM, e.delta_a_m, e.delta_d_m, e.delta_alpha_rad,
                       np.asarray(offsets_rad, dtype=float), e.stiffness_nm_per_rad)


@pytest.fixture(scope="module")
def exact_scene_solves():
    scene = _scene("eye_to_hand", exact_arm(ARM), seed=3)
    off = calibrate(scene.problem, SolveOptions(kinematics="off"))
    auto = calibrate(scene.problem, SolveOptions(kinematics="auto"))
    return scene, off, auto


def test_recovers_known_joint_offsets_within_three_sigma():
    true = np.array([0.0, 1.0e-3, -0.8e-3, 0.9e-3, -0.7e-3, 0.0])
    scene = _scene("eye_in_hand", _offsets_arm(true), seed=5)
    kr = fit_kinematics(_kinematic_problem(scene), mode="on")
    names = parameter_names()
    free_offsets = [j for j in kr.free if names[j].startswith("q_offset")]
    assert {names[j] for j in free_offsets} >= {"q_offset_j2", "q_offset_j3", "q_offset_j4"}
    for j in free_offsets:
        assert abs(kr.theta[j] - true[j]) < 3.0 * kr.sigma[j], names[j]
        assert kr.sigma[j] < 0.5e-3, names[j]


def test_parameters_the_transforms_absorb_are_held_and_listed():
    scene = _scene("eye_to_hand", exact_arm(ARM), seed=4, n=10)
    prob = _kinematic_problem(scene)
    free, held = identifiable(prob, default_priors(ARM).sigma, np.ones(N_PARAMS, bool), 0.1)
    reasons = {h.name: h.reason for h in held}
    names = parameter_names()
    for name in ("q_offset_j1", "flange_rx", "flange_tz"):
        assert "indistinguishable from a change of the two transforms" in reasons[name]
    assert reasons["compliance_j1"] == "does not change what the camera sees"
    assert not {names[j] for j in free} & set(reasons)
    assert len(free) + len(held) == N_PARAMS


def test_exact_arm_auto_holds_the_model_at_zero_and_keeps_todays_result(exact_scene_solves):
    _, off, auto = exact_scene_solves
    assert auto.kinematics is not None and auto.kinematics["used"] is False
    assert "model held at zero" in auto.kinematics["reason"]
    assert all(v["value"] == 0.0 for v in auto.kinematics["parameters"].values())
    assert np.array_equal(auto.X, off.X) and np.array_equal(auto.Y, off.Y)
    assert auto.method == off.method


def test_without_joints_the_result_is_todays(exact_scene_solves):
    scene, off, _ = exact_scene_solves
    samples = [replace(s, joints=None) for s in scene.problem.samples]
    no_joints = HandEyeProblem(scene.problem.setup, samples, scene.problem.intrinsics,
                               scene.problem.target, arm=ARM)
    res = calibrate(no_joints)
    assert res.kinematics is None and "kinematics" not in res.to_json_dict()
    assert np.array_equal(res.X, off.X) and np.array_equal(res.Y, off.Y)
    assert res.to_json_dict() == off.to_json_dict()


def test_joints_in_degrees_are_refused_naming_the_sample(exact_scene_solves):
    scene, off, _ = exact_scene_solves
    samples = list(scene.problem.samples)
    samples[4] = replace(samples[4], joints=np.degrees(samples[4].joints))
    prob = replace(scene.problem, samples=samples)
    with pytest.raises(CalibrationError, match=r"samples\[4\]\.joints: .*degrees"):
        with_kinematics(prob, samples, off, "auto", 0.3, off.noise)


def test_the_flange_twist_of_small_parameters_is_their_jacobian_times_them():
    from solver.kinematic_model import fk, flange_parameter_jacobian
    from solver.transforms import invert_transform, se3_log

    rng = np.random.default_rng(5)
    q = rng.uniform(-2.5, 2.5, (4, 6))
    theta = default_priors(ARM, 0.3).sigma * rng.normal(0.0, 0.3, N_PARAMS)
    G = flange_parameter_jacobian(ARM, q)
    for k in range(len(q)):
        twist = se3_log(invert_transform(fk(ARM, q[k:k + 1])[0]) @ fk(ARM, q[k:k + 1], theta)[0])
        np.testing.assert_allclose(G[k] @ theta, twist, atol=0.02 * np.abs(twist).max())


@pytest.fixture(scope="module")
def arm_error_read_as_lens_error():
    """An eye-in-hand scene whose arm error the transform-only solve absorbs by refining
    the intrinsics (focal length about 2 px off): the touch benchmark's eye-in-hand
    seed 1 (UR5e, DH errors on links 1-5, joint offsets, compliance, 25 stations, 0.2 px
    noise)."""
    rng = np.random.default_rng(1001)
    arm = arm_geometry("ur5e", 0.6, (0.0, 0.0, 0.04))
    physical = random_physical_arm(arm, rng, stiffness_nm_per_rad=(1.5e5,) * 3 + (5e4,) * 3,
                                   flange_errors=False)
    intr, target = default_intrinsics(), default_target()
    X, Y = default_unknowns("eye_in_hand", rng)
    q = random_joint_stations("eye_in_hand", intr, target, X, Y, physical, 25, rng)
    scene = make_joint_scene("eye_in_hand", intr, target, X, Y, physical, q,
                             pixel_noise_px=0.2, repeatability_m=1e-5, rng=rng)
    scene.problem.arm = arm
    off = calibrate(scene.problem, SolveOptions(kinematics="off", robot_accuracy_mm=0.3))
    auto = calibrate(scene.problem, SolveOptions(kinematics="auto", robot_accuracy_mm=0.3))
    return scene, off, auto


def test_intrinsics_that_absorbed_the_arms_error_are_given_back_under_the_kinematic_model(
        arm_error_read_as_lens_error):
    scene, off, auto = arm_error_read_as_lens_error
    assert off.method.endswith("+intrinsics")  # the transform-only solve refined them
    assert auto.kinematics["used"] and auto.kinematics["intrinsics"]["kept"] == "given"
    assert auto.intrinsics == scene.problem.intrinsics
    assert "+intrinsics" not in auto.method and auto.noise["intrinsics_refined"] == 0.0


def test_the_camera_pose_in_the_physical_arm_is_not_biased_by_refined_intrinsics(
        arm_error_read_as_lens_error):
    scene, _, auto = arm_error_read_as_lens_error
    X_physical = np.array(auto.kinematics["T_flange_camera"])
    assert np.linalg.norm(X_physical[:3, 3] - scene.X_true[:3, 3]) < 0.3e-3  # 1 mm before


def test_the_intrinsics_are_chosen_again_at_the_transform_only_choices_level():
    from solver import calibrate as transform_only
    from solver import kinematic_solve

    assert kinematic_solve.INTRINSICS_TEST_LEVEL == transform_only.INTRINSICS_TEST_LEVEL
