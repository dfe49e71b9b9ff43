"""Find a calibration target in an image and name its features.

:func:`detect_target` returns the distorted pixel positions of the target's
features together with their ids and target-frame points (see
:mod:`solver.targets` for the frames); ``None`` when the target is not found.

Checkerboards are found on a downscaled copy (``cv2.findChessboardCorners``
with ``FAST_CHECK``, falling back to ``findChessboardCornersSB`` at full
resolution for small squares and on a smaller copy), oriented from the
handedness of the grid and the square colours (so ids are stable across views
and z points away from the camera), and refined at full resolution by the
point-symmetry fit of :func:`refine_corners` in a window sized from the local
square size.
ChArUco boards use OpenCV's ``CharucoDetector`` (partial views allowed).
AprilTags use OpenCV's ArUco detector, then :func:`refine_marker_quad` fits
the four outer edges (quadratic, to follow lens distortion) and intersects
them.
"""

from __future__ import annotations

import cv2
import numpy as np

from solver.problem import Detection, TargetSpec
from solver.targets import (
    aruco_dictionary,
    charuco_board,
    inner_corner_grid,
    marker_cells,
    target_points,
    validate_target,
)

MIN_CHARUCO_CORNERS = 6
_WORK_SIDE_PX = 1000
_SB_WORK_SIDE_PX = 700
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
_REFINE_WINDOW_FRACTION = 0.6
_REFINE_BLUR_SIGMA_PX = 1.0
_SYMMETRY_SIGMA_FRACTION = 1.0
_SYMMETRY_MAX_ITERATIONS = 4
_SYMMETRY_TOLERANCE_PX = 0.05
_MAX_REFINE_SHIFT_FRACTION = 0.25
_MIN_REFINED_FRACTION = 0.8
_QUAD_BLUR_SIGMA_PX = 0.7


def detect_target(image: np.ndarray, spec: TargetSpec) -> Detection | None:
    """Features of ``spec`` in ``image`` (gray or BGR uint8), or None.

    Never raises for the content of the image; a bad ``spec`` raises
    ``ValueError`` (see :func:`solver.targets.validate_target`).
    """
    return detect_target_with_reason(image, spec)[0]


def detect_target_with_reason(
    image: np.ndarray, spec: TargetSpec
) -> tuple[Detection | None, str]:
    """Like :func:`detect_target`, with a user-facing reason when nothing is
    returned (``"board not found"``, ``"only 4 of 40 corners"``,
    ``"marker id 10 not found"``); the reason is ``""`` on success."""
    validate_target(spec)
    try:
        gray = to_gray(image)
    except (TypeError, ValueError, cv2.error):
        gray = None
    if gray is None:
        return None, "image is empty or not an image"
    try:
        if spec.type == "checkerboard":
            return _detect_checkerboard(gray, spec)
        if spec.type == "charuco":
            return _detect_charuco(gray, spec)
        return _detect_apriltag(gray, spec)
    except cv2.error as exc:
        return None, f"detector failed: {str(exc).strip().splitlines()[-1]}"


def miscounted_squares_hint(image: np.ndarray, spec: TargetSpec) -> str:
    """For a checkerboard not found in ``image``: a hint when it is found with
    one more square each way (inner corners typed as ``target.squares_x/y``,
    8x5 for a 9x6 board), else ``""``.

    Costs one more board search; meant for the view where the target must be
    seen (home), not for every view of a run.
    """
    if spec.type != "checkerboard":
        return ""
    try:
        gray = to_gray(image)
    except (TypeError, ValueError, cv2.error):
        return ""
    if gray is None:
        return ""
    nx, ny = inner_corner_grid(spec)
    if find_chessboard_grid(gray, nx + 1, ny + 1) is None:
        return ""
    sx, sy = int(spec.squares_x) + 1, int(spec.squares_y) + 1
    return (f"a board of {sx}x{sy} squares is in view: target.squares_x/y count the squares, "
            f"not the inner corners (set squares_x: {sx}, squares_y: {sy})")


