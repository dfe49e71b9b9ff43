"""The vector pattern of a target is OpenCV's own pattern, at any scale."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from solver.problem import TargetSpec
from solver.target_pattern import target_pattern
from solver.targets import charuco_board

PX_PER_M = 14000.0  # 30 px per marker cell, 280 px per square: no rounding


def _raster(spec: TargetSpec, px_per_m: float) -> np.ndarray:
    """The pattern's black rectangles filled on white, origin at the extent's corner."""
    pattern = target_pattern(spec)
    x0, y0, x1, y1 = pattern.extent_m
    w, h = round((x1 - x0) * px_per_m), round((y1 - y0) * px_per_m)
    img = np.full((h, w), 255, np.uint8)
    for a, b, c, d in pattern.rects_m:
        ia, ib = round((a - x0) * px_per_m), round((b - y0) * px_per_m)
        ic, id_ = round((c - x0) * px_per_m), round((d - y0) * px_per_m)
        img[ib:id_, ia:ic] = 0
    return img


def test_charuco_pattern_is_what_opencv_draws() -> None:
    spec = TargetSpec(type="charuco", squares_x=7, squares_y=5, square_size_m=0.02,
                      marker_size_m=0.015, dictionary="DICT_5X5_100")
    mine = _raster(spec, PX_PER_M)
    board = charuco_board(spec)
    theirs = board.generateImage((mine.shape[1], mine.shape[0]), marginSize=0, borderBits=1)
    assert np.array_equal(mine, theirs)


def test_apriltag_pattern_is_the_dictionary_marker() -> None:
    spec = TargetSpec(type="apriltag", family="36h11", tag_id=7, size_m=0.08)
    mine = _raster(spec, 100.0)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    theirs = cv2.aruco.generateImageMarker(dictionary, 7, 8, borderBits=1)
    assert np.array_equal(mine, cv2.resize(theirs, (8, 8), interpolation=cv2.INTER_NEAREST))


def test_checkerboard_top_left_square_is_black_and_the_origin_an_inner_corner() -> None:
    spec = TargetSpec(type="checkerboard", squares_x=5, squares_y=4, square_size_m=0.01)
    pattern = target_pattern(spec)
    assert pattern.extent_m == pytest.approx((-0.01, -0.01, 0.04, 0.03))
    assert len(pattern.rects_m) == 10
    assert [-0.01, -0.01, 0.0, 0.0] in pattern.rects_m.round(9).tolist()
    assert [0.0, 0.0, 0.01, 0.01] in pattern.rects_m.round(9).tolist()
