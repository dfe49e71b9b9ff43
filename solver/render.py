"""Synthetic camera images of a calibration target, real enough for OpenCV.

Every output pixel is traced backwards: the pixel (sub)sample is undistorted
to a normalised camera ray, the ray is intersected with the target plane, and
the printed pattern is looked up there. Samples are taken on a ``supersample``
x ``supersample`` grid per pixel and box-averaged (anti-aliasing); then blur,
illumination (gain, offset, vignetting), occlusions and sensor noise are
applied and the result is clipped to uint8.

With an :class:`ImageFormation` the effects are instead those of a physical
camera (:func:`form_image`): per-pixel thin-lens defocus from the depth of the
target plane, lens blur, motion blur along the image motion during the
exposure, vignetting, photon (Poisson) and read noise in electrons, gamma
encoding and 8-bit quantisation; ``ImageFormation(ideal=True)`` gives the
sampled pattern with none of them.

Pixel coordinates follow OpenCV: the centre of pixel ``(c, r)`` is at
``(x, y) = (c, r)``, the same convention as :func:`solver.projection.project_points`,
so the projection of a target point is where its image appears.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from solver.problem import Intrinsics, TargetSpec
from solver.targets import aruco_dictionary, charuco_board, marker_cells, validate_target
from solver.transforms import Array

_MAX_TEXTURE_SIDE = 8192
_COARSE_STEP_PX = 4
_COARSE_PAD = 1
_STRIP_ROWS = 64
_TEXELS_PER_SUBSAMPLE = 1.0
_FAR = -1.0e7
_POISSON_GAUSSIAN_E = 50.0
_SIGMA_STEP_PX = 8
_GAMMA_LUT_SIZE = 1 << 16


@dataclass
class RenderOptions:
    """Image formation effects applied after the pattern is sampled.

    Attributes
    ----------
    blur_sigma_px : Gaussian blur (defocus) sigma [px]; 0 for none.
    noise_std : standard deviation of additive Gaussian noise [grey levels].
    gain, offset : intensity = gain * albedo_level + offset [grey levels].
    vignetting : fraction of brightness lost at the image corners (radial,
        quadratic in the distance from the principal point).
    occlusion : ``(x, y, w, h)`` pixel boxes painted flat ``background``.
    background : grey level of everything that is not the target.
    supersample : samples per pixel along each axis (anti-aliasing).
    """

    blur_sigma_px: float = 0.0
    noise_std: float = 0.0
    gain: float = 1.0
    offset: float = 0.0
    vignetting: float = 0.0
    occlusion: list[tuple[int, int, int, int]] | None = None
    background: int = 100
    supersample: int = 3


@dataclass(frozen=True)
class ImageFormation:
    """A physical camera: optics, sensor and encoding (see :func:`form_image`).

    Attributes
    ----------
    ideal : no effects at all: the box-filtered pattern itself (exact corners).
    pixel_pitch_m : sensor pixel size [m]; with ``K``'s focal length [px] it
        gives the lens's focal length [m].
    f_number : aperture ``f / D``.
    focus_distance_m : distance the lens is focused at [m].
    lens_blur_sigma_px : blur of the lens in focus (diffraction, aberrations),
        Gaussian sigma [px].
    white_e : electrons a white square collects at the image centre.
    full_scale_e : electrons at the top of the 8-bit range (full well / gain).
    read_noise_e : read noise, 1 sigma [electrons].
    black_reflectance, white_reflectance : of the printed black and white.
    gamma : the encoding is ``255 * (signal / full_scale) ** (1 / gamma)``.
    vignetting : fraction of light lost at the image corners (quadratic in the
        distance from the principal point).
    motion_blur_px : residual image motion during the exposure of a not fully
        settled arm [px]: a smear of this length in a random direction, added
        to the motion the caller passes to :func:`render_target`.
    texture, texture_scale_px : relative albedo variation of the printed
        surface as imaged (paper grain, toner density, dust; standard
        deviation) and its correlation length [px], drawn afresh for each
        image (the real texture is fixed to the target; this approximates its
        differently sampled appearance per view).

    The defaults, a 1/2" 1.3 MP sensor (4.8 um pixels, 10 ke- full well at
    gain 2.5, 9 e- read noise) behind a 6.7 mm f/4 lens focused at 0.65 m,
    give 0.05-0.1 px corner error on the simulated cells
    (``benchmarks/sim_camera_noise.py``). Defocus, photon and read noise alone
    give only 0.005-0.03 px with the symmetry refinement of
    :mod:`solver.detection` (its windows span tens of pixels); the texture
    term is what brings the images to the 0.05-0.4 px of real sets.
    """

    ideal: bool = False
    pixel_pitch_m: float = 4.8e-6
    f_number: float = 4.0
    focus_distance_m: float = 0.65
    lens_blur_sigma_px: float = 0.6
    white_e: float = 2500.0
    full_scale_e: float = 4000.0
    read_noise_e: float = 9.0
    black_reflectance: float = 0.05
    white_reflectance: float = 0.85
    gamma: float = 2.2
    vignetting: float = 0.3
    motion_blur_px: float = 0.0
    texture: float = 0.08
    texture_scale_px: float = 2.5


def _texture(shape: tuple[int, int], formation: ImageFormation, rng: np.random.Generator):
    """Relative albedo variation (H, W) float32: unit white noise blurred to a
    correlation length of ``texture_scale_px`` and scaled to standard deviation
    ``texture``."""
    g = rng.standard_normal(shape, dtype=np.float32)
    if formation.texture_scale_px > 0:
        g = cv2.GaussianBlur(g, (0, 0), float(formation.texture_scale_px))
    return g * np.float32(formation.texture / max(float(g.std()), 1e-12))


def defocus_sigma_px(distance_m, focal_px: float, formation: ImageFormation):
    """Gaussian sigma [px] of the defocus of points at ``distance_m`` (array).

    Thin lens of focal length ``f = focal_px * pitch`` and aperture
    ``A = f / N`` focused at ``s``: the circle of confusion of a point at
    distance ``z`` has diameter ``c = A f |z - s| / (z (s - f))`` on the
    sensor; a uniform disc of diameter ``c`` has the second moment of a
    Gaussian of sigma ``c / 4``. Combined in quadrature with the lens blur.
    """
    f = float(focal_px) * formation.pixel_pitch_m
    A = f / formation.f_number
    s_m = formation.focus_distance_m
    z = np.maximum(np.asarray(distance_m, dtype=float), 1.5 * f)
    coc_px = A * f * np.abs(z - s_m) / (z * max(s_m - f, 1e-9)) / formation.pixel_pitch_m
    return np.hypot(formation.lens_blur_sigma_px, coc_px / 4.0)


def _depth_map(intrinsics: Intrinsics, T_camera_target: Array) -> np.ndarray:
    """Distance along the optical axis [m] (H, W) float32 from the camera to the
    target plane through each pixel (inf where the ray misses it)."""
    W, H = int(intrinsics.width), int(intrinsics.height)
    step = 16
    xs, ys = np.arange(0, W + step, step, dtype=float), np.arange(0, H + step, step, dtype=float)
    gx, gy = np.meshgrid(xs, ys)
    norm = _undistort_normalised(np.stack([gx.ravel(), gy.ravel()], axis=1), intrinsics)
    n = T_camera_target[:3, 2]
    d = float(n @ T_camera_target[:3, 3])
    den = norm @ n[:2] + n[2]
    with np.errstate(divide="ignore"):
        z = np.where(d / np.where(den == 0, 1e-12, den) > 0, d / np.where(den == 0, 1e-12, den),
                     np.inf)
    z = np.minimum(z, 1e3).reshape(gy.shape).astype(np.float32)
    full = cv2.resize(z, (len(xs) * step, len(ys) * step), interpolation=cv2.INTER_LINEAR)
    off = step // 2
    return np.ascontiguousarray(full[off:off + H, off:off + W])


def _motion_kernel(motion_px: Array) -> np.ndarray:
    """Normalised kernel of a straight smear ``motion_px`` (dx, dy) [px],
    centred, so the image is the average over the smear's path."""
    v = np.asarray(motion_px, dtype=float).reshape(2)
    length = float(np.linalg.norm(v))
    half = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    n = max(2, int(np.ceil(length * 8)) + 1)
    for t in np.linspace(-0.5, 0.5, n):
        x, y = half + t * v[0], half + t * v[1]
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


