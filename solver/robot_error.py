"""The robot's pose error: a random part and a systematic part shared by nearby poses.

Model
-----
The robot reports the flange pose ``F_i`` (``T_base_flange``); the true pose is
``F_i @ se3_exp(d_i + s_i)`` (flange-frame twists ``[omega, v]``, rad and m):

- ``d_i``, the random part: independent per pose, zero mean, one scale for
  rotation and one for translation (repeatability, encoder noise, a pose
  read while settling);
- ``s_i``, the systematic part: a field over the workspace that nearby poses
  share (an arm whose link lengths, joint zeros or stiffness differ from the
  controller's model is off by nearly the same amount at nearby poses). Here
  a base-frame twist linear in the flange position,

  ``s_i = Ad(F_i^-1) @ A @ u_i``,  ``u_i = (p_i - p_mean) / spread``,

  with ``A`` (6, 3) unknown, ``p_mean`` and ``spread`` the centroid and RMS
  distance of the samples' flange positions ``p_i``. Its rows are held by
  zero-mean priors, one scale for the rotational rows (rad per spread) and
  one for the translational rows (m per spread). In
  Gaussian-process terms it is a linear kernel over the flange position. Its
  constant part (a fixed twist of the whole arm in the base or the flange
  frame) is left out: ``X`` and ``Y`` absorb it exactly.

All scales, with the corners' pixel scale, are estimated from the data by
variance components (:func:`solver.refine.refine`): with a random robot
error the systematic scales shrink to nothing, and the model is the random
one.

What the reported transforms are for
------------------------------------
A user turns camera measurements into robot targets through ``X`` and ``Y``
and the controller's own, uncorrected poses. The transforms reported are
therefore those that, with the reported poses, best reproduce what the
fitted model predicts over the region the robot worked in
(:func:`absorb_systematic`): the systematic part the transforms can carry
is handed to them, weighted by its effect in the image. With a random robot
error nothing is handed over, and they are the maximum-likelihood estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.problem import Intrinsics, mount_motion
from solver.projection import project_points
from solver.quality import predicted_camera_target
from solver.refine import NoiseModel, refine, se3_exp_many
from solver.transforms import Array, invert_transform

N_COEFFICIENTS = 18
"""Unknowns of the systematic field: a base-frame 6-twist per position axis."""


@dataclass(frozen=True)
class SystematicBasis:
    """The systematic field's basis at a set of flange poses.

    Attributes
    ----------
    basis : (n, 6, 18) flange-frame twist of pose ``i`` per unit coefficient
        (``A`` row-major).
    rotational : (18,) True for a coefficient of a rotational row.
    centre_m : (3,) centroid of the flange positions in the base frame [m].
    spread_m : RMS distance of the flange positions from it [m].
    """

    basis: Array
    rotational: Array
    centre_m: Array
    spread_m: float


def adjoint(T: Array) -> Array:
    """(6, 6) adjoint of ``T`` for twists ``[omega, v]``: ``T exp(xi) T^-1 = exp(Ad xi)``."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[3:, 3:] = R
    out[3:, :3] = tx @ R
    return out


def position_field_basis(T_base_flange: list[Array] | Array) -> SystematicBasis:
    """The basis of the systematic field (module docstring) at the given poses.

    Parameters
    ----------
    T_base_flange : (n, 4, 4) reported flange poses [m].
    """
    F = np.asarray(T_base_flange, dtype=float).reshape(-1, 4, 4)
    p = F[:, :3, 3]
    centre = p.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((p - centre) ** 2, axis=1))))
    u = (p - centre) / max(spread, 1e-6)
    n = len(F)
    K = np.zeros((n, 6, N_COEFFICIENTS))
    for r in range(6):
        K[:, r, 3 * r : 3 * r + 3] = u
    basis = np.array([adjoint(invert_transform(Fi)) @ Ki for Fi, Ki in zip(F, K, strict=True)])
    rotational = np.repeat(np.arange(6) < 3, 3)
    return SystematicBasis(basis=basis, rotational=rotational, centre_m=centre,
                           spread_m=spread)


def field_rms(systematic: Array) -> tuple[float, float]:
    """RMS over the samples of the systematic twists' rotation [rad] and
    translation [m] (norms of the 3-vectors)."""
    s = np.asarray(systematic, dtype=float).reshape(-1, 6)
    if len(s) == 0:
        return 0.0, 0.0
    rot = float(np.sqrt(np.mean(np.sum(s[:, :3] ** 2, axis=1))))
    trans = float(np.sqrt(np.mean(np.sum(s[:, 3:] ** 2, axis=1))))
    return rot, trans


def absorb_systematic(
    setup: str,
    T_base_flange: list[Array],
    points_target_m: list[Array],
    intrinsics: Intrinsics,
    X: Array,
    Y: Array,
    systematic: Array,
) -> tuple[Array, Array]:
    """The transforms that, with the reported flange poses, best reproduce the
    views the fitted model predicts with the systematic error (module docstring).

    The target points of every sample are projected through the true flange
    poses ``F_i @ se3_exp(s_i)`` with ``X``, ``Y``, and ``X``, ``Y`` are refitted
    to those corners with the reported poses taken as exact (least squares,
    every view alike). With no systematic error it returns ``X``, ``Y``.

    Parameters
    ----------
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    T_base_flange : reported flange poses (4x4, m).
    points_target_m : per sample, (N_i, 3) target points [m].
    intrinsics : the camera model.
    X, Y : ``T_cammount_camera`` and ``T_tgtmount_target`` of the fitted model.
    systematic : (n, 6) systematic flange twists of the fitted model [rad, m].

    Returns
    -------
    (X, Y) for the reported poses.
    """
    s = np.asarray(systematic, dtype=float).reshape(-1, 6)
    if not np.any(s):
        return X, Y
    F = np.array([np.asarray(T, dtype=float) for T in T_base_flange])
    F_true = F @ se3_exp_many(s)
    corners = [
        project_points(P, predicted_camera_target(X, Y, mount_motion(setup, Ft)), intrinsics)
        for P, Ft in zip(points_target_m, F_true, strict=True)
    ]
    fit = refine(setup, list(F), points_target_m, corners, intrinsics, X, Y,
                 model_robot_noise=False, estimate_noise=False, noise=NoiseModel(sigma_px=1.0),
                 loss="linear", polish=False, max_iterations=20)
    return fit.X, fit.Y
