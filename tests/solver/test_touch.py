"""The task-volume camera pose (solver.touch.task_transform)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.kinematic_correction import arm_geometry
from solver.kinematic_model import N_PARAMS, parameter_names
from solver.synthetic import SEED_JOINTS_RAD, default_unknowns
from solver.touch import TaskVolume, task_transform

ARM = arm_geometry("ur5e", 0.6)
TASK = TaskVolume([0.3, -0.2, 0.0], [0.55, 0.2, 0.1], [[np.pi, 0.0, 0.0]], [0.0, 0.0, 0.12],
                  q_ref=SEED_JOINTS_RAD["eye_in_hand"])
STATIONS = SEED_JOINTS_RAD["eye_to_hand"] + np.random.default_rng(0).normal(scale=0.2,
                                                                           size=(8, 6))


def test_on_the_controllers_own_arm_the_best_camera_pose_is_the_physical_one():
    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    tt = task_transform("eye_to_hand", ARM, np.zeros(N_PARAMS), X, STATIONS, TASK)
    assert np.abs(tt.X - X).max() < 1e-9
    assert tt.rms_mm < 1e-6 and tt.n_poses == 27


def test_on_a_deviating_arm_the_camera_pose_absorbs_what_a_transform_can():
    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    theta = np.zeros(N_PARAMS)
    names = parameter_names()
    theta[names.index("q_offset_j2")] = 1e-3
    theta[names.index("link3_tx")] = 0.5e-3
    kept = task_transform("eye_to_hand", ARM, theta, X, STATIONS, TASK)
    assert np.linalg.norm(kept.X[:3, 3] - X[:3, 3]) > 1e-4
    assert kept.rms_mm < 0.2


def test_the_task_poses_are_the_centres_of_equal_cells_of_the_box():
    task = TaskVolume([0.2, -0.2, 0.1], [0.6, 0.2, 0.1], [[np.pi, 0.0, 0.0]], [0.0, 0.0, 0.12])
    tips = np.array([W[:3, :3] @ task.tcp_m + W[:3, 3] for W in task.poses(2)])
    np.testing.assert_allclose(np.unique(tips[:, 0]), [0.3, 0.5], atol=1e-12)
    np.testing.assert_allclose(np.unique(tips[:, 1]), [-0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(tips[:, 2], 0.1, atol=1e-12)  # a flat box: its one level


def test_the_eye_in_hand_camera_pose_weighs_every_station_alike():
    X, _ = default_unknowns("eye_in_hand", np.random.default_rng(1))
    theta = _one_param("q_offset_j2", 1e-3) + _one_param("link3_tx", 0.5e-3)
    stations = SEED_JOINTS_RAD["eye_in_hand"] + np.random.default_rng(2).normal(
        scale=0.2, size=(40, 6))  # more stations than task poses
    flat = TaskVolume([0.3, -0.2, 0.0], [0.55, 0.2, 0.0], [[np.pi, 0.0, 0.0]],
                      [0.0, 0.0, 0.12], q_ref=SEED_JOINTS_RAD["eye_in_hand"])
    one = task_transform("eye_in_hand", ARM, theta, X, stations, flat)
    other = task_transform("eye_in_hand", ARM, theta, X, stations[::-1], flat)
    assert np.abs(one.X - other.X).max() < 1e-9


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, np.pi - 2e-3, np.pi - 1e-4, np.pi])
def test_the_ik_rotation_log_is_the_rotation_vector(angle):
    from solver.kinematic_model import _rotation_log
    from solver.transforms import matrix_to_rotvec, rotvec_to_matrix

    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = rotvec_to_matrix(angle * axis)
    np.testing.assert_allclose(_rotation_log(R), matrix_to_rotvec(R), atol=1e-9)


# --- the touch-error map (solver.touch.touch_error_map, transform_only_map) -------------
def _one_param(name, value):
    theta = np.zeros(N_PARAMS)
    theta[parameter_names().index(name)] = value
    return theta


def _r_xy_mm(points):
    return 1000.0 * np.linalg.norm(np.asarray(points)[:, :2], axis=1)


def test_a_base_joint_offset_swings_each_uncorrected_tip_by_its_distance_from_the_axis():
    from solver.touch import touch_error_map

    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    delta = 1e-3
    m = touch_error_map("eye_to_hand", ARM, _one_param("q_offset_j1", delta),
                        np.zeros((N_PARAMS, N_PARAMS)), X, X, STATIONS, TASK)
    # the user commands the true point; the physical arm turns it by delta about base z
    np.testing.assert_allclose(m.uncorrected_mm, 2 * np.sin(delta / 2) * _r_xy_mm(m.points_m),
                               atol=1e-5)  # mm; the IK's tolerance is 1e-9 m


def test_with_correction_what_is_left_is_the_estimates_one_sigma_at_the_tip():
    from solver.touch import touch_error_map

    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    cov = np.zeros((N_PARAMS, N_PARAMS))
    j = parameter_names().index("q_offset_j1")
    cov[j, j] = (2e-4) ** 2
    m = touch_error_map("eye_to_hand", ARM, np.zeros(N_PARAMS), cov, X, X, STATIONS, TASK)
    assert np.abs(m.systematic_mm).max() < 1e-6  # the controller's own arm
    np.testing.assert_allclose(m.corrected_mm, 2e-4 * _r_xy_mm(m.points_m), rtol=1e-3)
    # uncorrected, the same uncertainty comes on top of the (here zero) systematic error
    np.testing.assert_allclose(m.uncorrected_mm, np.hypot(m.systematic_mm, m.corrected_mm))
    s = m.summary()
    assert s["corrected"]["max"] == pytest.approx(float(np.max(m.corrected_mm)))
    assert s["corrected"]["rms"] == pytest.approx(float(np.sqrt(np.mean(m.corrected_mm**2))))


def test_the_top_view_is_the_largest_error_over_the_heights_on_the_xy_grid():
    from solver.touch import touch_error_map

    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    m = touch_error_map("eye_to_hand", ARM, _one_param("link3_tx", 5e-4),
                        np.zeros((N_PARAMS, N_PARAMS)), X, X, STATIONS, TASK)
    top = m.top_view()
    assert top.shape == (len(m.y_m), len(m.x_m)) and len(m.z_m) == 2
    cube = m.uncorrected_mm.reshape(len(m.x_m), len(m.y_m), len(m.z_m))
    np.testing.assert_allclose(top, cube.max(axis=2).T)
    # a corner of the grid is where it says
    assert m.points_m[0] == pytest.approx(TASK.box_min_m)
    assert m.points_m[-1] == pytest.approx(TASK.box_max_m)


def test_the_transform_only_prediction_is_the_cameras_one_sigma_carried_to_the_tip():
    from solver.touch import transform_only_map

    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    m = transform_only_map("eye_to_hand", X, np.eye(4)[None], TASK, 0.1, 0.01)
    r_mm = 1000.0 * np.linalg.norm(m.points_m - X[:3, 3], axis=1)
    np.testing.assert_allclose(m.uncorrected_mm, np.hypot(0.1, r_mm * np.radians(0.01)))
    assert m.corrected_mm is None and m.summary()["corrected"] is None
    assert m.basis == "transform_only"


def test_eye_in_hand_a_base_joint_offset_cancels_out_of_the_touch_error():
    # the camera on the flange sees the point through the turned arm, the user maps it back
    # through the controller's pose, and the turned arm turns the target back onto it
    from solver.touch import touch_error_map

    X, _ = default_unknowns("eye_in_hand", np.random.default_rng(1))
    stations = SEED_JOINTS_RAD["eye_in_hand"] + np.random.default_rng(2).normal(scale=0.1,
                                                                                size=(4, 6))
    m = touch_error_map("eye_in_hand", ARM, _one_param("q_offset_j1", 1e-3),
                        np.zeros((N_PARAMS, N_PARAMS)), X, X, stations, TASK, per_axis_xy=3)
    assert np.isfinite(m.uncorrected_mm).all()
    assert np.abs(m.uncorrected_mm).max() < 1e-5
    m2 = touch_error_map("eye_in_hand", ARM, _one_param("q_offset_j2", 1e-3),
                         np.zeros((N_PARAMS, N_PARAMS)), X, X, stations, TASK, per_axis_xy=3)
    assert np.nanmin(m2.uncorrected_mm) > 1e-3  # a shoulder offset does not