def to_gray(image: np.ndarray) -> np.ndarray | None:
    """8-bit single-channel copy of an image (gray, BGR or BGRA; 16-bit and
    float images are rescaled to their range), or None if it is not one."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 8 or img.shape[1] < 8:
        return None
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype != np.uint8:
            img = _to_uint8(img)
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(np.ascontiguousarray(img), code)
    if img.ndim != 2 or img.shape[0] < 8 or img.shape[1] < 8:
        return None
    if img.dtype != np.uint8:
        img = _to_uint8(img)
    return np.ascontiguousarray(img)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    if img.size == 0:
        return np.zeros(img.shape, np.uint8)
    if img.dtype == np.bool_:
        return img.astype(np.uint8) * 255
    f = np.nan_to_num(img.astype(np.float64))
    lo, hi = float(f.min()), float(f.max())
    if np.issubdtype(img.dtype, np.integer):
        return np.clip(f * (255.0 / max(hi, 1.0)), 0, 255).astype(np.uint8)
    if hi <= 1.0 and lo >= 0.0:
        return np.clip(f * 255.0, 0, 255).astype(np.uint8)
    return np.clip(f, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- checkerboard


def find_chessboard_grid(gray: np.ndarray, nx: int, ny: int) -> np.ndarray | None:
    """Coarse inner corners of an ``nx`` x ``ny`` grid as an (ny, nx, 2) array
    in full-resolution pixels, or None; not yet oriented (see
    :func:`orient_grid`).

    Cascade, cheapest first: ``findChessboardCorners`` with ``FAST_CHECK`` on
    the image downscaled to about 1000 px; if the fast check rejects it but
    ``checkChessboard`` sees a board at full resolution (small squares), the
    downscaled search without the fast check, then ``findChessboardCornersSB``
    at full resolution; last, ``findChessboardCornersSB`` on a ~700 px copy
    (blurred or low-contrast boards). An image without a board costs the first
    check, the full-size check and the SB search; when sensor noise passes the
    full-size check (it often does on a plain scene), also the downscaled search
    and one full-size SB search, well under a second. (``findChessboardCorners``
    at full resolution is not used: on a 1280x1024 frame of such noise it searched
    for about 20 s.)
    """
    basic = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    size = (nx, ny)
    factor = -(-max(gray.shape) // _WORK_SIDE_PX)
    small = _downscale(gray, factor)
    ok, corners = cv2.findChessboardCorners(small, size, flags=basic | cv2.CALIB_CB_FAST_CHECK)
    if ok and corners is not None and len(corners) == nx * ny:
        return _as_grid(corners.reshape(-1, 2), nx, ny, factor)
    sb_factors = [-(-max(gray.shape) // _SB_WORK_SIDE_PX)]
    if cv2.checkChessboard(gray, size):  # squares too small for the downscaled fast check
        ok, corners = cv2.findChessboardCorners(small, size, flags=basic)
        if ok and corners is not None and len(corners) == nx * ny:
            return _as_grid(corners.reshape(-1, 2), nx, ny, factor)
        sb_factors.insert(0, 1)
    for k in dict.fromkeys(sb_factors):
        ok, corners = cv2.findChessboardCornersSB(
            _downscale(gray, k), size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok and corners is not None and len(corners) == nx * ny:
            return _as_grid(corners.reshape(-1, 2), nx, ny, k)
    return None


def _downscale(gray: np.ndarray, factor: int) -> np.ndarray:
    """Box-filtered image ``factor`` times smaller (pixel blocks averaged)."""
    if factor == 1:
        return gray
    h, w = gray.shape[0] // factor, gray.shape[1] // factor
    return cv2.resize(gray[:h * factor, :w * factor], (w, h), interpolation=cv2.INTER_AREA)


def _as_grid(points: np.ndarray, nx: int, ny: int, factor: int) -> np.ndarray:
    """Reshape OpenCV's corner list to an (ny, nx, 2) grid in full-resolution
    pixels, reading it row-major ``nx`` wide or, if that is the regular grid,
    ``ny`` wide and transposed."""
    pts = (points + 0.5) * factor - 0.5
    candidates = [pts.reshape(ny, nx, 2), pts.reshape(nx, ny, 2).transpose(1, 0, 2)]
    return np.ascontiguousarray(min(candidates, key=_grid_irregularity))


def _grid_irregularity(grid: np.ndarray) -> float:
    """Largest second difference along either grid axis relative to the
    median spacing (large when a row wraps around)."""
    d2x = np.linalg.norm(grid[:, 2:] - 2 * grid[:, 1:-1] + grid[:, :-2], axis=-1)
    d2y = np.linalg.norm(grid[2:] - 2 * grid[1:-1] + grid[:-2], axis=-1)
    step = np.median(np.linalg.norm(np.diff(grid, axis=1), axis=-1))
    return float(max(np.max(d2x) if d2x.size else 0.0, np.max(d2y) if d2y.size else 0.0)) / max(
        float(step), 1e-9
    )


def local_spacing(grid: np.ndarray) -> np.ndarray:
    """Distance (rows, cols) from every corner to its nearest grid neighbour [px]."""
    big = np.inf
    rows, cols = grid.shape[:2]
    out = np.full((rows, cols), big)
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=-1)
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=-1)
    out[:, :-1] = np.minimum(out[:, :-1], dx)
    out[:, 1:] = np.minimum(out[:, 1:], dx)
    out[:-1, :] = np.minimum(out[:-1, :], dy)
    out[1:, :] = np.minimum(out[1:, :], dy)
    return out


def refine_corners(
    gray: np.ndarray,
    corners: np.ndarray,
    spacing: np.ndarray,
    window_fraction: float = _REFINE_WINDOW_FRACTION,
    blur_sigma_px: float = _REFINE_BLUR_SIGMA_PX,
    method: str = "symmetry",
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel corners (N, 2) and a validity mask (N,) at full resolution.

    ``method="symmetry"`` (default) finds, per corner, the point about which
    the image around it is most nearly point-symmetric: a chessboard corner is
    a centre of symmetry whatever the perspective (both edge lines pass
    through it), so the Gauss-Newton minimum of ``sum w(v) (I(p+v) -
    I(p-v))^2`` over a window is unbiased by the edge angles, blur and
    contrast. ``method="subpix"`` uses ``cv2.cornerSubPix`` instead. The
    half-window is ``window_fraction`` of the local corner spacing (2..25 px)
    on the image smoothed by ``blur_sigma_px``; corners that move more than a
    quarter of their spacing, or whose window has no saddle, are invalid.
    """
    pts = np.asarray(corners, float).reshape(-1, 2)
    spacing = np.asarray(spacing, float).ravel()
    half = np.clip(np.floor(window_fraction * spacing), 2, 25).astype(int)
    if method == "symmetry":
        out, ok = _refine_symmetry(gray, pts, half, blur_sigma_px)
    elif method == "subpix":
        out, ok = _refine_subpix(gray, pts, half, blur_sigma_px), np.ones(len(pts), bool)
    else:
        raise ValueError(f"unknown corner refinement {method!r}")
    shift = np.linalg.norm(out - pts, axis=1)
    inside = (
        (out[:, 0] >= 0) & (out[:, 1] >= 0)
        & (out[:, 0] <= gray.shape[1] - 1) & (out[:, 1] <= gray.shape[0] - 1)
    )
    ok &= np.isfinite(out).all(axis=1) & (shift <= _MAX_REFINE_SHIFT_FRACTION * spacing) & inside
    return out, ok


