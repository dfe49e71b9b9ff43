"""Is the data plausible? Checks from the data itself, before and after a solve.

Every check takes arrays and returns :class:`Finding` objects: a one-line
diagnosis naming the cause and the fix, the dataset key it concerns, and a
severity. ``error`` findings mean the input is wrong and must not be solved
(wrong units, the wrong setup, a target size off by a large factor, a camera
matrix that is no camera); ``suspect`` findings mean a result can be computed
but is implausible, so it is reported NOT ACCEPTED.

The checks and the figures they use:

- flange positions: a UR reaches at most 1.75 m (UR20); the median
  ``|tcp_pose[:3]|`` over 3 m means other units (1000x: millimetres);
- rotation vectors: ``|[rx, ry, rz]|`` over 2*pi is no angle in radians;
- the setup: the rotations of both setups are fitted (``R_M R_Y = R_X R_C``,
  no translations, so no units or target size enter); the declared one
  fitting several times worse than the other, and badly, means the setup is
  swapped;
- the target size: with those rotations, the translations of
  ``X C_i = M_i Y`` are fitted with a free scale ``s`` of the camera-target
  translations. ``s`` is 1 when the target's size is right: the robot's
  motion (metres) and the camera's view of the target (in target sizes) agree.
  A target size ``k`` times too large gives ``s = 1/k`` (the camera would be
  ``k`` times further from the target than it is);
- the camera matrix: focal lengths finite and positive, the principal point
  inside the image.

Frames and units as in :mod:`solver.problem`: ``T_base_flange`` (4x4, m),
``T_camera_target`` from PnP (4x4, m, scaled by the declared target size).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from solver.linear import _rotation_estimate
from solver.problem import SETUPS, Setup, mount_motion, unknown_names
from solver.transforms import Array

Severity = Literal["error", "suspect"]

MAX_REACH_M = 3.0
"""Median flange distance from the base above which positions are not metres [m]."""
MAX_BASE_DISTANCE_M = 5.0
"""A solved camera or target farther than this from the base is implausible [m]."""
MAX_FLANGE_DISTANCE_M = 0.5
"""A solved camera or target farther than this from the flange is implausible [m]."""
SETUP_RATIO = 4.0
"""The declared setup is swapped when it fits this many times worse than the other ..."""
SETUP_FLOOR_DEG = 2.0
"""... and its rotation RMS exceeds this [deg] (real data fit at 0.04-1.1 deg)."""
SCALE_ERROR = 2.0
"""A target-size scale further than this factor from 1 is an input error."""
SCALE_SUSPECT = 1.3
"""... further than this factor (real data: 0.94-1.14), a result is NOT ACCEPTED."""


@dataclass(frozen=True)
class Finding:
    """One diagnosis.

    Attributes
    ----------
    check : which check (``tcp_units``, ``rotvec_units``, ``setup``,
        ``target_scale``, ``camera_matrix``, ``result``, ...).
    severity : ``error`` (fix the input; exit 2) or ``suspect`` (NOT ACCEPTED; exit 3).
    key : the dataset key concerned, e.g. ``samples[*].tcp_pose``.
    message : one line: the cause and the fix.
    value : the figure the check measured (units in ``check``'s docs).
    """

    check: str
    severity: Severity
    key: str
    message: str
    value: float | None = None

    def to_json_dict(self) -> dict:
        return {"check": self.check, "severity": self.severity, "key": self.key,
                "message": self.message, "value": self.value}


def first_error(findings: list[Finding]) -> Finding | None:
    """The first ``error`` finding, or None."""
    return next((f for f in findings if f.severity == "error"), None)


# --- robot poses ------------------------------------------------------------
def check_tcp_units(tcp_poses: Array, max_reach_m: float = MAX_REACH_M) -> list[Finding]:
    """Flange positions in metres and rotation vectors in radians?

    Parameters
    ----------
    tcp_poses : (n, 6) UR poses ``[x, y, z, rx, ry, rz]`` as given (m, rad).
    max_reach_m : median ``|[x, y, z]|`` above which the positions are not metres.
    """
    p = np.asarray(tcp_poses, dtype=float).reshape(-1, 6)
    out = []
    reach = float(np.median(np.linalg.norm(p[:, :3], axis=1)))
    if reach > max_reach_m:
        for factor, unit in ((1000.0, "millimetres"), (100.0, "centimetres")):
            if reach / factor <= max_reach_m:
                out.append(Finding(
                    "tcp_units", "error", "samples[*].tcp_pose",
                    f"tcp_pose looks like {unit}: read as metres the flange would be "
                    f"{reach:.0f} m from the base (median), {reach / factor:.2f} m if they are "
                    f"{unit}; give x, y, z in metres", reach))
                break
        else:
            out.append(Finding(
                "tcp_units", "error", "samples[*].tcp_pose",
                f"tcp_pose: the flange is typically {reach:.3g} m from the base, beyond any "
                "UR's reach; give x, y, z in metres in the robot base frame", reach))
    angles = np.linalg.norm(p[:, 3:], axis=1)
    worst = int(np.argmax(angles))
    if angles[worst] > 2 * np.pi + 1e-6:
        out.append(Finding(
            "rotvec_units", "error", f"samples[{worst}].tcp_pose",
            f"tcp_pose rotation vectors look like degrees: |[rx, ry, rz]| = "
            f"{angles[worst]:.1f} is more than 2*pi, no angle in radians; give rx, ry, rz in "
            "radians (UR's rotation vector)", float(angles[worst])))
    return out


# --- the setup and the target size ------------------------------------------
@dataclass
class RotationFit:
    """Rotation-only fit of one setup (``R_M R_Y = R_X R_C``, no translations).

    Attributes
    ----------
    setup : the setup assumed.
    rms_deg : RMS rotation misfit of ``R_X^T R_M R_Y`` against ``R_C`` [deg].
    R_X, R_Y : (3, 3) rotations of ``X`` and ``Y``.
    """

    setup: Setup
    rms_deg: float
    R_X: Array
    R_Y: Array


def rotation_fit(setup: Setup, T_base_flange: list[Array], T_camera_target: list[Array]
                 ) -> RotationFit:
    """Fit the rotations of ``X`` and ``Y`` alone for ``setup`` (at least 2 samples)."""
    M = [mount_motion(setup, T) for T in T_base_flange]
    RM = np.array([np.asarray(m)[:3, :3] for m in M])
    RC = np.array([np.asarray(c, dtype=float)[:3, :3] for c in T_camera_target])
    Rx, Ry = _rotation_estimate(RM, RC)
    P = np.transpose(Rx) @ RM @ Ry
    ang = Rotation.from_matrix(np.transpose(P, (0, 2, 1)) @ RC).magnitude()
    return RotationFit(setup, float(np.degrees(np.sqrt(np.mean(ang**2)))), Rx, Ry)


@dataclass
class SetupCheck:
    """Both setups' rotation fits; ``ratio`` = declared RMS / other RMS."""

    declared: RotationFit
    other: RotationFit
    ratio: float
    findings: list[Finding] = field(default_factory=list)


def check_setup(setup: Setup, T_base_flange: list[Array], T_camera_target: list[Array],
                ratio: float = SETUP_RATIO, floor_deg: float = SETUP_FLOOR_DEG) -> SetupCheck:
    """Does the other setup fit the rotations far better than the declared one?"""
    other_setup = next(s for s in SETUPS if s != setup)
    d = rotation_fit(setup, T_base_flange, T_camera_target)
    o = rotation_fit(other_setup, T_base_flange, T_camera_target)
    r = d.rms_deg / max(o.rms_deg, 1e-9)
    findings = []
    if d.rms_deg > floor_deg and r > ratio:
        findings.append(Finding(
            "setup", "error", "setup",
            f"setup: the other setup fits {_times(r)} better (rotation RMS {o.rms_deg:.2g} deg "
            f"against {d.rms_deg:.1f} deg): is this {other_setup}? set setup: {other_setup}",
            r))
    return SetupCheck(d, o, r, findings)


def _times(r: float) -> str:
    return f"{r:.0f}x" if r < 1000 else "over 1000x"


@dataclass
class ScaleFit:
    """The free scale of the camera-target translations that fits the robot's motion.

    Attributes
    ----------
    scale : ``s``; 1 when the declared target size is right, ``1/k`` when it is
        ``k`` times too large.
    scale_sigma : its standard error from the fit's residuals.
    t_X, t_Y : (3,) translations of ``X`` and ``Y`` [m] fitted with it.
    """

    scale: float
    scale_sigma: float
    t_X: Array
    t_Y: Array


def target_scale(setup: Setup, T_base_flange: list[Array], T_camera_target: list[Array],
                 R_X: Array, R_Y: Array) -> ScaleFit:
    """Least squares of ``R_X (s t_Ci) + t_X - R_Mi t_Y = t_Mi`` for ``s, t_X, t_Y``.

    ``R_Y`` is not needed by the translation equations; it is accepted so a
    :class:`RotationFit` can be passed whole.
    """
    del R_Y
    rows, rhs = [], []
    for T, C in zip(T_base_flange, T_camera_target, strict=True):
        M = mount_motion(setup, T)
        A = np.zeros((3, 7))
        A[:, 0] = R_X @ np.asarray(C, dtype=float)[:3, 3]
        A[:, 1:4] = np.eye(3)
        A[:, 4:7] = -M[:3, :3]
        rows.append(A)
        rhs.append(M[:3, 3])
    A, b = np.vstack(rows), np.concatenate(rhs)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = b - A @ sol
    dof = max(len(b) - 7, 1)
    cov = (r @ r / dof) * np.linalg.pinv(A.T @ A)
    return ScaleFit(float(sol[0]), float(np.sqrt(max(cov[0, 0], 0.0))), sol[1:4], sol[4:7])


def check_target_scale(fit: ScaleFit, size_key: str, size_m: float,
                       error_factor: float = SCALE_ERROR,
                       suspect_factor: float = SCALE_SUSPECT) -> list[Finding]:
    """A target-size finding when the fitted scale is far from 1.

    Parameters
    ----------
    fit : from :func:`target_scale`.
    size_key, size_m : the dataset's size key (e.g. ``target.square_size_m``) and value [m].
    """
    s = fit.scale
    if not np.isfinite(s) or s <= 0:
        return [Finding("target_scale", "error", size_key,
                        f"{size_key}: the robot's motion and the camera's view of the target "
                        "do not agree at any target size; check the target and the tcp_pose "
                        "frames", s)]
    k = 1.0 / s
    if max(k, s) <= suspect_factor:
        return []
    severity: Severity = "error" if max(k, s) > error_factor else "suspect"
    big = "large" if k > 1 else "small"
    return [Finding(
        "target_scale", severity, size_key,
        f"{size_key}: {size_m:g} m looks {max(k, s):.1f}x too {big}: the robot's motion fits "
        f"{size_m * s:.4g} m; measure the printed target", k)]


# --- the camera matrix ------------------------------------------------------
def check_camera_matrix(K: Array, width: int, height: int) -> list[Finding]:
    """Is ``K`` ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, ``fx, fy > 0``, ``(cx, cy)`` inside?"""
    K = np.asarray(K, dtype=float).reshape(3, 3)
    out = []
    form = "K is [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels"
    if not np.all(np.isfinite(K)):
        out.append(Finding("camera_matrix", "error", "camera.K",
                           f"camera.K: not all values are finite; {form}"))
        return out
    for name, v in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not v > 0:
            out.append(Finding("camera_matrix", "error", "camera.K",
                               f"camera.K: focal length {name} = {v:g} px; {form}, fx and fy > 0 "
                               f"(typically 0.5-5x the image width, {width} px)", float(v)))
    if out:
        return out
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 1e-9:
        out.append(Finding("camera_matrix", "error", "camera.K",
                           f"camera.K: rows 2 and 3 are {K[1].tolist()}, {K[2].tolist()}; {form}"))
    if not (0 < K[0, 2] < width and 0 < K[1, 2] < height):
        out.append(Finding("camera_matrix", "error", "camera.K",
                           f"camera.K: principal point ({K[0, 2]:g}, {K[1, 2]:g}) px lies "
                           f"outside the {width}x{height} image; {form}"))
    return out


# --- the result ---------------------------------------------------------------
def check_result(setup: Setup, X: Array, Y: Array, reprojection_rms_px: float,
                 image_diagonal_px: float, max_base_distance_m: float = MAX_BASE_DISTANCE_M,
                 max_flange_distance_m: float = MAX_FLANGE_DISTANCE_M) -> list[Finding]:
    """Suspect results: mounts out of reach, corners not fitted.

    Parameters
    ----------
    X, Y : the solved ``T_cammount_camera``, ``T_tgtmount_target`` (4x4, m).
    reprojection_rms_px : RMS over the used samples [px].
    image_diagonal_px : the image diagonal [px]; an RMS over 2 % of it means the
        model does not describe the data.
    max_base_distance_m, max_flange_distance_m : farthest plausible camera or
        target from the base, and from the flange [m].
    """
    out = []
    x_name, y_name = unknown_names(setup)
    for name, T in ((x_name, X), (y_name, Y)):
        d = float(np.linalg.norm(np.asarray(T, dtype=float)[:3, 3]))
        limit = max_flange_distance_m if name.startswith("T_flange") else max_base_distance_m
        if d > limit:
            where = "the flange" if name.startswith("T_flange") else "the base"
            out.append(Finding("result", "suspect", name,
                               f"{name}: {d:.2f} m from {where} is implausible (more than "
                               f"{limit:g} m); check the tcp_pose frame and the target size", d))
    if reprojection_rms_px > 0.02 * image_diagonal_px:
        out.append(Finding("result", "suspect", "residuals.reprojection_rms_px",
                           f"reprojection RMS {reprojection_rms_px:.1f} px is over 2 % of the "
                           "image diagonal: the poses and images do not fit one calibration",
                           float(reprojection_rms_px)))
    return out