def form_image(
    albedo: np.ndarray,
    intrinsics: Intrinsics,
    depth_m: np.ndarray,
    formation: ImageFormation,
    rng: np.random.Generator,
    motion_px: Array | None = None,
) -> np.ndarray:
    """Camera image (H, W) uint8 of a scene's albedo through a physical camera.

    Parameters
    ----------
    albedo : (H, W) float32 printed levels, 0 black ... 255 white (already
        box-filtered over each pixel).
    intrinsics : the camera (focal length for the defocus, principal point
        for the vignetting).
    depth_m : (H, W) distance of the scene along the optical axis [m]
        (smooth: the defocus is evaluated every 8 px and interpolated).
    formation : the camera's optics and sensor.
    rng : source of the photon and read noise and of the direction of the
        residual motion blur.
    motion_px : (2,) image motion during the exposure [px] (e.g. of an arm
        still moving), smeared symmetrically about the rendered pose.

    Notes
    -----
    Order: reflectance (with the print texture), defocus (per pixel: the image
    blurred at a few sigmas spanning the depth range, interpolated by each
    pixel's sigma), motion blur, vignetting, electrons with photon noise
    (Poisson; its Gaussian limit of variance = mean when every pixel collects
    at least 50 e-) plus read noise, gamma, quantisation to 8 bits.
    """
    fm = formation
    H, W = albedo.shape
    refl = fm.black_reflectance + (fm.white_reflectance - fm.black_reflectance) * (
        albedo.astype(np.float32) / np.float32(255.0)
    )
    if fm.texture > 0:
        refl = refl * (1.0 + _texture((H, W), fm, rng))
    focal = float(np.sqrt(intrinsics.K[0, 0] * intrinsics.K[1, 1]))
    coarse = np.asarray(depth_m, dtype=np.float32)[::_SIGMA_STEP_PX, ::_SIGMA_STEP_PX]
    sigma = cv2.resize(defocus_sigma_px(coarse, focal, fm).astype(np.float32), (W, H),
                       interpolation=cv2.INTER_LINEAR)
    levels = np.unique(np.round(np.linspace(float(sigma.min()), float(sigma.max()), 4), 3))
    stack = [cv2.GaussianBlur(refl, (0, 0), float(sl)) if sl > 0 else refl for sl in levels]
    if len(levels) == 1:
        img = stack[0]
    else:
        pos = np.interp(sigma, levels, np.arange(len(levels))).astype(np.float32)
        img = np.zeros_like(refl)
        for k, blurred in enumerate(stack):
            w = np.clip(1.0 - np.abs(pos - np.float32(k)), 0.0, 1.0)
            img += w * blurred
    motion = np.zeros(2) if motion_px is None else np.asarray(motion_px, dtype=float).reshape(2)
    if fm.motion_blur_px > 0:
        angle = rng.uniform(0.0, 2.0 * np.pi)
        motion = motion + fm.motion_blur_px * np.array([np.cos(angle), np.sin(angle)])
    if np.linalg.norm(motion) > 1e-3:
        img = cv2.filter2D(img, -1, _motion_kernel(motion), borderType=cv2.BORDER_REPLICATE)
    if fm.vignetting:
        cx, cy = intrinsics.K[0, 2], intrinsics.K[1, 2]
        r2_max = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, W - 1) for y in (0, H - 1))
        yy, xx = np.ogrid[0:H, 0:W]
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2).astype(np.float32)
        img = img * (1.0 - np.float32(fm.vignetting) * r2 / np.float32(r2_max))
    electrons = np.maximum(img * np.float32(fm.white_e / fm.white_reflectance), 0.0)
    if float(electrons.min()) >= _POISSON_GAUSSIAN_E:
        sd = np.sqrt(electrons + np.float32(fm.read_noise_e) ** 2)
        electrons += sd * rng.standard_normal((H, W), dtype=np.float32)
    else:
        electrons = rng.poisson(electrons).astype(np.float32)
        electrons += np.float32(fm.read_noise_e) * rng.standard_normal((H, W), dtype=np.float32)
    signal = np.clip(electrons / np.float32(fm.full_scale_e), 0.0, 1.0)
    codes = np.arange(_GAMMA_LUT_SIZE, dtype=np.float64) / (_GAMMA_LUT_SIZE - 1)
    lut = np.clip(np.rint(255.0 * codes ** (1.0 / fm.gamma)), 0, 255).astype(np.uint8)
    return lut[np.rint(signal * np.float32(_GAMMA_LUT_SIZE - 1)).astype(np.int32)]