def _smoothed_roi(
    gray: np.ndarray, pts: np.ndarray, margin: int, blur_sigma_px: float, dtype: type
) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed image around ``pts`` padded by ``margin`` (edge-replicated
    beyond the image), and the pixel position of its top-left element."""
    x0, y0 = np.floor(pts.min(axis=0)).astype(int) - margin
    x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + margin + 1
    cx0, cy0 = max(int(x0), 0), max(int(y0), 0)
    cx1, cy1 = min(int(x1), gray.shape[1]), min(int(y1), gray.shape[0])
    roi = gray[cy0:cy1, cx0:cx1]
    depth = cv2.CV_32F if dtype == np.float32 else cv2.CV_8U
    if blur_sigma_px > 0:
        k = cv2.getGaussianKernel(2 * int(np.ceil(3 * blur_sigma_px)) + 1, blur_sigma_px)
        roi = cv2.sepFilter2D(roi, depth, k, k, borderType=cv2.BORDER_REPLICATE)
    else:
        roi = roi.astype(dtype)
    roi = cv2.copyMakeBorder(
        roi, cy0 - int(y0), int(y1) - cy1, cx0 - int(x0), int(x1) - cx1, cv2.BORDER_REPLICATE
    )
    return roi, np.array([x0, y0], float)


def _refine_subpix(
    gray: np.ndarray, pts: np.ndarray, half: np.ndarray, blur_sigma_px: float
) -> np.ndarray:
    roi, origin = _smoothed_roi(gray, pts, int(half.max()) + 8, blur_sigma_px, np.uint8)
    out = pts.copy()
    for w in np.unique(half):
        sel = np.flatnonzero(half == w)
        sub = (pts[sel] - origin).astype(np.float32).reshape(-1, 1, 2)
        sub = cv2.cornerSubPix(roi, sub, (int(w), int(w)), (-1, -1), _SUBPIX_CRITERIA)
        out[sel] = sub.reshape(-1, 2) + origin
    return out


def _half_window_weights(w: int) -> np.ndarray:
    """Gaussian weights of the offsets :func:`_symmetry_terms` returns."""
    yy, xx = np.mgrid[-w:w + 1, -w:w + 1]
    full = np.exp(-(xx**2 + yy**2) / (2.0 * (_SYMMETRY_SIGMA_FRACTION * w) ** 2))
    return np.concatenate([full[:w].ravel(), full[w, :w]]).astype(np.float32)


def _symmetry_terms(q: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual ``I(p+v) - I(p-v)`` and its Jacobian (x, y) for the offsets
    ``v`` of one half window (rows above the centre, then the left half of the
    centre row): the other half repeats them, so it adds nothing.

    ``q`` (N, 2w+3, 2w+3) holds ``I(p+v)`` for ``v`` in ``-w-1..w+1``.
    """
    n = len(q)
    s = 2 * w + 1
    core = q[:, 1:-1, 1:-1]
    gx = q[:, 1:-1, 2:] - q[:, 1:-1, :-2]
    gy = q[:, 2:, 1:-1] - q[:, :-2, 1:-1]

    def odd(a: np.ndarray) -> np.ndarray:
        top = a[:, :w, :] - a[:, s - 1:w:-1, ::-1]
        mid = a[:, w, :w] - a[:, w, s - 1:w:-1]
        return np.concatenate([top.reshape(n, -1), mid], axis=1)

    return odd(core), 0.5 * odd(gx), 0.5 * odd(gy)


