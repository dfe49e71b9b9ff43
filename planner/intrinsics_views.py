"""Views of the target for calibrating the camera's intrinsics.

Zhang's method needs the target at several orientations (for the focal
lengths) and features over the whole image, corners and borders included
(for the principal point and the distortion, which shows most there).
:func:`intrinsics_view_candidates` places the target, in the camera frame,
at every anchor of a 3x3 grid over the image (corners, border middles,
centre) pushed as far out as the margin allows, at several distances and at
tilts about the image's x and y axes; :func:`select_views` picks, greedily,
the views that add the most coverage cells not seen yet, mixing the tilts.
Pure: poses in, poses out; reachability and safety are the caller's checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.visibility import predict_view
from solver.problem import Intrinsics, TargetSpec
from solver.targets import target_center
from solver.transforms import Array, make_transform, rotvec_to_matrix

ANCHORS = (0.0, 0.5, 1.0)
SELECTION_GRID = (9, 12)


@dataclass
class IntrinsicsView:
    """A planned ``T_camera_target`` (4x4, m) and what it shows.

    ``tilt`` names the tilt (``"flat"``, ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``);
    ``corners_px`` the predicted features (distorted) [px].
    """

    T_camera_target: Array
    tilt: str
    distance_m: float
    corners_px: Array


def _place(intr: Intrinsics, spec: TargetSpec, R: Array, d: float, anchor: tuple[float, float],
           margin_px: float) -> Array | None:
    """The pose of rotation ``R`` at depth ``d`` whose centre is as close to
    the image point ``anchor`` (fractions of the size) as the margin allows."""
    K = intr.K
    centre = target_center(spec)
    target_uv = np.array([anchor[0] * (intr.width - 1), anchor[1] * (intr.height - 1)])
    middle = np.array([(intr.width - 1) / 2, (intr.height - 1) / 2])

    def pose(f: float) -> Array:
        u, v = middle + f * (target_uv - middle)
        ray = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        return make_transform(R, d * ray - R @ centre)

    def fits(f: float) -> bool:
        view = predict_view(intr, spec, pose(f))
        return view.in_view and view.margin_px >= margin_px

    if fits(1.0):
        return pose(1.0)
    if not fits(0.0):
        return None
    lo, hi = 0.0, 1.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return pose(lo)


def intrinsics_view_candidates(
    intrinsics: Intrinsics,
    spec: TargetSpec,
    distances_m: tuple[float, ...],
    tilt_deg: float = 30.0,
    margin_px: float = 20.0,
) -> list[IntrinsicsView]:
    """Candidate target poses over the image (see the module doc).

    The target faces the camera (its z along the optical axis) and is tilted
    by ``tilt_deg`` about the camera's x or y axis, or not at all; each
    candidate keeps every feature and the printed outline ``margin_px``
    inside the image as predicted with ``intrinsics``.
    """
    tilts = {"flat": np.zeros(3), "+x": [1, 0, 0], "-x": [-1, 0, 0], "+y": [0, 1, 0],
             "-y": [0, -1, 0]}
    out = []
    for d in distances_m:
        for name, axis in tilts.items():
            R = rotvec_to_matrix(np.radians(tilt_deg) * np.asarray(axis, float))
            for av in ANCHORS:
                for au in ANCHORS:
                    T = _place(intrinsics, spec, R, float(d), (au, av), margin_px)
                    if T is None:
                        continue
                    corners = predict_view(intrinsics, spec, T).corners_px
                    out.append(IntrinsicsView(T, name, float(d), corners))
    return out


def _cells(corners: Array, intr: Intrinsics, shape: tuple[int, int]) -> set[tuple[int, int]]:
    rows, cols = shape
    i = np.clip((corners[:, 1] / intr.height * rows).astype(int), 0, rows - 1)
    j = np.clip((corners[:, 0] / intr.width * cols).astype(int), 0, cols - 1)
    return set(zip(i.tolist(), j.tolist(), strict=True))


def select_views(
    views: list[IntrinsicsView], intrinsics: Intrinsics, n: int,
    grid: tuple[int, int] = SELECTION_GRID,
) -> list[IntrinsicsView]:
    """Up to ``n`` views, greedily: most new coverage cells first (ties: the
    tilt used least so far), then, when coverage is full, tilts and distances
    in turn, so every orientation is seen across the image."""
    chosen: list[IntrinsicsView] = []
    covered: set[tuple[int, int]] = set()
    cells = [_cells(v.corners_px, intrinsics, grid) for v in views]
    left = list(range(len(views)))
    used: dict[tuple[str, float], int] = {}
    while left and len(chosen) < n:
        scores = [
            (len(cells[k] - covered), -used.get((views[k].tilt, views[k].distance_m), 0))
            for k in left
        ]
        best = left[max(range(len(left)), key=scores.__getitem__)]
        key = (views[best].tilt, views[best].distance_m)
        used[key] = used.get(key, 0) + 1
        chosen.append(views[best])
        covered |= cells[best]
        left.remove(best)
    return chosen
