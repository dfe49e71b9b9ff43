"""Specification of the moveJ path check in ``planner.paths``."""

from __future__ import annotations

import numpy as np

from planner.models import get_model
from planner.paths import check_joint_path, joint_path
from planner.safety import Envelope
from solver.transforms import make_transform

UR5E = get_model("ur5e")
HOME = np.array([-np.pi / 2, -1.7, 1.9, -0.2, np.pi / 2, 0.0])
T_BASE_CAMERA = make_transform(np.eye(3), [-0.1, 1.15, 0.55])


def _envelope() -> Envelope:
    return Envelope(
        box_min_m=np.array([-0.75, -0.2, 0.08]), box_max_m=np.array([0.5, 0.95, 0.95]),
        keepout_planes=[(np.array([0.0, 0.0, 1.0]), 0.08, "table")],
        camera_keepout_radius_m=0.3,
        joint_min_rad=np.array([-3.6, -3.3, -2.9, -3.6, -3.3, -3.3]),
        joint_max_rad=np.array([0.5, 0.0, 2.9, 2.0, 3.3, 3.3]),
    )


def test_joint_path_keeps_every_joint_step_within_the_resolution():
    q_to = HOME + np.array([0.0, 0.0, 0.0, 0.0, np.pi, 0.0])
    path = joint_path(HOME, q_to, step_rad=0.01)
    assert np.allclose(path[0], HOME) and np.allclose(path[-1], q_to)
    assert np.max(np.abs(np.diff(path, axis=0))) <= 0.01 + 1e-12


def test_a_small_move_near_home_is_safe():
    q_from = HOME + np.radians([3, -2, 2, 4, -3, 5])
    verdict = check_joint_path(UR5E, q_from, HOME, HOME, _envelope(), T_base_camera=T_BASE_CAMERA)
    assert verdict.safe, verdict.reason


def test_wrist_2_turning_half_a_turn_on_the_way_home_is_refused_with_where():
    q_from = HOME.copy()
    q_from[4] = -np.pi / 2
    verdict = check_joint_path(UR5E, q_from, HOME, HOME, _envelope(), T_base_camera=T_BASE_CAMERA)
    assert not verdict.safe
    assert "wrist singular" in verdict.reason
    assert "% of the path" in verdict.reason
    assert 0.3 < verdict.fraction < 0.7
    assert np.isclose(verdict.largest_joint_move_rad, np.pi)


def test_both_ends_safe_is_not_enough_when_the_middle_is_not():
    q_from = HOME.copy()
    q_from[4] = -np.pi / 2
    env = _envelope()
    assert check_joint_path(UR5E, q_from, q_from, HOME, env, T_base_camera=T_BASE_CAMERA).safe
    assert check_joint_path(UR5E, HOME, HOME, HOME, env, T_base_camera=T_BASE_CAMERA).safe
    assert not check_joint_path(UR5E, q_from, HOME, HOME, env, T_base_camera=T_BASE_CAMERA).safe


def test_a_start_outside_the_envelope_is_named_as_the_start():
    q_from = HOME.copy()
    q_from[1] = 0.3
    verdict = check_joint_path(UR5E, q_from, HOME, HOME, _envelope())
    assert verdict.reason.startswith("the start is not safe: joint 2")
    assert verdict.first_unsafe == 0
