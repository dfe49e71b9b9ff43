"""Intrinsics from rendered views of a planar target."""

from __future__ import annotations

import numpy as np
import pytest

from solver.detection import detect_target
from solver.intrinsics import estimate_intrinsics
from solver.problem import CalibrationError, Detection, Intrinsics, TargetSpec
from solver.projection import project_points
from solver.render import RenderOptions, render_target
from solver.targets import target_center, target_points
from solver.transforms import make_transform, rotvec_to_matrix, transform_error

TRUE = Intrinsics(
    np.array([[880.0, 0, 498], [0, 884.0, 371], [0, 0, 1]]),
    np.array([-0.27, 0.1, 0.0009, -0.0007, -0.02]), 1000, 750,
)
BOARD = TargetSpec("checkerboard", squares_x=10, squares_y=7, square_size_m=0.03)


def views(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Poses around the image with ±30° tilts, as a calibration session takes them."""
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        R = rotvec_to_matrix([0, 0, rng.uniform(-0.6, 0.6)]) @ rotvec_to_matrix(
            [0.5 * np.cos(a), 0.5 * np.sin(a), 0]
        )
        p = np.array([0.1 * np.cos(a + 1), 0.07 * np.sin(a + 1), rng.uniform(0.5, 0.65)])
        poses.append(make_transform(R, p - R @ target_center(BOARD)))
    return poses


@pytest.fixture(scope="module")
def rendered_session():
    rng = np.random.default_rng(11)
    poses = views(10, rng)
    opts = RenderOptions(blur_sigma_px=0.8, noise_std=2.0)
    detections = [detect_target(render_target(BOARD, TRUE, T, opts, rng), BOARD) for T in poses]
    assert all(d is not None for d in detections)
    return poses, detections


def test_intrinsics_from_ten_rendered_views_match_the_truth(rendered_session):
    _, detections = rendered_session
    est = estimate_intrinsics(detections, TRUE.width, TRUE.height)
    K = est.intrinsics.K
    for (r, c) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert abs(K[r, c] / TRUE.K[r, c] - 1) < 0.003
    np.testing.assert_allclose(est.intrinsics.dist[:2], TRUE.dist[:2], atol=0.01)
    assert est.rms_px < 0.1
    assert est.intrinsics.width == 1000 and est.intrinsics.model == "plumb_bob"


def test_fitted_intrinsics_map_points_like_the_true_lens(rendered_session):
    _, detections = rendered_session
    est = estimate_intrinsics(detections, TRUE.width, TRUE.height)
    T = make_transform(np.eye(3), [0, 0, 1.0])
    grid = np.stack(np.meshgrid(np.linspace(-0.45, 0.45, 7), np.linspace(-0.33, 0.33, 5)), -1)
    pts = np.concatenate([grid.reshape(-1, 2), np.zeros((35, 1))], axis=1)
    diff = project_points(pts, T, est.intrinsics) - project_points(pts, T, TRUE)
    assert np.abs(diff).max() < 1.0


def test_each_view_gets_its_target_pose_and_reprojection_rms(rendered_session):
    poses, detections = rendered_session
    est = estimate_intrinsics(detections, TRUE.width, TRUE.height)
    assert est.per_view_rms_px.shape == (10,)
    assert np.all(est.per_view_rms_px < 0.15)
    for T_est, T_true in zip(est.T_camera_target, poses, strict=True):
        deg, mm = transform_error(T_est, T_true)
        assert deg < 0.2 and mm < 1.5


def test_rational_model_returns_eight_coefficients(rendered_session):
    _, detections = rendered_session
    est = estimate_intrinsics(detections, TRUE.width, TRUE.height, model="rational_polynomial")
    assert est.intrinsics.dist.shape == (8,)
    assert est.intrinsics.model == "rational_polynomial"
    assert est.rms_px < 0.1


def test_fewer_than_three_views_is_a_calibration_error():
    ids, pts = target_points(BOARD)
    T = make_transform(np.eye(3), [0, 0, 0.6])
    det = Detection(project_points(pts, T, TRUE), pts, ids)
    with pytest.raises(CalibrationError, match="at least 3 views"):
        estimate_intrinsics([det, det, None], TRUE.width, TRUE.height)


def test_an_unknown_distortion_model_is_a_calibration_error(rendered_session):
    _, detections = rendered_session
    with pytest.raises(CalibrationError, match="distortion model"):
        estimate_intrinsics(detections, TRUE.width, TRUE.height, model="kannala")


def test_fisheye_views_give_the_fisheye_camera_matrix():
    fisheye = Intrinsics(
        np.array([[500.0, 0, 505], [0, 502.0, 377], [0, 0, 1]]),
        np.array([0.05, -0.02, 0.01, -0.003]), 1000, 750, "fisheye",
    )
    rng = np.random.default_rng(1)
    detections = []
    for T in views(10, rng):
        T[2, 3] *= 0.6
        img = render_target(BOARD, fisheye, T, RenderOptions(blur_sigma_px=0.8), rng)
        detections.append(detect_target(img, BOARD))
    est = estimate_intrinsics(detections, 1000, 750, model="fisheye")
    assert est.intrinsics.dist.shape == (4,)
    np.testing.assert_allclose(est.intrinsics.K, fisheye.K, rtol=0.003, atol=0.5)
    assert est.rms_px < 0.1


def _exact_views(intr: Intrinsics, noise_px: float, seed: int) -> list[Detection]:
    rng = np.random.default_rng(seed)
    ids, pts = target_points(BOARD)
    return [Detection(corners_px=project_points(pts, T, intr) + rng.normal(0, noise_px,
                                                                         (len(pts), 2)),
                      points_target_m=pts, ids=ids) for T in views(15, rng)]


def test_k3_is_held_at_zero_when_the_views_do_not_call_for_it():
    lens = Intrinsics(TRUE.K, np.r_[TRUE.dist[:4], 0.0], TRUE.width, TRUE.height)
    est = estimate_intrinsics(_exact_views(lens, 0.1, 3), lens.width, lens.height)
    assert est.fixed == ("k3",)
    assert est.intrinsics.dist[4] == 0.0


def test_k3_is_fitted_when_the_lens_has_it_within_the_views():
    lens = Intrinsics(TRUE.K, np.r_[TRUE.dist[:4], -0.5], TRUE.width, TRUE.height)
    est = estimate_intrinsics(_exact_views(lens, 0.05, 3), lens.width, lens.height)
    assert est.fixed == ()
    assert est.intrinsics.dist[4] < -0.2
