"""Plausibility rules from the data itself: units, setup, target size, camera matrix, result.

Property tests state each rule both ways: the mistake is always flagged, good
data never is.
"""

import re

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.plausibility import (
    check_camera_matrix,
    check_result,
    check_setup,
    check_target_scale,
    check_tcp_units,
    first_error,
    target_scale,
)
from solver.problem import mount_motion
from solver.synthetic import default_intrinsics, default_unknowns, random_station_poses
from solver.transforms import invert_transform, make_transform, se3_exp, transform_to_pose

SEEDS = st.integers(min_value=0, max_value=2**31 - 1)
PROPERTY = settings(max_examples=25, deadline=None)
SCENES = settings(max_examples=20, deadline=None)  # each example plans a cell's stations


def random_tcp_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """UR poses a real arm reports: the flange 0.1-1.75 m from the base, |rotvec| <= pi."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = d * rng.uniform(0.1, 1.75, size=(n, 1))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    r = axis * rng.uniform(0.0, np.pi, size=(n, 1))
    return np.hstack([p, r])


def station_data(setup: str, seed: int, n: int = 10, pixel_like_noise: float = 2e-4,
                 robot_noise: float = 2e-4):
    """Reported flange poses and measured camera-target poses of a plausible cell."""
    rng = np.random.default_rng(seed)
    from solver.synthetic import default_target

    intr, target = default_intrinsics(), default_target()
    X, Y = default_unknowns(setup, rng)
    T_true = random_station_poses(setup, intr, target, X, Y, n, rng)
    reported = [T @ se3_exp(rng.normal(scale=robot_noise, size=6)) for T in T_true]
    C = [invert_transform(X) @ mount_motion(setup, T) @ Y
         @ se3_exp(rng.normal(scale=pixel_like_noise, size=6)) for T in T_true]
    return reported, C


# --- units of the robot poses -----------------------------------------------
@PROPERTY
@given(SEEDS, st.integers(min_value=3, max_value=30))
def test_flange_positions_in_metres_and_rotations_in_radians_are_never_flagged(seed, n):
    assert check_tcp_units(random_tcp_poses(np.random.default_rng(seed), n)) == []


@PROPERTY
@given(SEEDS, st.integers(min_value=3, max_value=30))
def test_flange_positions_scaled_by_1000_are_always_flagged_as_millimetres(seed, n):
    p = random_tcp_poses(np.random.default_rng(seed), n)
    p[:, :3] *= 1000.0
    f = first_error(check_tcp_units(p))
    assert f is not None and f.check == "tcp_units"
    assert f.message.startswith("tcp_pose looks like millimetres")


@PROPERTY
@given(SEEDS, st.integers(min_value=3, max_value=30))
def test_rotation_vectors_in_degrees_are_always_flagged(seed, n):
    p = random_tcp_poses(np.random.default_rng(seed), n)
    p[0, 3:] *= 0.5 / np.linalg.norm(p[0, 3:])  # one pose rotated at least 0.5 rad (29 deg)
    p[:, 3:] = np.degrees(p[:, 3:])
    f = first_error(check_tcp_units(p))
    assert f is not None and f.check == "rotvec_units"
    assert "look like degrees" in f.message


def test_positions_far_beyond_any_reach_in_any_unit_are_flagged_as_such():
    p = random_tcp_poses(np.random.default_rng(0), 5)
    p[:, :3] *= 1e6
    assert "beyond any UR's reach" in check_tcp_units(p)[0].message


# --- the setup --------------------------------------------------------------
@SCENES
@given(SEEDS, st.sampled_from(["eye_to_hand", "eye_in_hand"]))
def test_the_declared_setup_of_good_data_is_never_flagged(seed, setup):
    T, C = station_data(setup, seed)
    assert check_setup(setup, T, C).findings == []


@SCENES
@given(SEEDS, st.sampled_from(["eye_to_hand", "eye_in_hand"]))
def test_the_swapped_setup_is_always_flagged_naming_the_right_one(seed, setup):
    T, C = station_data(setup, seed)
    wrong = "eye_in_hand" if setup == "eye_to_hand" else "eye_to_hand"
    f = check_setup(wrong, T, C).findings
    assert len(f) == 1 and f[0].severity == "error"
    assert f"is this {setup}? set setup: {setup}" in f[0].message


# --- the target size --------------------------------------------------------
def _scaled(C: list, k: float) -> list:
    return [make_transform(c[:3, :3], k * c[:3, 3]) for c in C]


def _scale_findings(setup: str, T: list, C: list, size_m: float = 0.025) -> list:
    fit = check_setup(setup, T, C).declared
    return check_target_scale(target_scale(setup, T, C, fit.R_X, fit.R_Y),
                              "target.square_size_m", size_m)


@SCENES
@given(SEEDS, st.sampled_from(["eye_to_hand", "eye_in_hand"]))
def test_the_target_size_of_good_data_is_never_flagged(seed, setup):
    T, C = station_data(setup, seed)
    assert _scale_findings(setup, T, C) == []


@SCENES
@given(SEEDS, st.sampled_from(["eye_to_hand", "eye_in_hand"]),
       st.floats(min_value=2.5, max_value=1000.0), st.booleans())
def test_a_target_size_off_by_a_large_factor_is_always_an_error_giving_the_size_that_fits(
        seed, setup, k, too_large):
    # a square k times too large makes PnP put the target k times further away
    factor = k if too_large else 1.0 / k
    T, C = station_data(setup, seed)
    f = _scale_findings(setup, T, _scaled(C, factor), size_m=0.025 * factor)
    assert len(f) == 1 and f[0].severity == "error"
    assert f"too {'large' if too_large else 'small'}" in f[0].message
    assert abs(f[0].value / factor - 1) < 0.05
    fitted = float(re.search(r"the robot's motion fits (\S+) m", f[0].message)[1])
    assert abs(fitted / 0.025 - 1) < 0.05


def test_a_target_size_off_by_half_is_suspect_not_an_error():
    T, C = station_data("eye_to_hand", 1)
    f = _scale_findings("eye_to_hand", T, _scaled(C, 1.5))
    assert [x.severity for x in f] == ["suspect"]


# --- the camera matrix ------------------------------------------------------
@PROPERTY
@given(st.floats(min_value=-1e4, max_value=0.0), st.sampled_from([0, 1]))
def test_a_focal_length_that_is_not_positive_is_always_flagged(f, axis):
    K = np.array([[1400.0, 0, 640], [0, 1400.0, 512], [0, 0, 1]])
    K[axis, axis] = f
    found = check_camera_matrix(K, 1280, 1024)
    assert found and f"focal length {'fx' if axis == 0 else 'fy'}" in found[0].message


def test_a_typical_camera_matrix_passes():
    assert check_camera_matrix(default_intrinsics().K, 1280, 1024) == []


def test_a_principal_point_outside_the_image_is_flagged():
    K = [[1400.0, 0, 1640], [0, 1400.0, 512], [0, 0, 1]]
    assert "outside the 1280x1024 image" in check_camera_matrix(K, 1280, 1024)[0].message


# --- the result -------------------------------------------------------------
def test_a_camera_54_m_from_the_base_is_a_suspect_result():
    X = make_transform(np.eye(3), [0.0, 54.0, 0.0])
    f = check_result("eye_to_hand", X, np.eye(4), 0.3, 1600.0)
    assert [x.key for x in f] == ["T_base_camera"] and f[0].severity == "suspect"


def test_a_reprojection_rms_of_127_px_is_a_suspect_result():
    f = check_result("eye_to_hand", np.eye(4), np.eye(4), 127.0, 1600.0)
    assert [x.key for x in f] == ["residuals.reprojection_rms_px"]


def test_a_plausible_result_has_no_findings():
    X = make_transform(np.eye(3), [0.9, 0.1, 0.7])
    Y = make_transform(np.eye(3), [0.02, -0.03, 0.06])
    assert check_result("eye_to_hand", X, Y, 0.3, 1600.0) == []


def test_tcp_poses_of_a_pose_list_round_trip_through_the_checks():
    # the checks take UR poses as given, not matrices (degrees are lost in a matrix)
    T, _ = station_data("eye_to_hand", 5)
    assert check_tcp_units(np.array([transform_to_pose(t) for t in T])) == []