def _refine_symmetry(
    gray: np.ndarray, pts: np.ndarray, half: np.ndarray, blur_sigma_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on the point-symmetry residual, vectorised over corners.

    For integer offsets ``v`` the samples ``p+v`` and ``p-v`` share the
    fractional part of ``p``, so one bilinear blend of an integer block gives
    ``Q[v] = I(p+v)`` and its 180° flip gives ``I(p-v)``.
    """
    margin = int(half.max()) + 4
    roi, origin = _smoothed_roi(gray, pts, margin, blur_sigma_px, np.float32)
    out = pts - origin
    ok = np.ones(len(pts), bool)
    weight = {int(w): _half_window_weights(int(w)) for w in np.unique(half)}
    for w in np.unique(half):
        w = int(w)
        n = 2 * w + 4
        windows = np.lib.stride_tricks.sliding_window_view(roi, (n, n))
        active = np.flatnonzero(half == w)
        for _ in range(_SYMMETRY_MAX_ITERATIONS):
            p = out[active]
            ip = np.floor(p).astype(int)
            f = (p - ip).astype(np.float32)
            row = np.clip(ip[:, 1] - w - 1, 0, windows.shape[0] - 1)
            col = np.clip(ip[:, 0] - w - 1, 0, windows.shape[1] - 1)
            block = windows[row, col]
            fx, fy = f[:, 0, None, None], f[:, 1, None, None]
            along_x = block[:, :, :-1] + fx * np.diff(block, axis=2)
            q = along_x[:, :-1] + fy * np.diff(along_x, axis=1)
            r, jx, jy = _symmetry_terms(q, w)
            wjx, wjy = weight[w] * jx, weight[w] * jy
            a, b, c, ex, ey = (
                np.einsum("nk,nk->n", u, v).astype(float)
                for u, v in ((wjx, jx), (wjx, jy), (wjy, jy), (wjx, r), (wjy, r))
            )
            det = a * c - b * b
            good = det > 1e-6 * (a + c) ** 2 + 1e-12
            det = np.where(good, det, 1.0)
            step = np.stack([-(c * ex - b * ey) / det, -(a * ey - b * ex) / det], axis=1)
            step = np.clip(step, -0.5 * w, 0.5 * w) * good[:, None]
            out[active] += step
            ok[active[~good | (row != ip[:, 1] - w - 1) | (col != ip[:, 0] - w - 1)]] = False
            moving = np.abs(step).max(axis=1) > _SYMMETRY_TOLERANCE_PX
            active = active[moving]
            if len(active) == 0:
                break
    return out + origin, ok


def orient_grid(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The grid (ny, nx, 2) re-ordered to the target convention.

    Handedness: ``x`` (columns) cross ``y`` (rows) must be clockwise in the
    image (x right, y down), which makes the board's z point away from the
    camera; colours: the square between the first two rows and columns of
    inner corners must be black (the 180° ambiguity).
    """
    g = grid
    ex = g[:-1, 1:] - g[:-1, :-1]
    ey = g[1:, :-1] - g[:-1, :-1]
    if float(np.sum(ex[..., 0] * ey[..., 1] - ex[..., 1] * ey[..., 0])) < 0:
        g = g[:, ::-1]
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    values = patch_means(gray, centres.reshape(-1, 2), 0.2 * float(np.median(local_spacing(g))))
    values = values.reshape(centres.shape[:2])
    jj, ii = np.mgrid[0:values.shape[0], 0:values.shape[1]]
    even = (ii + jj) % 2 == 0
    if values[even].mean() > values[~even].mean():
        g = g[::-1, ::-1]
    return np.ascontiguousarray(g)


def patch_means(gray: np.ndarray, centres: np.ndarray, radius_px: float) -> np.ndarray:
    """Mean grey level (N,) of the square patches of half-side ``radius_px``
    (at least 1 px) around pixel positions ``centres`` (N, 2)."""
    r = max(1, int(radius_px))
    offsets = np.arange(-r, r + 1)
    cx = np.clip(np.rint(centres[:, 0]).astype(int), r, gray.shape[1] - 1 - r)
    cy = np.clip(np.rint(centres[:, 1]).astype(int), r, gray.shape[0] - 1 - r)
    patches = gray[
        cy[:, None, None] + offsets[None, :, None], cx[:, None, None] + offsets[None, None, :]
    ]
    return patches.reshape(len(centres), -1).mean(axis=1)


def _detect_checkerboard(gray: np.ndarray, spec: TargetSpec) -> tuple[Detection | None, str]:
    nx, ny = inner_corner_grid(spec)
    grid = find_chessboard_grid(gray, nx, ny)
    if grid is None:
        return None, (f"board not found (no complete {nx}x{ny} inner-corner grid of a "
                      f"{spec.squares_x}x{spec.squares_y}-square board)")
    grid = orient_grid(gray, grid)
    refined, ok = refine_corners(gray, grid.reshape(-1, 2), local_spacing(grid))
    n_ok, n_all = int(ok.sum()), nx * ny
    if n_ok < max(_MIN_REFINED_FRACTION * n_all, 4):
        return None, f"only {n_ok} of {n_all} corners could be refined"
    ids, points = target_points(spec)
    return Detection(corners_px=refined[ok], points_target_m=points[ok], ids=ids[ok]), ""


# --------------------------------------------------------------------------- charuco


def _detect_charuco(gray: np.ndarray, spec: TargetSpec) -> tuple[Detection | None, str]:
    board = charuco_board(spec)
    params = cv2.aruco.CharucoParameters()
    params.tryRefineMarkers = True
    detector = cv2.aruco.CharucoDetector(board, params)
    corners, ids, marker_corners, marker_ids = detector.detectBoard(gray)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    n_all = (spec.squares_x - 1) * (spec.squares_y - 1)
    n = 0 if ids is None else len(ids)
    if n_markers == 0:
        return None, "board not found (no ChArUco marker detected)"
    if n < MIN_CHARUCO_CORNERS:
        return None, f"only {n} of {n_all} corners (need {MIN_CHARUCO_CORNERS})"
    ids = ids.ravel().astype(int)
    _, all_points = target_points(spec)
    spread = np.linalg.svd(all_points[ids, :2] - all_points[ids, :2].mean(axis=0), compute_uv=False)
    if spread[1] < 1e-6:
        return None, f"only one line of {n} corners (need corners off a single row/column)"
    return Detection(
        corners_px=corners.reshape(-1, 2), points_target_m=all_points[ids], ids=ids
    ), ""


# --------------------------------------------------------------------------- apriltag


def _detect_apriltag(gray: np.ndarray, spec: TargetSpec) -> tuple[Detection | None, str]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.relativeCornerRefinmentWinSize = 0.3
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(spec), params)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return None, f"marker id {spec.tag_id} not found (no {spec.family} marker detected)"
    found = ids.ravel().astype(int)
    hits = np.flatnonzero(found == int(spec.tag_id))
    if len(hits) == 0:
        others = ", ".join(str(i) for i in sorted(set(found.tolist())))
        return None, f"marker id {spec.tag_id} not found (saw id {others})"
    if len(hits) > 1:
        return None, f"marker id {spec.tag_id} seen {len(hits)} times"
    quad = np.asarray(corners[hits[0]], float).reshape(4, 2)
    quad = refine_marker_quad(gray, quad, marker_cells(spec))
    ids4, points = target_points(spec)
    return Detection(corners_px=quad, points_target_m=points, ids=ids4), ""


