"""Specification of the safety envelope checks in ``planner.safety``."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from planner.bodies import ToolBodySizes, camera_capsule, plate_capsules
from planner.kinematics import fk, fk_frames, ik_nearest, singularity_measures
from planner.models import get_model
from planner.safety import (
    Envelope,
    check_configuration,
    check_configurations,
    check_path,
    dh_frames_batch,
    singularity_batch,
)
from solver.transforms import make_transform

UR5E = get_model("ur5e")
HOME = np.array([-np.pi / 2, -1.7, 1.9, -0.2, np.pi / 2, 0.0])
TABLE = (np.array([0.0, 0.0, 1.0]), 0.08, "table")
T_BASE_CAMERA = make_transform(np.eye(3), [-0.1, 1.15, 0.55])


def _envelope(**overrides) -> Envelope:
    args = dict(
        box_min_m=np.array([-0.75, -0.2, 0.08]),
        box_max_m=np.array([0.5, 0.95, 0.95]),
        keepout_planes=[TABLE],
        camera_keepout_radius_m=0.3,
        joint_min_rad=np.array([-3.6, -3.3, -2.9, -3.6, -3.3, -3.3]),
        joint_max_rad=np.array([0.5, 0.0, 2.9, 2.0, 3.3, 3.3]),
    )
    args.update(overrides)
    return Envelope(**args)


BIG_BOX = dict(box_min_m=np.full(3, -2.0), box_max_m=np.full(3, 2.0))


def _flange_at(position, q_ref=HOME) -> np.ndarray:
    """A configuration near ``q_ref`` with the flange pointing down at ``position``."""
    q = ik_nearest(UR5E, make_transform(np.diag([1.0, -1.0, -1.0]), position), q_ref)
    assert q is not None
    return q


def test_home_configuration_of_the_sim_cell_is_safe():
    assert check_configuration(UR5E, HOME, HOME, _envelope(), T_base_camera=T_BASE_CAMERA) is None


def test_joint_outside_its_window_is_named_with_the_window():
    q = HOME.copy()
    q[1] = 0.2
    reason = check_configuration(UR5E, q, HOME, _envelope())
    assert reason.startswith("joint 2 at 0.200 rad outside its window [-3.300, 0.000] rad")


def test_wrist3_beyond_the_cable_window_from_home_is_refused():
    q = HOME.copy()
    q[5] = 3.2
    reason = check_configuration(UR5E, q, HOME, _envelope(wrist3_home_window_rad=3.0))
    assert reason.startswith("wrist 3 3.200 rad from its home angle")


def test_wrist_singularity_reports_sin_q5():
    q = HOME.copy()
    q[4] = 0.04
    reason = check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX))
    assert reason == "wrist singular: |sin q5| = 0.040 < 0.1"


def test_elbow_singularity_reports_sin_q3():
    q = HOME.copy()
    q[2] = 0.05
    reason = check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX))
    assert reason == "elbow singular: |sin q3| = 0.050 < 0.1"


def test_shoulder_singularity_reports_the_wrist_centre_distance():
    q = np.array([-np.pi / 2, -2.5, 2.0, 0.0, np.pi / 2, 0.0])

    def signed_reach(q3: float) -> float:
        q2, q4 = q[1], q[3]
        return (UR5E.a[1] * np.cos(q2) + UR5E.a[2] * np.cos(q2 + q3)
                + UR5E.d[4] * np.sin(q2 + q3 + q4))

    q[2] = brentq(signed_reach, 1.5, 2.8) + 0.05
    measured = singularity_measures(UR5E, q).shoulder_m
    assert 0.0 < measured < 0.1
    reason = check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX))
    assert reason == f"shoulder singular: wrist centre {measured:.3f} m from the base axis < 0.1 m"


def _wrist3_radius() -> float:
    return next(c.radius_m for c in UR5E.link_capsules if c.frame == 6)


def test_link_below_a_named_keepout_plane_gives_the_depth_of_its_surface():
    q = _flange_at([0.0, 0.5, 0.03])
    depth = 0.08 - (0.03 - _wrist3_radius())
    assert check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX)) == (
        f"wrist 3 joint 6 housing {depth:.3f} m below keep-out plane 'table'"
    )


def test_unnamed_keepout_plane_is_numbered():
    q = _flange_at([0.0, 0.5, 0.03])
    env = _envelope(keepout_planes=[(np.array([0.0, 0.0, 2.0]), 0.08)], **BIG_BOX)
    assert check_configuration(UR5E, q, HOME, env).endswith(" m below keep-out plane '#0'")


def test_link_whose_axis_clears_the_table_but_whose_surface_does_not_is_refused():
    q = _flange_at([0.0, 0.5, 0.11])
    frames = fk_frames(UR5E, q)
    assert np.all(frames[2:, 2, 3] >= 0.08 + 0.02)  # every DH origin, elbow to flange
    depth = 0.08 - (0.11 - _wrist3_radius())
    assert check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX)) == (
        f"wrist 3 joint 6 housing {depth:.3f} m below keep-out plane 'table'"
    )


def test_link_surfaces_are_the_mesh_bounds_of_ur5e():
    # the UR5e's joint housings are 120 mm across in UR's collision meshes (60 mm radius);
    # the bounding capsules are a few mm larger, never smaller
    housing = [c.radius_m for c in UR5E.link_capsules
               if c.name in ("upper arm joint 2 housing", "upper arm joint 3 housing",
                             "forearm joint 3 housing")]
    assert len(housing) == 3
    assert all(0.06 <= r <= 0.075 for r in housing)
    wrists = [c.radius_m for c in UR5E.link_capsules if c.frame in (4, 5, 6)]
    assert all(0.04 <= r <= 0.06 for r in wrists)


def test_camera_body_on_the_flange_below_the_table_is_refused_though_its_centre_is_above():
    q = _flange_at([0.0, 0.5, 0.3])
    # eye-in-hand: optical centre 0.2 m beyond the flange (down), the body reaching back to it
    T_flange_camera = make_transform(np.eye(3), [0.0, 0.0, 0.2])
    sizes = ToolBodySizes(camera_radius_m=0.04, camera_length_m=0.05)
    body = camera_capsule(T_flange_camera, sizes)
    env = _envelope(keepout_planes=[(np.array([0.0, 0.0, 1.0]), 0.07, "table")], **BIG_BOX)
    centre = np.array([[0.0, 0.0, 0.2]])
    assert check_configuration(UR5E, q, HOME, env, tool_points_flange=centre) is None
    assert check_configuration(UR5E, q, HOME, env, tool_points_flange=centre,
                               tool_capsules_flange=body) == (
        "camera body 0.010 m below keep-out plane 'table'"
    )


def test_flange_body_inside_the_camera_keepout_sphere_is_refused():
    q = _flange_at([0.0, 0.5, 0.3])
    flange = fk_frames(UR5E, q)[6]
    plate = plate_capsules(np.array([[0.3, -0.1, 0.0], [0.6, -0.1, 0.0], [0.6, 0.1, 0.0],
                                     [0.3, 0.1, 0.0]]), ToolBodySizes())
    far_end = flange[:3, :3] @ np.array([0.61, 0.0, 0.0]) + flange[:3, 3]
    camera = make_transform(np.eye(3), far_end + np.array([0.0, 0.0, 0.1]))
    env = _envelope(camera_keepout_radius_m=0.12, **BIG_BOX)
    assert check_configuration(UR5E, q, HOME, env, T_base_camera=camera) is None
    reason = check_configuration(UR5E, q, HOME, env, T_base_camera=camera,
                                 tool_capsules_flange=plate)
    assert reason.startswith("target plate strip ")
    assert reason.endswith("inside its keep-out radius 0.120 m")


def test_flange_outside_the_workspace_box_names_axis_and_limits():
    q = _flange_at([0.0, 0.5, 0.03])
    assert check_configuration(UR5E, q, HOME, _envelope()) == (
        "flange 0.050 m outside the workspace box (z = 0.030 m, allowed [0.080, 0.950] m)"
    )


def test_target_corner_below_the_table_is_caught_though_the_flange_is_above():
    q = _flange_at([0.0, 0.5, 0.12])
    tool = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.07]])
    reason = check_configuration(UR5E, q, HOME, _envelope(**BIG_BOX), tool_points_flange=tool)
    assert reason == "tool point 1 0.030 m below keep-out plane 'table'"


def test_target_points_in_the_base_frame_are_checked_too():
    q = _flange_at([0.0, 0.5, 0.3])
    reason = check_configuration(
        UR5E, q, HOME, _envelope(), target_points_base=np.array([[0.0, 0.5, 1.2]])
    )
    assert reason.startswith("tool point 0 0.250 m outside the workspace box (z = 1.200 m")


def test_arm_inside_the_camera_keepout_sphere_is_refused():
    frames = fk_frames(UR5E, HOME)
    elbow, wrist1 = frames[2, :3, 3], frames[3, :3, 3]
    across = np.cross(wrist1 - elbow, [1.0, 0.0, 0.0])
    camera = make_transform(
        np.eye(3), 0.5 * (elbow + wrist1) + 0.1 * across / np.linalg.norm(across)
    )
    env = _envelope(camera_keepout_radius_m=0.12, **BIG_BOX)
    reason = check_configuration(UR5E, HOME, HOME, env, T_base_camera=camera)
    # the forearm's surface, not its axis 0.1 m away, is what comes near the camera
    assert reason.startswith("forearm ")
    assert reason.endswith(" m from the camera, inside its keep-out radius 0.120 m")
    gap = float(reason.split(" m from the camera")[0].split()[-1])
    assert gap < 0.1 - 0.05


def test_batched_checks_agree_with_the_single_check():
    rng = np.random.default_rng(2)
    env = _envelope()
    Q = HOME + rng.normal(scale=0.6, size=(300, 6))
    tool = np.array([[0.1, 0.05, 0.02], [-0.1, -0.05, 0.02]])
    body = camera_capsule(make_transform(np.eye(3), [0.0, 0.05, 0.04]), ToolBodySizes())
    batch = check_configurations(UR5E, Q, HOME, env, T_base_camera=T_BASE_CAMERA,
                                 tool_points_flange=tool, tool_capsules_flange=body)
    single = [check_configuration(UR5E, q, HOME, env, T_base_camera=T_BASE_CAMERA,
                                  tool_points_flange=tool, tool_capsules_flange=body)
              for q in Q]
    assert batch == single
    assert any(r is None for r in single) and any(r is not None for r in single)


def test_batched_frames_and_singularity_measures_match_the_kinematics():
    rng = np.random.default_rng(4)
    Q = rng.uniform(-3.0, 3.0, (20, 6))
    np.testing.assert_allclose(dh_frames_batch(UR5E, Q), [fk_frames(UR5E, q) for q in Q],
                               atol=1e-12)
    wrist, shoulder, elbow = singularity_batch(UR5E, Q)
    for k, q in enumerate(Q):
        s = singularity_measures(UR5E, q)
        assert (wrist[k], shoulder[k], elbow[k]) == pytest.approx((s.wrist, s.shoulder_m, s.elbow))


def test_path_through_a_wrist_singularity_is_refused_though_its_ends_are_safe():
    env = _envelope(**BIG_BOX)
    a, b = HOME.copy(), HOME.copy()
    a[4], b[4] = -0.5, 0.5
    assert check_configuration(UR5E, a, HOME, env) is None
    assert check_configuration(UR5E, b, HOME, env) is None
    first = next(k for k in range(21) if abs(np.sin(-0.5 + k / 20)) < 0.1)
    reason = check_path(UR5E, a, b, HOME, env, steps=20)
    assert reason.startswith(f"path sample {first}/20: wrist singular")


def test_path_between_nearby_safe_configurations_is_safe():
    b = HOME + np.array([0.1, -0.05, 0.05, 0.1, 0.1, 0.3])
    assert check_path(UR5E, HOME, b, HOME, _envelope(), T_base_camera=T_BASE_CAMERA) is None
    assert np.linalg.norm(fk(UR5E, b)[:3, 3] - fk(UR5E, HOME)[:3, 3]) > 0.01
