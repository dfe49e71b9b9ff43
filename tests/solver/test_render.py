"""Synthetic target images: geometry through the lens, the printed pattern, effects."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from solver.detection import detect_target
from solver.problem import Intrinsics, TargetSpec
from solver.projection import project_points
from solver.render import (
    ImageFormation,
    RenderOptions,
    defocus_sigma_px,
    form_image,
    render_target,
    target_texture,
)
from solver.targets import charuco_board, target_center
from solver.transforms import make_transform, rotvec_to_matrix

BOARD = TargetSpec("checkerboard", squares_x=8, squares_y=5, square_size_m=0.04)
CHARUCO = TargetSpec("charuco", 6, 5, 0.04, 0.03, "DICT_5X5_100")
TAG = TargetSpec("apriltag", family="36h11", tag_id=10, size_m=0.048)
PINHOLE = Intrinsics(np.array([[800.0, 0, 400], [0, 800.0, 300], [0, 0, 1]]), np.zeros(5), 800, 600)
DISTORTED = Intrinsics(
    np.array([[800.0, 0, 405], [0, 805.0, 296], [0, 0, 1]]),
    np.array([-0.32, 0.14, 0.001, -0.001, -0.03]), 800, 600,
)


def facing_pose(spec: TargetSpec, distance_m: float, rotvec=(0.0, 0.0, 0.0), shift_m=(0, 0)):
    """Target centre on the optical axis (plus shift), printed face towards the camera."""
    R = rotvec_to_matrix(rotvec)
    return make_transform(R, np.array([*shift_m, distance_m]) - R @ target_center(spec))


def square_centres(spec: TargetSpec) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 3) of all squares and whether each is printed black."""
    s = spec.square_size_m
    b, a = np.mgrid[0:spec.squares_y, 0:spec.squares_x]
    pts = np.stack([(a.ravel() - 0.5) * s, (b.ravel() - 0.5) * s, np.zeros(a.size)], axis=1)
    return pts, ((a + b) % 2 == 0).ravel()


def test_the_same_inputs_and_seed_give_the_same_image():
    T = facing_pose(BOARD, 0.6, (0.2, -0.1, 0.3))
    opts = RenderOptions(blur_sigma_px=0.7, noise_std=3.0)
    a = render_target(BOARD, DISTORTED, T, opts, np.random.default_rng(4))
    b = render_target(BOARD, DISTORTED, T, opts, np.random.default_rng(4))
    assert a.shape == (600, 800) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)


def test_every_square_appears_with_its_printed_colour_where_the_lens_projects_it():
    T = facing_pose(BOARD, 0.45, (0.25, -0.2, 0.4))
    img = render_target(BOARD, DISTORTED, T)
    centres, black = square_centres(BOARD)
    px = np.rint(project_points(centres, T, DISTORTED)).astype(int)
    values = img[px[:, 1], px[:, 0]]
    assert np.all(values[black] < 30)
    assert np.all(values[~black] > 225)


def test_a_smaller_image_is_a_crop_of_a_larger_one_with_the_same_camera_matrix():
    T = facing_pose(BOARD, 0.45, (0.1, 0.2, -0.3), shift_m=(0.02, 0.1))
    small = render_target(BOARD, Intrinsics(DISTORTED.K, DISTORTED.dist, 803, 597), T)
    large = render_target(BOARD, Intrinsics(DISTORTED.K, DISTORTED.dist, 900, 700), T)
    assert small.std() > 50
    assert np.abs(small.astype(int) - large[:597, :803]).max() <= 1


def test_the_first_inner_corner_has_a_black_square_towards_the_second_row_and_column():
    T = facing_pose(BOARD, 0.6)
    img = render_target(BOARD, PINHOLE, T)
    s = BOARD.square_size_m
    probes = np.array([[0.3 * s, 0.3 * s, 0], [-0.3 * s, 0.3 * s, 0], [0.3 * s, -0.3 * s, 0]])
    px = np.rint(project_points(probes, T, PINHOLE)).astype(int)
    assert img[px[0, 1], px[0, 0]] == 0
    assert img[px[1, 1], px[1, 0]] == 255
    assert img[px[2, 1], px[2, 0]] == 255