def _pattern_extent(spec: TargetSpec) -> tuple[float, float, float, float, float]:
    """``(x0, y0, x1, y1, cell)`` of the printed sheet (pattern + margin) [m]."""
    if spec.type == "apriltag":
        cell = float(spec.size_m) / marker_cells(spec)
        return -cell, -cell, float(spec.size_m) + cell, float(spec.size_m) + cell, cell
    s = float(spec.square_size_m)
    return -2 * s, -2 * s, spec.squares_x * s, spec.squares_y * s, s


def target_texture(spec: TargetSpec, px_per_m: float) -> tuple[np.ndarray, Array]:
    """The flat printed pattern and the map from target metres to its pixels.

    The texture (uint8, black 0, white 255) holds the pattern with a white
    margin of one square (one marker cell for an AprilTag). Its resolution is
    ``px_per_m`` rounded so that a square (cell) spans a whole number of
    texels, which keeps every pattern edge on a texel boundary.

    Returns
    -------
    texture : (rows, cols) uint8.
    H_texture_target : (3, 3) map of target-plane points ``(x, y, 1)`` [m] to
        homogeneous texture pixel coordinates (pixel centres at integers).
    """
    validate_target(spec)
    x0, y0, x1, y1, cell = _pattern_extent(spec)
    n = max(1, int(round(cell * float(px_per_m))))
    ppm = n / cell
    cols, rows = int(round((x1 - x0) / cell)), int(round((y1 - y0) / cell))
    if spec.type == "checkerboard":
        sx, sy = int(spec.squares_x), int(spec.squares_y)
        small = np.full((rows, cols), 255, np.uint8)
        b, a = np.mgrid[0:sy, 0:sx]
        small[1:-1, 1:-1] = np.where((a + b) % 2 == 0, 0, 255).astype(np.uint8)
        texture = np.repeat(np.repeat(small, n, axis=0), n, axis=1)
    elif spec.type == "charuco":
        texture = _charuco_texture(spec, n)
    else:
        cells = marker_cells(spec)
        marker = cv2.aruco.generateImageMarker(
            aruco_dictionary(spec), int(spec.tag_id), cells * n, borderBits=1
        )
        texture = np.full((rows * n, cols * n), 255, np.uint8)
        texture[n:-n, n:-n] = marker
    H = np.array([[ppm, 0.0, -x0 * ppm - 0.5], [0.0, ppm, -y0 * ppm - 0.5], [0.0, 0.0, 1.0]])
    return np.ascontiguousarray(texture), H