def refine_marker_quad(
    gray: np.ndarray, quad: np.ndarray, cells: int, iterations: int = 2
) -> np.ndarray:
    """Sub-pixel corners (4, 2) of a dark square marker on a light margin.

    Each outer side is located at sub-pixel precision along its normal (the
    thresholded centroid of the dark-to-light gradient, within half a cell so
    that only the outer edge counts), fitted with a quadratic (lens distortion
    bends straight sides) and adjacent sides are intersected. Keeps the input
    corners if a side cannot be measured or the result moves by more than a
    third of a cell.
    """
    q0 = np.asarray(quad, float).reshape(4, 2)
    img = cv2.GaussianBlur(gray, (0, 0), _QUAD_BLUR_SIGMA_PX).astype(np.float32)
    centre = q0.mean(axis=0)
    q = q0.copy()
    for _ in range(iterations):
        curves = [_side_curve(img, q[k], q[(k + 1) % 4], centre, cells) for k in range(4)]
        if any(c is None for c in curves):
            return q0
        q = np.array(
            [_curve_intersection(curves[(k - 1) % 4], curves[k], q[k]) for k in range(4)]
        )
    cell = float(np.mean(np.linalg.norm(q0 - np.roll(q0, 1, axis=0), axis=1))) / cells
    if not np.isfinite(q).all() or np.linalg.norm(q - q0, axis=1).max() > max(cell / 3, 1.0):
        return q0
    return q


def bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinearly interpolated values (N,) of ``img`` at pixel positions (N, 2),
    in double precision (``cv2.remap`` quantises positions to 1/32 px)."""
    x = np.clip(pts[:, 0], 0.0, img.shape[1] - 1.000001)
    y = np.clip(pts[:, 1], 0.0, img.shape[0] - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    v00, v01 = img[y0, x0].astype(float), img[y0, x0 + 1].astype(float)
    v10, v11 = img[y0 + 1, x0].astype(float), img[y0 + 1, x0 + 1].astype(float)
    return (v00 * (1 - fx) + v01 * fx) * (1 - fy) + (v10 * (1 - fx) + v11 * fx) * fy


_Curve = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _side_curve(
    img: np.ndarray, a: np.ndarray, b: np.ndarray, centre: np.ndarray, cells: int
) -> _Curve | None:
    """Side a->b as ``point(t) = m + t*u + poly(t)*n`` (``t`` px from the
    midpoint ``m`` along ``u``; ``n`` the outward normal), or None."""
    length = float(np.linalg.norm(b - a))
    if length < 4 * cells ** 0.5:
        return None
    u = (b - a) / length
    n = np.array([-u[1], u[0]])
    m = 0.5 * (a + b)
    if np.dot(n, m - centre) < 0:
        n = -n
    cell = length / cells
    half = max(1.5, 0.45 * cell)
    end = 0.5 * cell / length + 0.02
    ts = np.linspace(end, 1 - end, max(8, int(length / 1.5)))
    ss = np.arange(-half, half + 1e-9, 0.25)
    base = a[None, :] + ts[:, None] * (b - a)[None, :]
    pts = base[:, None, :] + ss[None, :, None] * n[None, None, :]
    prof = bilinear(img, pts.reshape(-1, 2)).reshape(pts.shape[:2])
    grad = np.diff(prof, axis=1)
    mids = 0.5 * (ss[1:] + ss[:-1])
    peak = grad.max(axis=1, keepdims=True)
    weight = np.clip(grad - 0.3 * peak, 0.0, None)
    total = weight.sum(axis=1)
    good = (peak[:, 0] > 5.0) & (total > 0)
    if good.sum() < 6:
        return None
    offsets = (weight[good] * mids[None, :]).sum(axis=1) / total[good]
    tt = (ts[good] - 0.5) * length
    order = 2 if length >= 40 and good.sum() > 10 else 1
    return m, u, n, np.polyfit(tt, offsets, order)


def _curve_intersection(c1: _Curve, c2: _Curve, guess: np.ndarray) -> np.ndarray:
    """Intersection of two side curves by Newton's method from ``guess``."""

    def point(c: _Curve, t: float) -> tuple[np.ndarray, np.ndarray]:
        m, u, n, p = c
        return m + t * u + np.polyval(p, t) * n, u + np.polyval(np.polyder(p), t) * n

    t1 = float(np.dot(guess - c1[0], c1[1]))
    t2 = float(np.dot(guess - c2[0], c2[1]))
    for _ in range(10):
        p1, d1 = point(c1, t1)
        p2, d2 = point(c2, t2)
        J = np.column_stack([d1, -d2])
        if abs(np.linalg.det(J)) < 1e-9:
            return np.full(2, np.nan)
        dt = np.linalg.solve(J, p2 - p1)
        t1, t2 = t1 + dt[0], t2 + dt[1]
        if np.abs(dt).max() < 1e-6:
            break
    return point(c1, t1)[0]