def test_a_white_margin_of_one_square_surrounds_the_pattern_on_the_background():
    T = facing_pose(BOARD, 0.6)
    img = render_target(BOARD, PINHOLE, T, RenderOptions(background=90))
    s = BOARD.square_size_m
    probes = np.array([[-1.5 * s, 0.5 * s, 0], [-2.5 * s, 0.5 * s, 0]])
    px = np.rint(project_points(probes, T, PINHOLE)).astype(int)
    assert img[px[0, 1], px[0, 0]] == 255
    assert img[px[1, 1], px[1, 0]] == 90


def test_a_straight_edge_is_area_sampled_at_its_projected_position():
    T = facing_pose(BOARD, 0.6, shift_m=(0.000137, 0.0))
    img = render_target(BOARD, PINHOLE, T).astype(float) / 255.0
    s = BOARD.square_size_m
    edge_x = project_points([[0.0, 0.5 * s, 0]], T, PINHOLE)[0]
    row = int(round(edge_x[1]))
    c0 = int(edge_x[0]) - 10
    white_length = img[row, c0:c0 + 21].sum()
    assert img[row, c0] == 1.0 and img[row, c0 + 20] == 0.0
    np.testing.assert_allclose(white_length, edge_x[0] - (c0 - 0.5), atol=0.01)


def test_a_target_turned_away_from_the_camera_is_not_drawn():
    T = facing_pose(BOARD, 0.6, (np.pi, 0.0, 0.0))
    img = render_target(BOARD, PINHOLE, T, RenderOptions(background=77))
    assert np.all(img == 77)


def test_parts_of_the_target_outside_the_view_simply_do_not_appear():
    T = facing_pose(BOARD, 0.5, shift_m=(0.25, 0.0))
    img = render_target(BOARD, PINHOLE, T, RenderOptions(background=100))
    assert img.shape == (600, 800)
    left = project_points(target_center(BOARD)[None] - [0.08, 0, 0], T, PINHOLE)[0]
    assert left[0] < 800 and (img[:, -5:] != 100).any()
    assert (img[:, :100] == 100).all()


def test_occlusion_boxes_are_painted_flat_background():
    T = facing_pose(BOARD, 0.5)
    img = render_target(BOARD, PINHOLE, T, RenderOptions(occlusion=[(300, 200, 120, 80)]))
    assert np.all(img[200:280, 300:420] == 100)
    assert img[200:280, 280:300].std() > 10 or img[180:200, 300:420].std() > 10


def test_gain_and_offset_scale_the_printed_levels():
    T = facing_pose(BOARD, 0.45)
    img = render_target(BOARD, PINHOLE, T, RenderOptions(gain=0.6, offset=30))
    centres, black = square_centres(BOARD)
    px = np.rint(project_points(centres, T, PINHOLE)).astype(int)
    values = img[px[:, 1], px[:, 0]].astype(float)
    np.testing.assert_allclose(values[black], 30, atol=1)
    np.testing.assert_allclose(values[~black], 0.6 * 255 + 30, atol=1)


def test_noise_has_the_requested_standard_deviation():
    T = facing_pose(BOARD, 0.6, (np.pi, 0.0, 0.0))
    img = render_target(BOARD, PINHOLE, T, RenderOptions(noise_std=6.0), np.random.default_rng(1))
    assert abs(img.astype(float).std() - 6.0) < 0.2
    assert abs(img.astype(float).mean() - 100.0) < 0.2


def test_vignetting_darkens_the_image_corners_by_the_given_fraction():
    T = facing_pose(BOARD, 0.6, (np.pi, 0.0, 0.0))
    img = render_target(BOARD, PINHOLE, T, RenderOptions(background=200, vignetting=0.3))
    assert img[300, 400] == 200
    assert abs(int(img[0, 0]) - 140) <= 1


def test_blur_spreads_an_edge_over_more_pixels():
    T = facing_pose(BOARD, 0.6, (0.0, 0.0, 0.3))
    sharp = render_target(BOARD, PINHOLE, T, RenderOptions(background=255))
    blurred = render_target(BOARD, PINHOLE, T, RenderOptions(background=255, blur_sigma_px=2.0))

    def grey(img: np.ndarray) -> int:
        return int(((img > 20) & (img < 235)).sum())

    assert grey(blurred) > 2 * grey(sharp)


