"""Target detection: render-then-detect round trips, orientation, reasons, real data."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from solver.detection import detect_target, detect_target_with_reason, miscounted_squares_hint
from solver.intrinsics import estimate_intrinsics
from solver.pnp import solve_pnp
from solver.problem import Intrinsics, TargetSpec
from solver.projection import project_points
from solver.render import RenderOptions, render_target
from solver.targets import target_center
from solver.transforms import (
    make_transform,
    pose_to_transform,
    rotation_angle_deg,
    rotvec_to_matrix,
    transform_error,
)

DATASETS = Path(__file__).resolve().parents[2].parent / "shared" / "datasets"

CAMERA = Intrinsics(
    np.array([[900.0, 0, 515], [0, 903.0, 380], [0, 0, 1]]),
    np.array([-0.28, 0.11, 0.0008, -0.0006, -0.02]), 1024, 768,
)
BOARD = TargetSpec("checkerboard", squares_x=10, squares_y=7, square_size_m=0.03)
CHARUCO = TargetSpec("charuco", 7, 5, 0.04, 0.03, "DICT_5X5_100")
TAG = TargetSpec("apriltag", family="36h11", tag_id=10, size_m=0.048)
NOISY = RenderOptions(blur_sigma_px=1.0, noise_std=3.0, gain=0.8, offset=25, vignetting=0.2)


def facing_pose(spec, distance_m, in_plane_rad=0.0, tilt=(0.25, -0.2), shift_m=(0.0, 0.0)):
    """Target centre ahead of the camera, turned ``in_plane_rad`` about the view axis."""
    R = rotvec_to_matrix([0, 0, in_plane_rad]) @ rotvec_to_matrix([*tilt, 0.0])
    return make_transform(R, np.array([*shift_m, distance_m]) - R @ target_center(spec))


def corner_rms_px(detection, T, intrinsics=CAMERA) -> float:
    truth = project_points(detection.points_target_m, T, intrinsics)
    return float(np.sqrt(np.mean(np.sum((detection.corners_px - truth) ** 2, axis=1))))


@pytest.mark.parametrize("in_plane_rad", [0.0, 0.7, 2.4])
def test_checkerboard_corners_match_the_true_projection_without_noise(in_plane_rad):
    T = facing_pose(BOARD, 0.6, in_plane_rad)
    det = detect_target(render_target(BOARD, CAMERA, T), BOARD)
    assert det is not None and len(det) == 9 * 6
    assert corner_rms_px(det, T) < 0.1


@pytest.mark.parametrize("in_plane_rad", [0.3, -2.0])
def test_checkerboard_corners_stay_accurate_with_blur_noise_and_vignetting(in_plane_rad):
    T = facing_pose(BOARD, 0.7, in_plane_rad, tilt=(-0.4, 0.3))
    img = render_target(BOARD, CAMERA, T, NOISY, np.random.default_rng(7))
    det = detect_target(img, BOARD)
    assert det is not None
    assert corner_rms_px(det, T) < 0.3


@pytest.mark.parametrize("squares", [(10, 7), (7, 10), (9, 6), (6, 9)])
@pytest.mark.parametrize("in_plane_rad", [0.0, np.pi / 2, np.pi, -np.pi / 2, 2.3])
def test_pnp_on_a_checkerboard_detection_recovers_the_true_pose(squares, in_plane_rad):
    spec = TargetSpec("checkerboard", *squares, square_size_m=0.03)
    T = facing_pose(spec, 0.65, in_plane_rad)
    det = detect_target(render_target(spec, CAMERA, T), spec)
    assert det is not None
    deg, mm = transform_error(solve_pnp(det, CAMERA).T_camera_target, T)
    assert deg < 0.2 and mm < 1.0


def test_a_large_image_of_a_board_with_small_squares_is_found_and_refined():
    camera = Intrinsics(
        np.array([[1056.0, 0, 961], [0, 1056.5, 587], [0, 0, 1]]),
        np.array([-0.13, 0.105, 0.0001, 0.0007, -0.06]), 1920, 1200,
    )
    spec = TargetSpec("checkerboard", 25, 18, 0.015)
    T = facing_pose(spec, 0.8, 0.5, tilt=(0.3, -0.2))
    img = render_target(spec, camera, T, RenderOptions(blur_sigma_px=1.2, noise_std=3.0),
                        np.random.default_rng(0))
    det = detect_target(img, spec)
    assert det is not None and len(det) == 24 * 17
    assert corner_rms_px(det, T, camera) < 0.05


def test_bgr_and_gray_images_give_the_same_corners():
    T = facing_pose(BOARD, 0.6, 0.4)
    gray = render_target(BOARD, CAMERA, T)
    a = detect_target(gray, BOARD)
    b = detect_target(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), BOARD)
    np.testing.assert_allclose(a.corners_px, b.corners_px)


def test_a_16_bit_image_using_12_bits_detects_like_its_8_bit_version():
    T = facing_pose(BOARD, 0.6, 0.4)
    gray = render_target(BOARD, CAMERA, T)
    det = detect_target(gray.astype(np.uint16) * 16, BOARD)
    assert det is not None
    assert corner_rms_px(det, T) < 0.1


def test_a_blank_image_gives_none_and_says_the_board_was_not_found():
    det, reason = detect_target_with_reason(np.full((480, 640), 128, np.uint8), BOARD)
    assert det is None
    assert "board not found" in reason


def test_sensor_noise_that_passes_the_full_size_board_check_is_no_board():
    """A plain shaded scene with sensor noise (the simulated cell's frame with the target
    out of view): the noise passes ``checkChessboard`` at full size, so the small-squares
    branch of the search runs on it, and finds no board."""
    spec = TargetSpec("checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)
    ramp = np.linspace(60.0, 160.0, 1280)[None, :] + np.linspace(0.0, 30.0, 1024)[:, None]
    noise = np.random.default_rng(1).normal(0.0, 3.0, (1024, 1280))
    img = np.clip(ramp + noise, 0, 255).astype(np.uint8)
    assert cv2.checkChessboard(img, (8, 5))
    det, reason = detect_target_with_reason(img, spec)
    assert det is None
    assert "board not found" in reason


def test_a_checkerboard_half_out_of_view_gives_none_with_a_reason():
    T = facing_pose(BOARD, 0.6, 0.1, shift_m=(0.27, 0.0))
    img = render_target(BOARD, CAMERA, T)
    assert (img[:, -50:] < 50).any(), "part of the board must be in the image"
    det, reason = detect_target_with_reason(img, BOARD)
    assert det is None
    assert "board not found" in reason


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((480, 640), np.uint8),
        np.full((480, 640, 3), 255, np.uint8),
        np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8),
        np.zeros((3, 3), np.uint8),
        np.zeros((0, 0), np.uint8),
        np.zeros((0, 0, 3), np.float32),
        np.full((120, 160), np.nan),
        np.zeros((100, 100), np.uint16),
        np.zeros((50, 60, 4), np.uint8),
    ],
    ids=["black", "white_bgr", "noise", "tiny", "empty", "empty_float_bgr", "nan_float", "uint16",
         "bgra"],
)
@pytest.mark.parametrize("spec", [BOARD, CHARUCO, TAG], ids=["checkerboard", "charuco", "apriltag"])
def test_bad_image_content_gives_none_with_a_reason_and_never_raises(image, spec):
    det, reason = detect_target_with_reason(image, spec)
    assert det is None
    assert reason


def test_charuco_corners_and_ids_match_the_true_pose():
    T = facing_pose(CHARUCO, 0.6, 2.0)
    det = detect_target(render_target(CHARUCO, CAMERA, T), CHARUCO)
    assert det is not None and len(det) == 6 * 4
    assert corner_rms_px(det, T) < 0.1
    deg, mm = transform_error(solve_pnp(det, CAMERA).T_camera_target, T)
    assert deg < 0.2 and mm < 1.0


def test_a_charuco_board_partly_out_of_view_still_gives_its_visible_corners():
    T = facing_pose(CHARUCO, 0.5, 0.2, shift_m=(0.2, 0.0))
    img = render_target(CHARUCO, CAMERA, T, NOISY, np.random.default_rng(2))
    det = detect_target(img, CHARUCO)
    assert det is not None
    assert 6 <= len(det) < 24
    assert corner_rms_px(det, T) < 0.3


def test_a_charuco_board_with_too_few_visible_corners_says_how_many():
    T = facing_pose(CHARUCO, 0.5, 0.0, tilt=(0, 0), shift_m=(0.35, 0.0))
    det, reason = detect_target_with_reason(render_target(CHARUCO, CAMERA, T), CHARUCO)
    assert det is None
    assert reason.startswith("only ") and "of 24 corners" in reason


def test_apriltag_corners_are_subpixel_and_give_the_true_pose():
    T = facing_pose(TAG, 0.35, 2.6)
    det = detect_target(render_target(TAG, CAMERA, T), TAG)
    assert det is not None and det.ids.tolist() == [0, 1, 2, 3]
    assert corner_rms_px(det, T) < 0.1
    deg, mm = transform_error(solve_pnp(det, CAMERA).T_camera_target, T)
    assert deg < 0.3 and mm < 1.0


def test_apriltag_corners_stay_accurate_with_blur_and_noise():
    T = facing_pose(TAG, 0.4, -0.8, tilt=(0.5, 0.2))
    det = detect_target(render_target(TAG, CAMERA, T, NOISY, np.random.default_rng(3)), TAG)
    assert det is not None
    assert corner_rms_px(det, T) < 0.3


def test_another_apriltag_id_in_view_is_reported_by_id():
    other = TargetSpec("apriltag", family="36h11", tag_id=11, size_m=0.048)
    T = facing_pose(other, 0.4)
    det, reason = detect_target_with_reason(render_target(other, CAMERA, T), TAG)
    assert det is None
    assert reason.startswith("marker id 10 not found") and "11" in reason


# --------------------------------------------------------------------------- real data


def _load(name: str) -> tuple[dict, TargetSpec]:
    if not (DATASETS / name / "dataset.yaml").is_file():
        pytest.skip(f"real dataset {name} not available under {DATASETS}")
    data = yaml.safe_load((DATASETS / name / "dataset.yaml").read_text())
    t = data["target"]
    if t["type"] == "apriltag":
        spec = TargetSpec("apriltag", family=str(t["family"]), tag_id=int(t["id"]),
                          size_m=float(t["size_m"]))
    else:
        spec = TargetSpec(t["type"], int(t["squares_x"]), int(t["squares_y"]),
                          float(t["square_size_m"]))
    return data, spec


def _assert_orientation_consistent(data: dict, samples: list[dict], detections, intrinsics):
    """Relative rotation angles between views must equal the robot's.

    For both setups ``R_ct_i^T R_ct_j`` is conjugate to ``R_bf_i^T R_bf_j`` (or
    its inverse), so their angles agree; a view whose board is flipped by 180°
    or mirrored breaks that by tens of degrees.
    """
    T_ct = [solve_pnp(d, intrinsics).T_camera_target for d in detections]
    for T in T_ct:
        assert T[2, 2] > 0, "target z must point away from the camera"
    T_bf = [pose_to_transform(s["tcp_pose"]) for s in samples]
    diffs = [
        abs(
            rotation_angle_deg(T_ct[i][:3, :3].T @ T_ct[j][:3, :3])
            - rotation_angle_deg(T_bf[i][:3, :3].T @ T_bf[j][:3, :3])
        )
        for i in range(len(T_ct)) for j in range(i + 1, len(T_ct))
    ]
    assert np.median(diffs) < 1.0 and max(diffs) < 5.0


@pytest.mark.parametrize("name", ["visp-franka-eye-in-hand", "visp-franka-eye-to-hand"])
def test_every_visp_image_detects_with_a_consistent_orientation(name):
    data, spec = _load(name)
    folder = DATASETS / name
    detections = []
    for s in data["samples"]:
        det, reason = detect_target_with_reason(cv2.imread(str(folder / s["image"])), spec)
        assert det is not None, f"{s['image']}: {reason}"
        detections.append(det)
    cam = data["camera"]
    intrinsics = Intrinsics(cam["K"], cam["dist"], cam["width"], cam["height"])
    _assert_orientation_consistent(data, data["samples"], detections, intrinsics)


def test_rwhe_images_detect_with_a_consistent_orientation():
    data, spec = _load("rwhe-kuka2-eye-in-hand")
    folder = DATASETS / "rwhe-kuka2-eye-in-hand"
    samples = data["samples"][::5]
    detections = []
    for s in samples:
        det, reason = detect_target_with_reason(
            cv2.imread(str(folder / s["image"]), cv2.IMREAD_GRAYSCALE), spec
        )
        assert det is not None, f"{s['image']}: {reason}"
        assert len(det) == 24 * 17
        detections.append(det)
    cam = data["camera"]
    est = estimate_intrinsics(detections, cam["width"], cam["height"])
    assert est.rms_px < 0.3
    _assert_orientation_consistent(data, samples, detections, est.intrinsics)


def test_squares_typed_as_inner_corners_get_a_hint_to_the_square_counts():
    image = render_target(BOARD, CAMERA, facing_pose(BOARD, 0.6))
    typed = TargetSpec("checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)
    det, why = detect_target_with_reason(image, typed)
    assert det is None and "9x6-square board" in why
    hint = miscounted_squares_hint(image, typed)
    assert "10x7 squares" in hint and "squares_x: 10, squares_y: 7" in hint
    assert "not the inner corners" in hint


def test_a_board_that_is_not_in_view_gets_no_square_count_hint():
    blank = np.full((CAMERA.height, CAMERA.width), 128, np.uint8)
    assert miscounted_squares_hint(blank, BOARD) == ""
