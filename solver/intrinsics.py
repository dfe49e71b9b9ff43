"""Camera intrinsics from several views of a planar target (Zhang's method).

A thin wrapper around ``cv2.calibrateCamera`` (``cv2.fisheye.calibrate`` for
the fisheye model) that takes :class:`solver.problem.Detection` lists and
returns the intrinsics together with each view's target pose, so that a
hand-eye solve can start from them.

The plumb_bob model's sixth-order radial term ``k3`` is fitted only when the
views call for it: the fit is made with and without it, and ``k3`` is kept
when it lowers the residual by more than noise would (a likelihood-ratio test
of the nested models at 1 %, :data:`K3_TEST_CHI2`). A lens that does not need
it (most below ~70° field of view) otherwise gets a ``k3`` fitted to noise,
which, unconstrained beyond the outermost corners seen, throws the distortion
off at the image corners.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from solver.problem import CalibrationError, Detection, Intrinsics
from solver.projection import project_points
from solver.transforms import Array, make_transform, rotvec_to_matrix

MODELS: tuple[str, ...] = ("plumb_bob", "rational_polynomial", "fisheye")
MIN_VIEWS = 3
_MIN_POINTS_PER_VIEW = 6
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
K3_TEST_CHI2 = 6.63  # chi-square quantile, 1 degree of freedom, 1 % false keeps


@dataclass
class IntrinsicsEstimate:
    """Intrinsics fitted to the views and how well they fit.

    Attributes
    ----------
    intrinsics : the fitted camera model.
    rms_px : reprojection RMS over all points of all views [px].
    per_view_rms_px : (V,) reprojection RMS of each view [px].
    T_camera_target : per view, the (4, 4) target pose in the camera [m].
    fixed : names of the distortion coefficients held at zero (``("k3",)``
        when the views did not call for it, see the module doc).
    flags : the ``cv2.calibrateCamera`` flags of the fit.
    """

    intrinsics: Intrinsics
    rms_px: float
    per_view_rms_px: np.ndarray
    T_camera_target: list[np.ndarray]
    fixed: tuple[str, ...] = ()
    flags: int = 0


def estimate_intrinsics(
    detections: list[Detection], width: int, height: int, model: str = "plumb_bob"
) -> IntrinsicsEstimate:
    """Fit ``K`` and the distortion of ``model`` to planar-target detections.

    Parameters
    ----------
    detections : one per view (at least 3, each with at least 6 points on
        the target plane z = 0, distorted pixel coordinates).
    width, height : image size [px].
    model : ``plumb_bob`` (k1, k2, p1, p2, k3), ``rational_polynomial``
        (8 coefficients) or ``fisheye`` (k1..k4).

    Raises
    ------
    CalibrationError
        Too few usable views, an unknown model, or a failed fit.
    """
    if model not in MODELS:
        raise CalibrationError(f"unknown distortion model {model!r}; expected one of {MODELS}")
    views = [d for d in detections if d is not None and len(d) >= _MIN_POINTS_PER_VIEW]
    if len(views) < MIN_VIEWS:
        raise CalibrationError(
            f"estimating intrinsics needs at least {MIN_VIEWS} views of the target with "
            f"{_MIN_POINTS_PER_VIEW}+ features each; got {len(views)} "
            f"(of {len(detections)} given)"
        )
    obj = [np.asarray(d.points_target_m, np.float32).reshape(-1, 1, 3) for d in views]
    img = [np.asarray(d.corners_px, np.float32).reshape(-1, 1, 2) for d in views]
    size = (int(width), int(height))
    flags, fixed = 0, ()
    try:
        if model == "fisheye":
            K, dist, rvecs, tvecs = _fit_fisheye(obj, img, size)
        elif model == "rational_polynomial":
            flags = cv2.CALIB_RATIONAL_MODEL
            _, K, dist, rvecs, tvecs, *_ = cv2.calibrateCameraExtended(
                obj, img, size, None, None, flags=flags, criteria=_CRITERIA
            )
        else:
            K, dist, rvecs, tvecs, flags = _fit_plumb_bob(obj, img, size)
            fixed = ("k3",) if flags & cv2.CALIB_FIX_K3 else ()
    except cv2.error as exc:
        raise CalibrationError(
            f"intrinsics fit failed: {str(exc).strip().splitlines()[-1]}"
        ) from exc
    n_coeffs = {"plumb_bob": 5, "rational_polynomial": 8, "fisheye": 4}[model]
    intr = Intrinsics(
        K=K, dist=np.ravel(dist)[:n_coeffs], width=size[0], height=size[1], model=model
    )
    poses = [
        make_transform(rotvec_to_matrix(np.ravel(r)), np.ravel(t))
        for r, t in zip(rvecs, tvecs, strict=True)
    ]
    per_view, total_sq, total_n = [], 0.0, 0
    for d, T in zip(views, poses, strict=True):
        err = project_points(d.points_target_m, T, intr) - d.corners_px
        sq = float(np.sum(err**2))
        per_view.append(np.sqrt(sq / len(d)))
        total_sq, total_n = total_sq + sq, total_n + len(d)
    if not np.all(np.isfinite(intr.K)) or not np.all(np.isfinite(intr.dist)):
        raise CalibrationError("intrinsics fit diverged (non-finite parameters)")
    return IntrinsicsEstimate(
        intrinsics=intr,
        rms_px=float(np.sqrt(total_sq / total_n)),
        per_view_rms_px=np.asarray(per_view),
        T_camera_target=poses,
        fixed=fixed,
        flags=flags,
    )


def _fit_plumb_bob(
    obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]
) -> tuple[Array, Array, list[Array], list[Array], int]:
    """The plumb_bob fit with ``k3`` if the views call for it (module doc)."""
    fits = {}
    for flags in (0, cv2.CALIB_FIX_K3):
        rms, K, dist, rvecs, tvecs, *_ = cv2.calibrateCameraExtended(
            obj, img, size, None, None, flags=flags, criteria=_CRITERIA
        )
        fits[flags] = (rms, K, dist, rvecs, tvecs)
    n = sum(len(i) for i in img)
    n_params = 9 + 6 * len(img)
    rss_free = fits[0][0] ** 2 * n
    rss_fixed = fits[cv2.CALIB_FIX_K3][0] ** 2 * n
    sigma2 = rss_free / max(2 * n - n_params, 1)
    flags = 0 if rss_fixed - rss_free > K3_TEST_CHI2 * sigma2 else cv2.CALIB_FIX_K3
    return (*fits[flags][1:], flags)


def _fit_fisheye(
    obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]
) -> tuple[Array, Array, list[Array], list[Array]]:
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    obj64 = [o.astype(np.float64) for o in obj]
    img64 = [i.astype(np.float64) for i in img]
    _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
        obj64, img64, size, None, None, flags=flags, criteria=_CRITERIA
    )
    return K, D, list(rvecs), list(tvecs)