def _charuco_texture(spec: TargetSpec, n: int) -> np.ndarray:
    board = charuco_board(spec)
    sx, sy = int(spec.squares_x), int(spec.squares_y)
    s = float(spec.square_size_m)
    ppm = n / s
    texture = np.full(((sy + 2) * n, (sx + 2) * n), 255, np.uint8)
    for b in range(sy):
        for a in range(sx):
            if (a + b) % 2 == 0:
                texture[(b + 1) * n:(b + 2) * n, (a + 1) * n:(a + 2) * n] = 0
    side = max(int(round(spec.marker_size_m * ppm)), aruco_dictionary(spec).markerSize + 2)
    dictionary = board.getDictionary()
    for marker_id, corners in zip(board.getIds().ravel(), board.getObjPoints(), strict=True):
        centre = np.asarray(corners, dtype=float)[:, :2].mean(axis=0) * ppm + n
        r0 = int(round(centre[1] - side / 2))
        c0 = int(round(centre[0] - side / 2))
        texture[r0:r0 + side, c0:c0 + side] = cv2.aruco.generateImageMarker(
            dictionary, int(marker_id), side, borderBits=1
        )
    return texture


def _undistort_normalised(pix: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Normalised ideal coordinates (N, 2) of distorted pixels (N, 2)."""
    pts = np.ascontiguousarray(pix, dtype=np.float64).reshape(-1, 1, 2)
    if intrinsics.model == "fisheye":
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        und = cv2.fisheye.undistortPoints(pts, intrinsics.K, intrinsics.dist[:4], criteria=crit)
    else:
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-5)
        und = cv2.undistortPoints(pts, intrinsics.K, intrinsics.dist, criteria=crit)
    return und.reshape(-1, 2)


def _texture_scale(
    spec: TargetSpec, intrinsics: Intrinsics, T_camera_target: Array, supersample: int
) -> float:
    """Texels per metre so that a texel is about one subsample where the
    target is nearest to the camera."""
    x0, y0, x1, y1, _ = _pattern_extent(spec)
    corners = np.array([[x0, y0, 0, 1], [x1, y0, 0, 1], [x1, y1, 0, 1], [x0, y1, 0, 1]], float)
    z = (corners @ T_camera_target[2, :].T)
    z_near = max(float(z.min()), 1e-3)
    f = float(max(intrinsics.K[0, 0], intrinsics.K[1, 1]))
    ppm = _TEXELS_PER_SUBSAMPLE * supersample * f / z_near
    return min(ppm, _MAX_TEXTURE_SIDE / max(x1 - x0, y1 - y0))


def _coarse_map(intrinsics: Intrinsics, H_texture_camera: Array) -> np.ndarray:
    """Texture coordinates (ny, nx, 2) float32 on the coarse pixel grid.

    Node ``(k, l)`` sits at pixel ``((h-1)/2 + h*(l-pad), (h-1)/2 + h*(k-pad))``,
    the grid on which ``cv2.resize`` by ``h*ss`` lands every fine sample at
    pixel coordinate ``(X + 0.5) / ss - 0.5``. Rays that miss the target plane
    (behind the camera) get coordinates far outside the texture.
    """
    W, H = int(intrinsics.width), int(intrinsics.height)
    h, m = _COARSE_STEP_PX, _COARSE_PAD
    nx, ny = -(-W // h) + 2 * m, -(-H // h) + 2 * m
    xs = (h - 1) / 2 + h * (np.arange(nx) - m)
    ys = (h - 1) / 2 + h * (np.arange(ny) - m)
    gx, gy = np.meshgrid(xs, ys)
    norm = _undistort_normalised(np.stack([gx.ravel(), gy.ravel()], axis=1), intrinsics)
    rays = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
    uvw = rays @ H_texture_camera.T
    w = uvw[:, 2]
    ok = w > 1e-9
    uv = np.full((len(uvw), 2), _FAR)
    uv[ok] = uvw[ok, :2] / w[ok, None]
    return np.clip(uv, _FAR, -_FAR).astype(np.float32).reshape(ny, nx, 2)


def _sample_strip(
    texture: np.ndarray, coarse: np.ndarray, row0: int, rows: int, width: int, ss: int,
    border: int,
) -> np.ndarray:
    """Box-filtered pattern (rows, width) float32 of image rows ``row0..row0+rows``
    (``row0`` and ``rows`` multiples of the coarse step)."""
    h, m = _COARSE_STEP_PX, _COARSE_PAD
    k0 = row0 // h
    block = coarse[k0:k0 + rows // h + 2 * m]
    fine = cv2.resize(
        block, (block.shape[1] * h * ss, block.shape[0] * h * ss),
        interpolation=cv2.INTER_LINEAR,
    )
    c0 = m * h * ss
    fine = np.ascontiguousarray(fine[c0:c0 + rows * ss, c0:c0 + width * ss])
    sampled = cv2.remap(
        texture, fine, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )
    return cv2.resize(sampled, (width, rows), interpolation=cv2.INTER_AREA)


def render_target(
    spec: TargetSpec,
    intrinsics: Intrinsics,
    T_camera_target: Array,
    options: RenderOptions | None = None,
    rng: np.random.Generator | None = None,
    formation: ImageFormation | None = None,
    motion_px: Array | None = None,
) -> np.ndarray:
    """Image (height, width) uint8 of the target at a pose, through the lens.

    Parameters
    ----------
    spec : the target (printed with a white margin of one square/cell).
    intrinsics : camera model including its distortion.
    T_camera_target : (4, 4) pose of the target frame in the camera [m]. A
        target seen from behind (its printed face turned away) is not drawn.
    options : image formation effects; defaults to a clean, sharp image.
    rng : source of the sensor noise (only drawn from when ``noise_std > 0``
        or a physical ``formation`` is given); a fixed seed is used when
        omitted, so the function is pure.
    formation : a physical camera (:func:`form_image`) instead of the effects
        of ``options`` (whose occlusions and background still apply);
        ``ImageFormation(ideal=True)``: the sampled pattern, nothing else.
    motion_px : (2,) image motion during the exposure [px] (physical model only).
    """
    opts = options or RenderOptions()
    T = np.asarray(T_camera_target, dtype=float)
    W, H = int(intrinsics.width), int(intrinsics.height)
    ss = max(1, int(opts.supersample))
    background = float(opts.background)
    facing = float(T[:3, 2] @ T[:3, 3]) > 0
    if facing:
        texture, H_tex_target = target_texture(
            spec, _texture_scale(spec, intrinsics, T, ss)
        )
        A = np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
        H_texture_camera = H_tex_target @ np.linalg.inv(A)
        coarse = _coarse_map(intrinsics, H_texture_camera)
        border = int(np.clip(round(background), 0, 255))
        h = _COARSE_STEP_PX
        img = np.empty((-(-H // h) * h, W), np.float32)
        for row0 in range(0, H, _STRIP_ROWS):
            rows = min(_STRIP_ROWS, len(img) - row0)
            img[row0:row0 + rows] = _sample_strip(texture, coarse, row0, rows, W, ss, border)
        img = img[:H]
    else:
        img = np.full((H, W), background, np.float32)
    if formation is not None:
        for x, y, w, h in opts.occlusion or []:
            img[max(0, y):max(0, y + h), max(0, x):max(0, x + w)] = background
        if formation.ideal:
            return np.clip(np.rint(img), 0, 255).astype(np.uint8)
        gen = rng if rng is not None else np.random.default_rng(0)
        depth = _depth_map(intrinsics, T) if facing else np.full((H, W), 1e3, np.float32)
        return form_image(img, intrinsics, depth, formation, gen, motion_px)
    if opts.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(opts.blur_sigma_px))
    img = img * np.float32(opts.gain) + np.float32(opts.offset)
    if opts.vignetting:
        cx, cy = intrinsics.K[0, 2], intrinsics.K[1, 2]
        r2_max = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, W - 1) for y in (0, H - 1))
        yy, xx = np.ogrid[0:H, 0:W]
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2).astype(np.float32)
        img *= 1.0 - np.float32(opts.vignetting) * r2 / np.float32(r2_max)
    for x, y, w, h in opts.occlusion or []:
        img[max(0, y):max(0, y + h), max(0, x):max(0, x + w)] = background
    if opts.noise_std > 0:
        gen = rng if rng is not None else np.random.default_rng(0)
        img += np.float32(opts.noise_std) * gen.standard_normal((H, W), dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