def test_texture_map_puts_target_metres_on_texel_boundaries():
    tex, H = target_texture(BOARD, px_per_m=1000.0)
    n = 40
    assert tex.shape == ((BOARD.squares_y + 2) * n, (BOARD.squares_x + 2) * n)
    origin = H @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(origin[:2], [2 * n - 0.5, 2 * n - 0.5])
    r, c = 2 * n, 2 * n
    assert tex[r, c] == 0 and tex[r - 1, c] == 255 and tex[r, c - 1] == 255
    assert tex[r - 1, c - 1] == 0
    assert tex[0, :].min() == 255 and tex[:, 0].min() == 255


def test_charuco_texture_is_opencvs_board_image_with_a_margin():
    tex, H = target_texture(CHARUCO, px_per_m=1000.0)
    n = int(round(H[0, 0] * CHARUCO.square_size_m))
    board = charuco_board(CHARUCO).generateImage(
        (CHARUCO.squares_x * n, CHARUCO.squares_y * n), marginSize=0, borderBits=1
    )
    np.testing.assert_array_equal(tex[n:-n, n:-n], board)


def test_apriltag_texture_is_the_opencv_marker_with_a_one_cell_margin():
    tex, H = target_texture(TAG, px_per_m=1000.0)
    n = int(round(H[0, 0] * TAG.size_m / 8))
    marker = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 10, 8 * n, borderBits=1
    )
    np.testing.assert_array_equal(tex[n:-n, n:-n], marker)
    assert tex.shape == (10 * n, 10 * n)


# --- the physical image formation -------------------------------------------------------

SIM_CAMERA = Intrinsics(np.array([[1400.0, 0, 642.5], [0, 1400.0, 508.0], [0, 0, 1]]),
                        np.array([-0.08, 0.06, 0.0004, -0.0003, 0.0]), 1280, 1024)
