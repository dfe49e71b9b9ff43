"""Views of the target for calibrating the camera's intrinsics.

Zhang's method needs the target at several orientations (for the focal
lengths) and features over the whole image, corners and borders included
(for the principal point and the distortion, which shows most there).
:func:`intrinsics_view_candidates` places the target, in the camera frame,
at every anchor of a 3x3 grid over the image (corners, border middles,
centre) pushed as far out as the margin allows, at several distances and at
tilts about the image's x and y axes; :func:`select_views` picks, greedily,
the views that most lower the worst predicted error of the fitted distortion
anywhere on the image.

Information model
-----------------
The fit (Zhang's: ``K``, the distortion and one pose per view) is linearised
at the planning intrinsics: view ``k`` gives the intrinsics the information
``S_k = J_iᵀ J_i - J_iᵀ J_p (J_pᵀ J_p)⁻¹ J_pᵀ J_i`` [1/σ²] (its pose ``J_p``
eliminated, a Schur complement), with ``J_i``, ``J_p`` the Jacobians of its
corners [px] by the intrinsics and by the pose, and ``σ`` the corner noise
[px per coordinate]. The error of the distortion's effect at a pixel ``u`` is
``E(u) δd``: the change of the projection of ``u``'s ray by the distortion
coefficients, less what a principal point shift and a camera rotation explain
(:func:`solver.intrinsics_report.distortion_effect_difference`). Its predicted
1-sigma is ``sqrt(diag(E C_dd Eᵀ))`` with ``C_dd`` the distortion block of
``σ² (P0 + Σ S_k)⁻¹`` (``P0`` a weak prior). Each step adds the unused view that
gives the smallest largest 1-sigma over a grid on the image, its corners and
borders included. Coverage comes first: while a view would put features in
cells of a ``COVERAGE_GRID`` over the image that no chosen view reaches, the
one adding the most such cells is taken (ties: the information rule), so the
corners and borders are seen before views are added for accuracy alone.
Pure: poses in, poses out; reachability and safety are the caller's checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from planner.visibility import predict_view
from solver.intrinsics_report import coverage_grid
from solver.problem import Intrinsics, TargetSpec
from solver.targets import target_center, target_points
from solver.transforms import Array, make_transform, matrix_to_rotvec, rotvec_to_matrix

ANCHORS = (0.0, 0.5, 1.0)
CORNER_SIGMA_PX = 0.06
EVALUATION_GRID = (13, 16)
COVERAGE_GRID = (9, 12)
_PRIOR_SIGMA = {"f": 0.2, "c": 0.1, "dist": 1.0}


@dataclass
class IntrinsicsView:
    """A planned ``T_camera_target`` (4x4, m) and what it shows.

    ``tilt`` names the tilt (``"flat"``, ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``);
    ``corners_px`` the predicted features (distorted) [px];
    ``points_target_m`` (N, 3) the same features in the target frame [m].
    """

    T_camera_target: Array
    tilt: str
    distance_m: float
    corners_px: Array
    points_target_m: Array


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
    points = target_points(spec)[1]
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
                    out.append(IntrinsicsView(T, name, float(d), corners, points))
    return out


@dataclass
class ViewSelection:
    """Views chosen for the intrinsics and what they are expected to give.

    Attributes
    ----------
    views : the chosen views, in the order they were picked.
    predicted_px : (rows, cols) predicted 1-sigma [px] of the error of the
        fitted distortion's effect on the evaluation grid over the image
        (top-left pixel first, the last row and column on the image's border),
        for corners with ``corner_sigma_px`` of noise.
    corner_sigma_px : the corner noise assumed [px per coordinate].
    """

    views: list[IntrinsicsView]
    predicted_px: Array
    corner_sigma_px: float

    @property
    def predicted_max_px(self) -> float:
        """The largest predicted 1-sigma over the image [px]."""
        return float(np.max(self.predicted_px)) if self.predicted_px.size else float("inf")


def _intrinsics_vector(intr: Intrinsics) -> tuple[Array, Array]:
    K = np.asarray(intr.K, float)
    dist = np.ravel(intr.dist).astype(float)
    if intr.model == "fisheye":  # planned as the plumb_bob lens of the same radial terms
        dist = np.zeros(5)
    return K, dist


def _view_information(view: IntrinsicsView, K: Array, dist: Array) -> Array:
    """``S_k`` of the module doc (unit corner noise), over ``(fx, fy, cx, cy,
    dist...)``."""
    T = np.asarray(view.T_camera_target, float)
    _, J = cv2.projectPoints(np.asarray(view.points_target_m, float).reshape(-1, 1, 3),
                             matrix_to_rotvec(T[:3, :3]), T[:3, 3], K, dist)
    Jp, Ji = J[:, :6], J[:, 6:10 + len(dist)]
    B = Ji.T @ Jp
    return Ji.T @ Ji - B @ np.linalg.solve(Jp.T @ Jp, B.T)


def distortion_effect_operator(intrinsics: Intrinsics, grid: tuple[int, int] = EVALUATION_GRID
                               ) -> Array:
    """``E`` of the module doc: (2 * rows * cols, n_dist) [px per unit
    coefficient], the change of the projection of the rays of a grid of
    pixels over the whole image (corners included, row-major) by each
    distortion coefficient, less its best principal-point-and-rotation fit."""
    K, dist = _intrinsics_vector(intrinsics)
    rows, cols = grid
    us = np.linspace(0, intrinsics.width - 1, cols)
    vs = np.linspace(0, intrinsics.height - 1, rows)
    pix = np.stack(np.meshgrid(us, vs), axis=-1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rays = cv2.undistortPoints(pix, K, dist, None, None, None, crit).reshape(-1, 2)
    pts = np.column_stack([rays, np.ones(len(rays))]).reshape(-1, 1, 3)
    _, J = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    Jd = J[:, 10:10 + len(dist)]
    gauge = np.hstack([J[:, 0:3], J[:, 8:10]])  # camera rotation, principal point
    return Jd - gauge @ np.linalg.lstsq(gauge, Jd, rcond=None)[0]


def _prior(K: Array, n_dist: int) -> Array:
    f = 0.5 * (K[0, 0] + K[1, 1])
    sig = np.r_[_PRIOR_SIGMA["f"] * f * np.ones(2), _PRIOR_SIGMA["c"] * f * np.ones(2),
                _PRIOR_SIGMA["dist"] * np.ones(n_dist)]
    return np.diag(1.0 / sig**2)


def _predicted_sd(info: Array, E: Array, n_dist: int) -> Array:
    """Predicted 1-sigma (..., n_grid) of the distortion's effect for
    information matrices ``info`` (..., P, P) [unit corner noise]."""
    C = np.linalg.inv(info)[..., 4:4 + n_dist, 4:4 + n_dist]
    var = np.einsum("gi,...ij,gj->...g", E, C, E)
    return np.sqrt(np.maximum(var[..., 0::2] + var[..., 1::2], 0.0))


def _cells(corners: Array, intr: Intrinsics, shape: tuple[int, int]) -> set[tuple[int, int]]:
    """The cells of a (rows, cols) grid over the image that hold a feature (the cells of
    :func:`solver.intrinsics_report.coverage_grid`)."""
    counts = coverage_grid([corners], intr.width, intr.height, shape)
    return set(zip(*(ix.tolist() for ix in np.nonzero(counts)), strict=True))


def select_views(
    views: list[IntrinsicsView], intrinsics: Intrinsics, n: int,
    corner_sigma_px: float = CORNER_SIGMA_PX, grid: tuple[int, int] = EVALUATION_GRID,
) -> ViewSelection:
    """Up to ``n`` of ``views``, each at most once, greedily: every step the
    one that puts features in the most cells of ``COVERAGE_GRID`` not reached
    yet, and among those (all, once coverage is full) the one after which the
    largest predicted 1-sigma of the distortion's effect over the image is
    smallest (see the module doc); ``intrinsics`` (with its distortion model)
    is the camera the prediction linearises at."""
    K, dist = _intrinsics_vector(intrinsics)
    nd = len(dist)
    E = distortion_effect_operator(intrinsics, grid)
    S = np.array([_view_information(v, K, dist) for v in views]).reshape(-1, 4 + nd, 4 + nd)
    info = _prior(K, nd)
    left = list(range(len(views)))
    chosen: list[int] = []
    cells = [_cells(v.corners_px, intrinsics, COVERAGE_GRID) for v in views]
    covered: set[tuple[int, int]] = set()
    while left and len(chosen) < n:
        worst = _predicted_sd(info + S[left], E, nd).max(axis=1)
        new = np.array([len(cells[k] - covered) for k in left])
        # coverage first; among equal coverage gains, the smallest worst 1-sigma
        best = left[int(np.lexsort((worst, -new))[0])]
        covered |= cells[best]
        chosen.append(best)
        info = info + S[best]
        left.remove(best)
    sd = corner_sigma_px * _predicted_sd(info, E, nd).reshape(grid)
    return ViewSelection([views[k] for k in chosen], sd, corner_sigma_px)
