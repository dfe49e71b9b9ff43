"""The printed pattern of a calibration target as black rectangles.

:func:`target_pattern` returns every black area of a target (squares, marker
cells) as axis-aligned rectangles in the target frame of
:mod:`solver.targets` (x right, y down as printed; metres), together with the
extent of the pattern and the white margin (quiet zone) the detector needs
around it. A printer or renderer fills the rectangles black on white; the
result is the target that :func:`solver.detection.detect_target` finds, with
the feature ids and positions of :func:`solver.targets.target_points`.

Marker bits come from OpenCV's dictionaries (``generateImageMarker`` with one
pixel per cell) and ChArUco marker placement from OpenCV's own board
(``CharucoBoard.getObjPoints``/``getIds``), so the vector pattern is the one
OpenCV's ``generateImage`` draws, only exact at any scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from solver.problem import TargetSpec
from solver.targets import aruco_dictionary, charuco_board, marker_cells, validate_target
from solver.transforms import Array

QUIET_ZONE_SQUARES = 1.0
QUIET_ZONE_CELLS = 2.0


@dataclass
class TargetPattern:
    """Black areas of a printed target.

    Attributes
    ----------
    rects_m : (N, 4) black rectangles ``x0, y0, x1, y1`` in the target frame [m].
    extent_m : ``(x0, y0, x1, y1)`` of the patterned area (squares or marker) [m].
    quiet_m : white margin to keep around ``extent_m`` [m].
    """

    rects_m: Array
    extent_m: tuple[float, float, float, float]
    quiet_m: float


def _cell_runs(black: np.ndarray) -> list[tuple[int, int, int]]:
    """Horizontal runs ``(row, col0, col1)`` (col1 exclusive) of True cells."""
    runs = []
    for r, row in enumerate(np.asarray(black, bool)):
        padded = np.concatenate([[False], row, [False]])
        edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
        runs.extend((r, int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True))
    return runs


def marker_black_cells(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    """(c, c) bool, True where marker ``marker_id`` is black, border included,
    row 0 at the top as printed (``c`` = dictionary marker size + 2)."""
    cells = int(dictionary.markerSize) + 2
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells, borderBits=1)
    return np.asarray(img) < 128


def _marker_rects(black: np.ndarray, x0: float, y0: float, side: float) -> list[list[float]]:
    cell = side / black.shape[0]
    return [
        [x0 + a * cell, y0 + r * cell, x0 + b * cell, y0 + (r + 1) * cell]
        for r, a, b in _cell_runs(black)
    ]


def target_pattern(spec: TargetSpec) -> TargetPattern:
    """The black rectangles of ``spec`` in its target frame (see module doc).

    Checkerboard: square ``(a, b)`` (column, row from the top-left outer
    square) is black iff ``a + b`` is even. ChArUco: the squares OpenCV's
    board leaves without a marker are black; every marker is drawn in its
    square. AprilTag: marker ``tag_id`` with its black border, origin at its
    top-left corner. Raises ``ValueError`` for a bad spec.
    """
    validate_target(spec)
    if spec.type == "apriltag":
        side = float(spec.size_m)
        black = marker_black_cells(aruco_dictionary(spec), int(spec.tag_id))
        rects = _marker_rects(black, 0.0, 0.0, side)
        quiet = QUIET_ZONE_CELLS * side / marker_cells(spec)
        return TargetPattern(np.asarray(rects, float), (0.0, 0.0, side, side), quiet)
    s = float(spec.square_size_m)
    nx, ny = int(spec.squares_x), int(spec.squares_y)
    extent = (-s, -s, (nx - 1) * s, (ny - 1) * s)
    rects: list[list[float]] = []
    if spec.type == "checkerboard":
        for b in range(ny):
            for a in range(nx):
                if (a + b) % 2 == 0:
                    rects.append([(a - 1) * s, (b - 1) * s, a * s, b * s])
        return TargetPattern(np.asarray(rects, float), extent, QUIET_ZONE_SQUARES * s)
    board = charuco_board(spec)
    dictionary = aruco_dictionary(spec)
    with_marker = np.zeros((ny, nx), bool)
    for corners, marker_id in zip(board.getObjPoints(), np.ravel(board.getIds()), strict=True):
        c = np.asarray(corners, float).reshape(-1, 3)[:, :2]
        x0, y0 = c.min(axis=0)
        side = float(np.max(c.max(axis=0) - c.min(axis=0)))
        a, b = int(np.floor(c[:, 0].mean() / s)), int(np.floor(c[:, 1].mean() / s))
        with_marker[b, a] = True
        rects.extend(
            _marker_rects(marker_black_cells(dictionary, int(marker_id)), x0 - s, y0 - s, side)
        )
    for b in range(ny):
        for a in range(nx):
            if not with_marker[b, a]:
                rects.append([(a - 1) * s, (b - 1) * s, a * s, b * s])
    return TargetPattern(np.asarray(rects, float), extent, QUIET_ZONE_SQUARES * s)