SIM_BOARD = TargetSpec("checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)


def _flat(formation: ImageFormation, level: float = 255.0, size: int = 200) -> np.ndarray:
    albedo = np.full((size, size), level, np.float32)
    intr = Intrinsics(np.array([[800.0, 0, size / 2], [0, 800.0, size / 2], [0, 0, 1]]),
                      np.zeros(5), size, size)
    return form_image(albedo, intr, np.full((size, size), formation.focus_distance_m,
                                            np.float32), formation, np.random.default_rng(3))


def test_ideal_formation_is_the_bare_sampled_pattern():
    T = facing_pose(BOARD, 0.6, (0.2, -0.1, 0.3))
    bare = render_target(BOARD, DISTORTED, T)
    ideal = render_target(BOARD, DISTORTED, T, formation=ImageFormation(ideal=True))
    np.testing.assert_array_equal(ideal, bare)


def test_physical_images_repeat_with_the_seed_and_differ_without_it():
    T = facing_pose(BOARD, 0.6, (0.2, -0.1, 0.3))
    f = ImageFormation()
    a = render_target(BOARD, DISTORTED, T, rng=np.random.default_rng(5), formation=f)
    b = render_target(BOARD, DISTORTED, T, rng=np.random.default_rng(5), formation=f)
    c = render_target(BOARD, DISTORTED, T, rng=np.random.default_rng(6), formation=f)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_defocus_is_the_lens_blur_at_the_focus_distance_and_grows_on_both_sides():
    f = ImageFormation(focus_distance_m=0.65, lens_blur_sigma_px=0.6)
    z = np.array([0.3, 0.45, 0.65, 0.9, 2.0])
    sigma = defocus_sigma_px(z, 1400.0, f)
    assert sigma[2] == pytest.approx(0.6)
    assert sigma[0] > sigma[1] > sigma[2] and sigma[4] > sigma[3] > sigma[2]


def test_defocus_follows_the_thin_lens_circle_of_confusion():
    f = ImageFormation(focus_distance_m=1.0, lens_blur_sigma_px=0.0, f_number=2.0,
                       pixel_pitch_m=5e-6)
    focal_m = 1000 * 5e-6
    coc_m = (focal_m / 2.0) * focal_m * 0.5 / (0.5 * (1.0 - focal_m))
    assert defocus_sigma_px(0.5, 1000.0, f) == pytest.approx(coc_m / 5e-6 / 4)


def test_photon_and_read_noise_are_those_of_the_electron_counts():
    f = ImageFormation(white_e=2000.0, full_scale_e=4000.0, read_noise_e=10.0, gamma=1.0,
                       vignetting=0.0, texture=0.0, white_reflectance=0.85)
    img = _flat(f).astype(float)
    electrons = img * 4000.0 / 255.0
    assert electrons.mean() == pytest.approx(2000.0, rel=0.01)
    quantisation = (4000.0 / 255.0) ** 2 / 12
    assert electrons.var() == pytest.approx(2000.0 + 100.0 + quantisation, rel=0.1)


def test_gamma_encodes_the_linear_signal():
    f = ImageFormation(white_e=1000.0, full_scale_e=4000.0, read_noise_e=0.0, gamma=2.2,
                       vignetting=0.0, texture=0.0)
    assert _flat(f).mean() == pytest.approx(255.0 * 0.25 ** (1 / 2.2), abs=0.5)


def test_vignetting_darkens_the_corners_by_its_fraction():
    f = ImageFormation(white_e=3000.0, read_noise_e=0.0, gamma=1.0, vignetting=0.4, texture=0.0)
    img = _flat(f, size=201).astype(float)
    centre, corner = img[95:106, 95:106].mean(), img[:5, :5].mean()
    assert corner / centre == pytest.approx(0.6, abs=0.03)


def test_motion_blur_smears_an_edge_along_the_motion_only():
    albedo = np.zeros((60, 60), np.float32)
    albedo[:, 30:] = 255.0
    intr = Intrinsics(np.array([[800.0, 0, 30], [0, 800.0, 30], [0, 0, 1]]), np.zeros(5), 60, 60)
    f = ImageFormation(lens_blur_sigma_px=0.0, read_noise_e=0.0, white_e=1e6, full_scale_e=1.2e6,
                       gamma=1.0, vignetting=0.0, texture=0.0)
    depth = np.full((60, 60), f.focus_distance_m, np.float32)

    def ramp_width(img: np.ndarray) -> int:
        row = img[30].astype(float)
        lo, hi = row[:20].mean(), row[40:].mean()
        return int(np.sum((row > lo + 0.05 * (hi - lo)) & (row < hi - 0.05 * (hi - lo))))

    across = form_image(albedo, intr, depth, f, np.random.default_rng(0), motion_px=(6.0, 0.0))
    along = form_image(albedo, intr, depth, f, np.random.default_rng(0), motion_px=(0.0, 6.0))
    assert ramp_width(across) >= 5
    assert ramp_width(along) <= 1


def _corner_rms_px(image, T) -> float:
    det = detect_target(image, SIM_BOARD)
    assert det is not None
    truth = project_points(det.points_target_m, T, SIM_CAMERA)
    return float(np.sqrt(np.mean((det.corners_px - truth) ** 2)))


@pytest.mark.parametrize(("distance_m", "rotvec"), [
    (0.5, (0.3, 0.2, 0.1)), (0.7, (-0.5, 0.3, 0.4)), (0.9, (0.1, -0.7, -0.2)),
])
def test_default_images_have_the_corner_noise_of_real_cameras(distance_m, rotvec):
    T = facing_pose(SIM_BOARD, distance_m, rotvec)
    rng = np.random.default_rng(11)
    image = render_target(SIM_BOARD, SIM_CAMERA, T, rng=rng, formation=ImageFormation())
    assert 0.03 <= _corner_rms_px(image, T) <= 0.5


def test_ideal_images_have_exact_corners():
    T = facing_pose(SIM_BOARD, 0.7, (-0.5, 0.3, 0.4))
    image = render_target(SIM_BOARD, SIM_CAMERA, T, formation=ImageFormation(ideal=True))
    assert _corner_rms_px(image, T) < 0.02
