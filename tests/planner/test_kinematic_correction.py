"""Commands through the corrected arm (planner.kinematic_correction)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.compliance import gravity_torques_nm
from planner.kinematic_correction import (
    OutOfReachError,
    arm_geometry,
    correct_poses,
    physical_flange_pose,
)
from planner.kinematics import branch_of, ik_all
from planner.kinematics import fk as fk_pose
from planner.models import calibrated_model, get_model
from solver.kinematic_model import N_PARAMS, fk, gravity_torques, parameter_names
from solver.transforms import pose_to_transform

ARM = arm_geometry("ur5e", 0.6)


def _theta():
    th = np.zeros(N_PARAMS)
    names = parameter_names()
    th[names.index("q_offset_j2")] = 0.8e-3
    th[names.index("q_offset_j3")] = -0.5e-3
    th[names.index("link2_tx")] = 0.4e-3
    th[names.index("link4_rx")] = 0.3e-3
    th[names.index("compliance_j2")] = 1 / 1.5e5
    return th


def test_commanded_pose_brings_the_physical_flange_to_the_wanted_pose():
    theta = _theta()
    wanted = pose_to_transform([0.45, -0.12, 0.25, np.pi, 0.1, 0.0])
    cmd = correct_poses(ARM, theta, wanted[None])
    model = get_model("ur5e")
    sols = ik_all(model, cmd.command[0])
    q = sols.q[int(np.argmin(np.linalg.norm(sols.q - cmd.joints[0], axis=1)))]
    reached = physical_flange_pose(ARM, theta, q)
    assert np.abs(reached - wanted).max() < 1e-8
    assert np.linalg.norm(cmd.command[0][:3, 3] - wanted[:3, 3]) > 1e-4


def test_the_corrected_joints_keep_the_reference_branch():
    q_ref = np.array([2.92, -1.33, 0.94, -1.19, -1.63, 2.81])  # a tool-down working pose
    wanted = pose_to_transform([0.0, 0.5, 0.12, np.pi, 0.0, 0.0])  # 80 degrees of base turn
    cmd = correct_poses(ARM, _theta(), wanted[None], q_ref=q_ref)
    model = get_model("ur5e")
    assert branch_of(model, cmd.joints[0]) == branch_of(model, q_ref)


def test_exact_arm_commands_the_wanted_pose_itself():
    wanted = pose_to_transform([0.4, 0.1, 0.3, np.pi, 0.0, 0.0])
    cmd = correct_poses(ARM, np.zeros(N_PARAMS), wanted[None])
    assert np.abs(cmd.command[0] - wanted).max() < 1e-9
    assert np.abs(fk(ARM, cmd.joints)[0] - wanted).max() < 1e-9


def test_a_pose_out_of_reach_is_named():
    far = pose_to_transform([3.0, 0.0, 0.3, np.pi, 0.0, 0.0])
    near = pose_to_transform([0.4, 0.1, 0.3, np.pi, 0.0, 0.0])
    with pytest.raises(OutOfReachError, match="pose 1"):
        correct_poses(ARM, _theta(), np.array([near, far]))


CALIBRATED = calibrated_model(
    get_model("ur5e"), (1e-3, 0.02, -0.03, 0.01, 2e-3, -1e-3),
    (2e-4, -0.4252, -0.3921, 1e-4, -1e-4, 0.0), (0.1626, 0.5, -0.5, 0.1334, 0.0998, 0.0996),
    (np.pi / 2 + 1e-4, 2e-4, -1e-4, np.pi / 2, -np.pi / 2, 0.0))


@pytest.mark.parametrize("model", [get_model("ur5e"), get_model("ur10e"), CALIBRATED])
def test_the_solves_gravity_torques_are_the_simulated_arms(model):
    arm = arm_geometry(model, 0.6, (0.01, 0.0, 0.04))
    q = np.array([[0.3, -1.2, 1.4, -1.5, -1.57, 0.4], [-0.5, -2.0, 0.7, 0.2, 1.0, -0.3]])
    sim = [gravity_torques_nm(model, qi, 0.6, (0.01, 0.0, 0.04)) for qi in q]
    np.testing.assert_allclose(gravity_torques(arm, q), sim, rtol=1e-12, atol=1e-12)


def test_the_arm_of_a_calibrated_model_is_the_controllers_kinematics():
    arm = arm_geometry(CALIBRATED)
    q = np.array([0.3, -1.2, 1.4, -1.5, -1.57, 0.4])
    np.testing.assert_allclose(fk(arm, q[None])[0], fk_pose(CALIBRATED, q), atol=1e-12)
    assert arm.theta_rad == CALIBRATED.theta


def test_a_calibrated_arm_is_corrected_through_its_own_kinematics():
    arm = arm_geometry(CALIBRATED, 0.6)
    theta = _theta()
    wanted = pose_to_transform([0.45, -0.12, 0.25, np.pi, 0.1, 0.0])
    cmd = correct_poses(arm, theta, wanted[None])
    sols = ik_all(CALIBRATED, cmd.command[0])
    q = sols.q[int(np.argmin(np.linalg.norm(sols.q - cmd.joints[0], axis=1)))]
    assert np.abs(physical_flange_pose(arm, theta, q) - wanted).max() < 1e-8
