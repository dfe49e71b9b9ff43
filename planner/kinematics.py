"""Forward and inverse kinematics of Universal Robots arms.

Frames and units
----------------
Poses are 4x4 ``T_base_flange`` in metres, in UR's base frame (the frame
``getActualTCPPose()`` reports in, which is DH frame 0; ROS's ``base_link`` is
this frame turned by pi about z) with the flange as DH frame 6 (zero TCP offset).
Joint angles are radians, in the controller's convention (standard DH, all theta
offsets zero; parameters and sources in :mod:`planner.models`).

Twists are ``[omega, v]`` (rotation first), as in :mod:`solver.transforms`; only
:func:`geometric_jacobian` uses the textbook ``[v; omega]`` row order.

Inverse kinematics
------------------
The closed form is the standard one for the UR geometry (K. Hawkins, "Analytic
inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013): joint 1
from the wrist-2/wrist-3 axis point (origin of frame 5), joint 5 from the angle
between the flange z axis and the joint-2 axis, joint 6 from the flange
orientation, then the planar joints 2-4. Each of joints 1, 3 and 5 has two
roots, chosen by a flag; a configuration's branch is
``shoulder * 4 + elbow * 2 + wrist`` with

- ``shoulder = 1`` when joint 1 takes the ``-acos`` root, which is when the
  origin of frame 5 lies on the +x side of frame 1 in the arm plane
  (``a2 c2 + a3 c23 + d5 s234 > 0``; at ``q = 0`` it is on the -x side),
- ``elbow = 1`` when ``sin q3 < 0``,
- ``wrist = 1`` when ``sin q5 < 0``.

Every closed-form root is refined by Newton steps and kept only when
``fk(q)`` reproduces the pose to 1e-9 m and 1e-9 rad. At a wrist singularity
(``sin q5 = 0``) joints 4 and 6 turn about parallel axes, so joint 6 is set to a
reference value (0 by default), or to the nearest value the arm can reach.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.models import URModel
from solver.transforms import adjoint, invert_transform, matrix_to_rotvec

Array = NDArray[np.float64]

IK_TOLERANCE_M = 1e-9
IK_TOLERANCE_RAD = 1e-9
_POLISH_TOLERANCE = 1e-13
_ROOT_SLACK = 1e-7
_WRIST_SINGULAR = 1e-10
_WRIST_NEAR_SINGULAR = 1e-4
_DEDUP_RAD = 1e-9
_MAX_STEP_RAD = 0.5


# --------------------------------------------------------------------- forward


def _joints(q: ArrayLike) -> Array:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f"joint vector must have 6 entries, got shape {q.shape}")
    return q


def _dh(model: URModel) -> tuple[Array, Array, Array, Array]:
    """``a, d, cos(alpha), sin(alpha)`` arrays, with cos/sin of multiples of pi/2 exact."""
    ca = [0.0 if abs(c) < 1e-15 else c for c in map(math.cos, model.alpha)]
    sa = [0.0 if abs(s) < 1e-15 else s for s in map(math.sin, model.alpha)]
    return np.array(model.a), np.array(model.d), np.array(ca), np.array(sa)


def _link(model: URModel, i: int, theta: float) -> Array:
    """DH link transform ``T_{i-1,i}`` of joint ``i`` (1..6) at angle ``theta``."""
    a, d, alpha = model.a[i - 1], model.d[i - 1], model.alpha[i - 1]
    ca, sa = math.cos(alpha), math.sin(alpha)
    ca, sa = (0.0 if abs(ca) < 1e-15 else ca), (0.0 if abs(sa) < 1e-15 else sa)
    theta = theta + model.theta[i - 1]
    c, s = math.cos(theta), math.sin(theta)
    return np.array(
        [[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0.0, sa, ca, d], [0, 0, 0, 1.0]]
    )


def link_transforms(model: URModel, q: Array) -> Array:
    """DH link transforms ``T_{i-1,i}`` at joints ``q (..., 6)`` [rad], shape ``(..., 6, 4, 4)``.

    The one DH chain of the project (with the model's joint offsets ``theta``):
    :func:`fk`, :func:`fk_frames` and the planner's batched FK and IK
    (:mod:`planner.safety`, :mod:`planner.candidates`) all build on it.
    """
    a, d, ca, sa = _dh(model)
    if any(model.theta):
        q = q + np.asarray(model.theta)
    ct, st = np.cos(q), np.sin(q)
    T = np.zeros(q.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def fk(model: URModel, q: ArrayLike) -> Array:
    """Flange pose ``T_base_flange`` (4x4, m) at joint angles ``q`` (6,) [rad].

    A batch ``q`` of shape ``(..., 6)`` gives poses of shape ``(..., 4, 4)``.
    Equals ``pose_to_transform(getActualTCPPose())`` with a zero TCP offset.
    """
    L = link_transforms(model, _joints(q))
    T = L[..., 0, :, :]
    for i in range(1, 6):
        T = T @ L[..., i, :, :]
    return T


def fk_frames(model: URModel, q: ArrayLike) -> Array:
    """Poses ``T_base_frame_i`` of DH frames 0..6, shape ``(7, 4, 4)``.

    Frame 0 is the base (identity), frame ``i`` the frame after joint ``i``;
    joint ``i`` turns about the z axis of frame ``i - 1``; frame 6 is the flange.
    """
    q = _joints(q)
    if q.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q.shape}")
    L = link_transforms(model, q)
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        frames[i + 1] = frames[i] @ L[i]
    return frames


# ------------------------------------------------------------------- Jacobians


def jacobian_space(model: URModel, q: ArrayLike) -> Array:
    """Space Jacobian (6x6): ``V_s = J @ qdot`` with ``V_s = [omega; v]`` in the base frame.

    ``v`` is the velocity of the (possibly imaginary) body point at the base
    origin, so ``[V_s] = Tdot @ inv(T)``.
    """
    frames = fk_frames(model, q)
    z = frames[:6, :3, 2]
    o = frames[:6, :3, 3]
    return np.vstack([z.T, np.cross(o, z).T])


def jacobian_body(model: URModel, q: ArrayLike) -> Array:
    """Body Jacobian (6x6): ``V_b = J @ qdot``, ``V_b = [omega; v]`` in the flange frame.

    ``v`` is the velocity of the flange origin expressed in the flange frame,
    ``[V_b] = inv(T) @ Tdot``; ``J_b = Ad(inv(T)) @ J_s``.
    """
    frames = fk_frames(model, q)
    z = frames[:6, :3, 2]
    o = frames[:6, :3, 3]
    Js = np.vstack([z.T, np.cross(o, z).T])
    return adjoint(invert_transform(frames[6])) @ Js


def geometric_jacobian(model: URModel, q: ArrayLike) -> Array:
    """Geometric Jacobian (6x6): ``[pdot_flange; omega] = J @ qdot``, both in the base frame.

    Rows are linear velocity of the flange origin [m/s per rad/s] then angular
    velocity, the textbook (Siciliano / Spong) form.
    """
    frames = fk_frames(model, q)
    z = frames[:6, :3, 2]
    o = frames[:6, :3, 3]
    return np.vstack([np.cross(z, frames[6, :3, 3] - o).T, z.T])


# --------------------------------------------------------------- singularities


@dataclass
class SingularityMeasures:
    """Distances from the three UR singularities (0 = singular).

    Attributes
    ----------
    wrist : float
        ``|sin q5|``: 0 when the wrist-1 and wrist-3 axes are parallel.
    shoulder_m : float
        Distance [m] of the wrist centre (origin of frame 5, where the wrist-2
        and wrist-3 axes meet) from the base z axis, measured in the arm plane,
        i.e. without the constant ``d4`` shoulder offset across it:
        ``|a2 c2 + a3 c23 + d5 s234|``. 0 when the wrist centre lies on the
        cylinder of radius ``d4`` around the base axis, where the two shoulder
        branches meet.
    elbow : float
        ``|sin q3|``: 0 when the arm is stretched or folded.
    manipulability : float
        Yoshikawa's ``sqrt(det(J J^T))`` of the 6x6 Jacobian (the same for the
        space, body and geometric Jacobians; mixed units).
    """

    wrist: float
    shoulder_m: float
    elbow: float
    manipulability: float


def _arm_plane_reach(model: URModel, q: Array) -> float:
    a2, a3, d5 = model.a[1], model.a[2], model.d[4]
    return float(
        a2 * math.cos(q[1]) + a3 * math.cos(q[1] + q[2]) + d5 * math.sin(q[1] + q[2] + q[3])
    )


def singularity_measures(model: URModel, q: ArrayLike) -> SingularityMeasures:
    """Wrist, shoulder and elbow singularity measures and manipulability at ``q``."""
    q = _joints(q)
    J = jacobian_space(model, q)
    return SingularityMeasures(
        wrist=abs(math.sin(q[4])),
        shoulder_m=abs(_arm_plane_reach(model, q)),
        elbow=abs(math.sin(q[2])),
        manipulability=float(np.prod(np.linalg.svd(J, compute_uv=False))),
    )


# ------------------------------------------------------------ pose arithmetic


def wrap_to_pi(q: ArrayLike) -> Array:
    """Angles [rad] wrapped to ``(-pi, pi]``."""
    q = np.asarray(q, dtype=float)
    return np.pi - np.mod(np.pi - q, 2.0 * np.pi)


def pose_error(T_a: ArrayLike, T_b: ArrayLike) -> tuple[float, float]:
    """Translation [m] and rotation angle [rad] between two 4x4 poses.

    The angle is computed with ``atan2`` so it stays accurate down to 1e-16 rad.
    """
    T_a = np.asarray(T_a, dtype=float)
    T_b = np.asarray(T_b, dtype=float)
    R = T_a[:3, :3].T @ T_b[:3, :3]
    s = 0.5 * math.sqrt(
        (R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2
    )
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), math.atan2(s, c)


def _pose_errors(Ts: Array, T: Array) -> tuple[Array, Array]:
    """:func:`pose_error` of each pose in ``Ts`` (n, 4, 4) against ``T``."""
    R = np.swapaxes(Ts[:, :3, :3], 1, 2) @ T[:3, :3]
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    pos = np.linalg.norm(Ts[:, :3, 3] - T[:3, 3], axis=1)
    return pos, np.arctan2(0.5 * np.linalg.norm(w, axis=1), c)


def _pose(T: ArrayLike) -> Array:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"pose must be 4x4, got shape {T.shape}")
    return T


# ------------------------------------------------------------------ numeric IK


@dataclass
class NumericIKResult:
    """Outcome of :func:`ik_numeric`.

    Attributes
    ----------
    q : ndarray (6,)
        Best joint angles found [rad] (not wrapped: they stay near ``q0``).
    converged : bool
        True when both errors are within the requested tolerances.
    position_error_m, rotation_error_rad : float
        Remaining flange position and orientation error of ``fk(q)``.
    iterations : int
        Newton iterations taken.
    """

    q: Array
    converged: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


def ik_numeric(
    model: URModel,
    T_base_flange: ArrayLike,
    q0: ArrayLike,
    *,
    tol_m: float = 1e-10,
    tol_rad: float = 1e-10,
    max_iterations: int = 100,
    damping: float = 1e-6,
) -> NumericIKResult:
    """Joint angles reaching ``T_base_flange`` by Newton's method from ``q0``.

    Each step solves ``J_b dq = e`` with the body Jacobian and the body-frame
    error ``e = [rotvec(R^T R*); R^T (p* - p)]`` through a damped SVD
    pseudo-inverse (gains ``s / (s^2 + lambda^2)``, ``lambda = damping`` and
    raised when a step fails to reduce the error, so near singularities it is
    damped least squares). Steps are limited to 0.5 rad per joint and halved
    until the error decreases.

    Parameters
    ----------
    model : URModel
    T_base_flange : (4, 4) array
        Target flange pose in the base frame [m].
    q0 : (6,) array
        Start configuration [rad].
    tol_m, tol_rad : float
        Convergence tolerances on position [m] and rotation angle [rad].
    max_iterations : int
        Newton iterations allowed.
    damping : float
        Base damping ``lambda`` of the least-squares step.
    """
    T_target = _pose(T_base_flange)
    q = np.array(_joints(q0), dtype=float).reshape(6)
    T = fk(model, q)
    pos, rot = pose_error(T, T_target)
    lam = damping
    iterations = 0
    while not (pos <= tol_m and rot <= tol_rad) and iterations < max_iterations:
        iterations += 1
        R = T[:3, :3]
        e = np.concatenate(
            [matrix_to_rotvec(R.T @ T_target[:3, :3]), R.T @ (T_target[:3, 3] - T[:3, 3])]
        )
        U, S, Vt = np.linalg.svd(jacobian_body(model, q))
        cost = pos * pos + rot * rot
        improved = False
        for _ in range(4):
            dq = Vt.T @ ((S / (S * S + lam * lam)) * (U.T @ e))
            step = np.max(np.abs(dq))
            if step > _MAX_STEP_RAD:
                dq *= _MAX_STEP_RAD / step
            scale = 1.0
            for _ in range(12):
                q_new = q + scale * dq
                T_new = fk(model, q_new)
                pos_new, rot_new = pose_error(T_new, T_target)
                if pos_new * pos_new + rot_new * rot_new < cost:
                    improved = True
                    break
                scale *= 0.5
            if improved:
                break
            lam = max(10.0 * lam, 1e-6)
        if not improved:
            break
        q, T, pos, rot = q_new, T_new, pos_new, rot_new
        lam = max(0.1 * lam, damping)
    return NumericIKResult(
        q=q,
        converged=bool(pos <= tol_m and rot <= tol_rad),
        position_error_m=pos,
        rotation_error_rad=rot,
        iterations=iterations,
    )


# --------------------------------------------------------------- analytic IK


@dataclass
class IKSolutions:
    """Joint solutions of one flange pose.

    Attributes
    ----------
    q : ndarray (n, 6)
        Joint angles [rad]; from :func:`ik_analytic` each wrapped to ``(-pi, pi]``.
    branch : ndarray (n,) of int
        Branch id ``shoulder * 4 + elbow * 2 + wrist`` of each row (see
        :func:`branch_of`).
    """

    q: Array
    branch: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.q.shape[0])


def closed_form_geometry(model: URModel) -> URModel:
    """The exact UR geometry nearest ``model``, on which the closed form is solved.

    A nominal model is its own. Calibrated kinematics (joint offsets, twists a
    little off pi/2 and 0, link offsets along the parallel joints 2-4) break the
    closed form's assumptions: it is solved on this geometry (``theta = 0``, the
    twists UR's, ``d2 + d3`` moved into ``d4``, where along the parallel axes
    they act alike) and each root then refined by Newton steps on ``model``.
    """
    half = math.pi / 2.0
    exact_alpha = all(
        math.isclose(x, y, abs_tol=1e-12)
        for x, y in zip(model.alpha, (half, 0.0, 0.0, half, -half, 0.0), strict=True)
    )
    if (not any(model.theta) and exact_alpha and model.d[1] == model.d[2] == 0.0
            and model.a[0] == model.a[3] == model.a[4] == model.a[5] == 0.0):  # fmt: skip
        return model
    a, d = model.a, model.d
    return replace(
        model,
        a=(0.0, a[1], a[2], 0.0, 0.0, 0.0),
        d=(d[0], 0.0, 0.0, d[1] + d[2] + d[3], d[4], d[5]),
        alpha=(half, 0.0, 0.0, half, -half, 0.0),
        theta=(0.0,) * 6,
    )


def _check_ur_geometry(model: URModel) -> None:
    a, d, alpha = model.a, model.d, model.alpha
    half = math.pi / 2.0
    ok = (
        a[0] == a[3] == a[4] == a[5] == 0.0
        and d[1] == d[2] == 0.0
        and a[1] != 0.0
        and a[2] != 0.0
        and d[5] != 0.0
        and all(
            math.isclose(x, y, abs_tol=1e-12)
            for x, y in zip(alpha, (half, 0.0, 0.0, half, -half, 0.0), strict=True)
        )
    )
    if not ok:
        raise ValueError(f"model {model.name!r} does not have the UR joint geometry")


def ik_keeping_branch(model: URModel, T_base_flange: ArrayLike, q_ref: ArrayLike
                      ) -> Array | None:
    """The solution on ``q_ref``'s branch nearest ``q_ref`` (:func:`ik_nearest`), else
    the nearest on any branch.

    An application that works near ``q_ref`` (a touch, a pick) moves without
    flipping shoulder, elbow or wrist; the nearest solution by joint distance
    alone can be a flipped one when a wrist joint must turn far (a tool kept
    pointing the same way in the base frame while joint 1 turns).
    """
    q = ik_nearest(model, T_base_flange, q_ref, branch=branch_of(model, q_ref))
    return q if q is not None else ik_nearest(model, T_base_flange, q_ref)


def branch_of(model: URModel, q: ArrayLike) -> int:
    """Branch id ``shoulder * 4 + elbow * 2 + wrist`` of configuration ``q``.

    ``shoulder = 1`` when ``a2 c2 + a3 c23 + d5 s234 > 0`` (joint 1 on its
    ``-acos`` root), ``elbow = 1`` when ``sin q3 < 0``, ``wrist = 1`` when
    ``sin q5 < 0``; the same labels :func:`ik_analytic` returns. Exactly at a
    singularity (the quantity or sine is 0) the flag is 0.
    """
    q = _joints(q)
    shoulder = int(_arm_plane_reach(model, q) > 0.0)
    elbow = int(math.sin(q[2]) < 0.0)
    wrist = int(math.sin(q[4]) < 0.0)
    return shoulder * 4 + elbow * 2 + wrist


def _clip_root(x: float) -> float | None:
    if abs(x) > 1.0 + _ROOT_SLACK or not math.isfinite(x):
        return None
    return max(-1.0, min(1.0, x))


def _closed_form(model: URModel, T: Array, q6_ref: float) -> list[Array]:
    """Unrefined closed-form roots (up to 8) of ``fk(q) = T``."""
    a2, a3 = model.a[1], model.a[2]
    d4, d6 = model.d[3], model.d[5]
    R, p = T[:3, :3], T[:3, 3]
    p05 = p - d6 * R[:, 2]
    r = math.hypot(p05[0], p05[1])
    if r == 0.0:
        return []
    ratio = _clip_root(d4 / r)
    if ratio is None:
        return []
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(ratio)
    r_min, r_max = abs(abs(a2) - abs(a3)), abs(a2) + abs(a3)
    roots: list[Array] = []
    for shoulder_sign in (1.0, -1.0):
        q1 = psi + shoulder_sign * phi + 0.5 * math.pi
        s1, c1 = math.sin(q1), math.cos(q1)
        # joint-2 axis z1 in flange coordinates is (c6 s5, -s6 s5, c5)
        zx = R[0, 0] * s1 - R[1, 0] * c1
        zy = R[0, 1] * s1 - R[1, 1] * c1
        zz = R[0, 2] * s1 - R[1, 2] * c1
        s5_abs = math.hypot(zx, zy)
        T16 = invert_transform(_link(model, 1, q1)) @ T
        for wrist_sign in (1.0, -1.0):
            q5 = wrist_sign * math.atan2(s5_abs, zz)
            s5 = wrist_sign * s5_abs
            q6_options: list[float | None] = []
            if s5_abs >= _WRIST_SINGULAR:
                q6_options.append(math.atan2(-zy / s5, zx / s5))
            if abs(s5) < _WRIST_NEAR_SINGULAR:
                q6_options.append(None)
            for q6 in q6_options:
                planar = _planar_target(model, T16, q5, q6, q6_ref, r_min, r_max)
                if planar is None:
                    continue
                x, y, q234, q6_used = planar
                c3 = _clip_root((x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3))
                if c3 is None:
                    continue
                for elbow_sign in (1.0, -1.0):
                    q3 = elbow_sign * math.acos(c3)
                    q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                    roots.append(np.array([q1, q2, q3, q234 - q2 - q3, q5, q6_used]))
                break
    return roots


def _planar_target(
    model: URModel,
    T16: Array,
    q5: float,
    q6: float | None,
    q6_ref: float,
    r_min: float,
    r_max: float,
) -> tuple[float, float, float, float] | None:
    """Frame-4 origin ``(x, y)`` and ``q2 + q3 + q4`` in frame 1 for given wrist joints.

    ``q6 = None`` marks a wrist singularity: joint 6 is then ``q6_ref``, or the
    nearest value with the frame-4 origin within the arm's reach.
    """
    q6_used = q6_ref if q6 is None else q6
    T14 = T16 @ invert_transform(_link(model, 5, q5) @ _link(model, 6, q6_used))
    r = math.hypot(T14[0, 3], T14[1, 3])
    if q6 is None and not r_min <= r <= r_max:
        d5, d6 = model.d[4], model.d[5]
        moved = _reachable_q6(T16, d5, d6, r, r_min, r_max, q6_used)
        if moved is None:
            return None
        q6_used = moved
        T14 = T16 @ invert_transform(_link(model, 5, q5) @ _link(model, 6, q6_used))
    return T14[0, 3], T14[1, 3], math.atan2(T14[1, 0], T14[0, 0]), q6_used


def _reachable_q6(
    T16: Array, d5: float, d6: float, r_now: float, r_min: float, r_max: float, q6_now: float
) -> float | None:
    """Joint 6 at a wrist singularity that puts the frame-4 origin within the arm's reach.

    With ``sin q5 = 0`` the frame-4 origin lies on a circle of radius ``d5``
    around the frame-5 origin in the arm plane, its place set by ``q6``; pick the
    point whose distance from the shoulder is ``r_now`` clipped to what both the
    circle and the two-link arm allow, on the side nearer the current ``q6``.
    """
    w = T16[:2, 3] - d6 * T16[:2, 2]
    w_norm = math.hypot(w[0], w[1])
    lo, hi = max(r_min, abs(w_norm - d5)), min(r_max, w_norm + d5)
    if lo > hi or w_norm == 0.0:
        return None
    margin = 0.01 * (hi - lo)
    r_goal = min(max(r_now, lo + margin), hi - margin)
    cos_gamma = max(-1.0, min(1.0, (w_norm**2 + d5**2 - r_goal**2) / (2.0 * d5 * w_norm)))
    gamma = math.acos(cos_gamma)
    base = math.atan2(w[1], w[0])
    best: float | None = None
    for sign in (1.0, -1.0):
        u = np.array([math.cos(base + sign * gamma), math.sin(base + sign * gamma), 0.0])
        u6 = T16[:3, :3].T @ u
        q6 = math.atan2(-u6[0], -u6[1])
        if best is None or abs(wrap_to_pi(q6 - q6_now)) < abs(wrap_to_pi(best - q6_now)):
            best = q6
    return best


def ik_analytic(model: URModel, T_base_flange: ArrayLike, *, q6_ref: float = 0.0) -> IKSolutions:
    """All closed-form joint solutions (up to 8) of a flange pose.

    Parameters
    ----------
    model : URModel
        A UR arm (the closed form needs the UR joint geometry).
    T_base_flange : (4, 4) array
        Flange pose in the base frame [m].
    q6_ref : float
        Joint 6 [rad] to use at a wrist singularity, where only ``q4 + q6`` or
        ``q4 - q6`` is determined (moved if the arm cannot reach it).

    Returns
    -------
    IKSolutions
        Solutions with every joint wrapped to ``(-pi, pi]``, each verified
        ``fk(q) == T`` to 1e-9 m / 1e-9 rad, labelled with :func:`branch_of`;
        coincident roots (at singularities) are returned once. Empty when the
        pose is out of reach.
    """
    geometry = closed_form_geometry(model)
    _check_ur_geometry(geometry)
    T = _pose(T_base_flange)
    roots = _closed_form(geometry, T, q6_ref)
    if not roots:
        return IKSolutions(q=np.zeros((0, 6)), branch=np.zeros(0, dtype=np.int64))
    Q = wrap_to_pi(np.array(roots) - np.asarray(model.theta))
    polish_iterations = 8 if geometry is model else 30
    pos, rot = _pose_errors(fk(model, Q), T)
    qs: list[Array] = []
    branches: list[int] = []
    for q, p, r in zip(Q, pos, rot, strict=True):
        if p > _POLISH_TOLERANCE or r > _POLISH_TOLERANCE:
            polished = ik_numeric(
                model, T, q, tol_m=_POLISH_TOLERANCE, tol_rad=_POLISH_TOLERANCE,
                max_iterations=polish_iterations,
            )
            q = wrap_to_pi(polished.q)
            p, r = pose_error(fk(model, q), T)
        if p > IK_TOLERANCE_M or r > IK_TOLERANCE_RAD:
            continue
        b = branch_of(model, q)
        if any(
            b == b_old and np.max(np.abs(wrap_to_pi(q - q_old))) < _DEDUP_RAD
            for q_old, b_old in zip(qs, branches, strict=True)
        ):
            continue
        qs.append(q)
        branches.append(b)
    return IKSolutions(
        q=np.array(qs, dtype=float).reshape(-1, 6), branch=np.array(branches, dtype=np.int64)
    )


def _limits(
    model: URModel, q_min: ArrayLike | None, q_max: ArrayLike | None
) -> tuple[Array, Array]:
    lo = np.asarray(model.q_min if q_min is None else q_min, dtype=float).reshape(6)
    hi = np.asarray(model.q_max if q_max is None else q_max, dtype=float).reshape(6)
    return lo, hi


def _copies(value: float, lo: float, hi: float, slack: float = 1e-12) -> list[float]:
    """``value + 2 pi k`` inside ``[lo, hi]``; for an unbounded joint only one copy.

    The one copy of an unbounded joint is ``value`` itself when it is inside,
    else the copy nearest the finite limit.
    """
    two_pi = 2.0 * math.pi
    if not (math.isfinite(lo) and math.isfinite(hi)):
        if lo - slack <= value <= hi + slack:
            return [value]
        if math.isfinite(lo):
            return [value + two_pi * math.ceil((lo - slack - value) / two_pi)]
        return [value + two_pi * math.floor((hi + slack - value) / two_pi)]
    k_lo = math.ceil((lo - slack - value) / two_pi)
    k_hi = math.floor((hi + slack - value) / two_pi)
    return [value + two_pi * k for k in range(k_lo, k_hi + 1)]


def ik_all(
    model: URModel,
    T_base_flange: ArrayLike,
    q_min: ArrayLike | None = None,
    q_max: ArrayLike | None = None,
) -> IKSolutions:
    """Every solution of a flange pose inside the joint limits, with ±2π copies.

    The analytic solutions of :func:`ik_analytic` plus, for every joint, each
    copy ``q_j + 2 pi k`` inside ``[q_min_j, q_max_j]`` (all combinations). A
    joint without a finite limit on both sides gets only its principal value.
    Limits default to the model's [rad].
    """
    lo, hi = _limits(model, q_min, q_max)
    base = ik_analytic(model, T_base_flange)
    qs: list[tuple[float, ...]] = []
    branches: list[int] = []
    for q, b in zip(base.q, base.branch, strict=True):
        options = [_copies(float(q[j]), lo[j], hi[j]) for j in range(6)]
        for combo in itertools.product(*options):
            qs.append(combo)
            branches.append(int(b))
    return IKSolutions(
        q=np.array(qs, dtype=float).reshape(-1, 6), branch=np.array(branches, dtype=np.int64)
    )


def ik_nearest(
    model: URModel,
    T_base_flange: ArrayLike,
    q_ref: ArrayLike,
    branch: int | None = None,
) -> Array | None:
    """The solution within the model's joint limits nearest ``q_ref``.

    Distance is the largest joint difference [rad]; every joint takes the
    ``2 pi`` copy nearest its reference value (unlimited joints included).

    Parameters
    ----------
    T_base_flange : (4, 4) array
        Flange pose in the base frame [m].
    q_ref : (6,) array
        Reference configuration [rad], e.g. the current joints.
    branch : int, optional
        Only consider solutions of this branch (0..7, see :func:`branch_of`).

    Returns
    -------
    ndarray (6,) or None
        ``None`` when no (allowed) solution is inside the limits.
    """
    q_ref = np.asarray(_joints(q_ref), dtype=float).reshape(6)
    lo, hi = _limits(model, None, None)
    sols = ik_analytic(model, T_base_flange, q6_ref=float(wrap_to_pi(q_ref[5])))
    best: Array | None = None
    best_dist = math.inf
    two_pi = 2.0 * math.pi
    for q, b in zip(sols.q, sols.branch, strict=True):
        if branch is not None and b != branch:
            continue
        candidate = np.full(6, math.nan)
        for j in range(6):
            if math.isfinite(lo[j]) and math.isfinite(hi[j]):
                inside = _copies(float(q[j]), lo[j], hi[j])
            else:
                near = q_ref[j] + float(wrap_to_pi(q[j] - q_ref[j]))
                options = (near - two_pi, near, near + two_pi)
                inside = [v for v in options if lo[j] - 1e-12 <= v <= hi[j] + 1e-12]
            if not inside:
                break
            candidate[j] = min(inside, key=lambda v, r=q_ref[j]: abs(v - r))
        if np.any(np.isnan(candidate)):
            continue
        dist = float(np.max(np.abs(candidate - q_ref)))
        if dist < best_dist:
            best, best_dist = candidate, dist
    return best


# ---------------------------------------------------------------------- timing


def joint_travel_time_s(
    model: URModel,
    q_from: ArrayLike,
    q_to: ArrayLike,
    speed_scale: float = 1.0,
    accel_rad_s2: float = 1.4,
) -> float:
    """Duration [s] of a synchronised joint move (UR ``moveJ`` style).

    Each joint ``j`` follows a trapezoidal profile with top speed
    ``speed_scale * qd_max[j]`` and acceleration ``accel_rad_s2``; the move takes
    as long as the slowest joint, the others being slowed to finish with it.
    A joint too short to reach top speed takes ``2 sqrt(D / a)``, otherwise
    ``D / v + v / a``.
    """
    if speed_scale <= 0.0 or accel_rad_s2 <= 0.0:
        raise ValueError("speed_scale and accel_rad_s2 must be positive")
    dist = np.abs(_joints(q_to) - _joints(q_from)).reshape(6)
    v = speed_scale * np.asarray(model.qd_max, dtype=float)
    a = accel_rad_s2
    t = np.where(dist >= v * v / a, dist / v + v / a, 2.0 * np.sqrt(dist / a))
    return float(np.max(t))


# ------------------------------------------------------------ model agreement


def model_deviation(model: URModel, other: URModel, q: ArrayLike) -> tuple[float, float]:
    """Largest flange difference between two models' FK over configurations ``q``.

    Parameters
    ----------
    model, other : URModel
    q : array-like (N, 6) or (6,)
        Joint configurations [rad].

    Returns
    -------
    (position_m, rotation_rad)
        The largest flange position difference [m] and rotation angle between
        the flange frames [rad] over ``q``.
    """
    Q = np.asarray(_joints(q), dtype=float).reshape(-1, 6)
    Ta, Tb = fk(model, Q), fk(other, Q)
    errs = [pose_error(a, b) for a, b in zip(Ta, Tb, strict=True)]
    return max(e[0] for e in errs), max(e[1] for e in errs)


SAME_ARM_MAX_M = 0.02
"""How far calibrated kinematics may place the flange from the nominal model's (at
any of a few test configurations) and still be taken for that arm's."""

_SAME_ARM_Q = (
    (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0),
    (0.5, -1.0, 1.0, -0.5, 1.2, 0.3),
    (-1.2, -2.0, -1.5, 1.0, -0.7, 2.0),
    (2.5, -0.3, 0.4, -2.0, 0.2, -1.0),
)


def check_same_arm(model: URModel, nominal: URModel, max_m: float = SAME_ARM_MAX_M) -> float:
    """Check that calibrated kinematics ``model`` are the arm ``nominal``'s.

    A factory calibration moves the flange by millimetres; kinematics that move
    it by centimetres are another model's (a wrong ``robot.model``) or garbage.

    Returns
    -------
    float
        The largest flange position difference [m] at the test configurations.

    Raises
    ------
    ValueError
        When it exceeds ``max_m``; the message gives the figure.
    """
    worst, _ = model_deviation(model, nominal, np.array(_SAME_ARM_Q))
    if worst > max_m:
        raise ValueError(
            f"the kinematics place the flange {worst * 1e3:.0f} mm from the nominal "
            f"{nominal.name}'s: they are not a {nominal.name}'s"
        )
    return worst
