"""Estimate the arm's kinematic error together with the two hand-eye transforms.

Model
-----
Sample ``i`` has encoder angles ``q_i`` and the pose the controller reported,
``F_i`` (its own kinematics at ``q_i``). The physical flange pose is::

    F_i @ inv(fk(q_i)) @ fk(q_i; theta) @ exp(n_i)

with ``fk(q; theta)`` the physical arm of :mod:`solver.kinematic_model`
(``theta`` its parameters; ``fk(q; 0)`` the controller's model) and ``n_i`` a
random flange-frame twist per sample. So the robot's pose error has a
systematic part, ``theta`` (the same arm at every pose), and a random part
``n_i`` (repeatability), exactly the split :mod:`solver.refine` makes with
``theta`` left out. The corners are seen at
``project(inv(X) @ mount(physical flange) @ Y @ p)``.

Residuals, all whitened: every corner coordinate by ``sigma_px``; ``n_i`` by
``sigma_robot_rot_rad`` and ``sigma_robot_trans_m`` (priors ``n_i = 0``);
every estimated parameter by its prior sigma (:func:`solver.kinematic_model.default_priors`).
They are minimised by damped Gauss-Newton; the three scales are re-estimated
by variance components (``sigma_g^2 <- sigma_g^2 * Omega_g / r_g`` with the
redundancy ``r_g`` from the leverages), as :mod:`solver.refine` does.

Identifiability: the parameters are taken in a stated order (joint offsets,
compliance, links 1-5, flange) against the corner Jacobian with ``X`` and
``Y`` free (robot poses exact); a parameter whose column is, to
:data:`COLLINEAR_TOL` of its length, a combination of the transforms' and the
earlier kept parameters' columns cannot be told from them by any data of this
kind and is held at zero, with that reason; a parameter that does not change
the image at all (the gravity torque about joint 1) likewise. Weakly measured
parameters are estimated under their priors (:data:`WEAK_BELOW`).

Choice (``auto``): the likelihood-ratio statistic of the fit with the free
parameters against the fit with them held at zero, both under the noise
scales estimated with the model, is chi-square with as many degrees of
freedom as free parameters when the arm is the controller's; the model is
used when its p-value is below :data:`KINEMATICS_TEST_LEVEL`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.stats import chi2

from solver.kinematic_model import (
    N_PARAMS,
    ArmGeometry,
    KinematicPriors,
    default_priors,
    fk,
    gravity_torques,
    parameter_names,
)
from solver.problem import CalibrationError, Intrinsics, Setup
from solver.refine import _inv_many, se3_exp_many
from solver.transforms import Array, invert_transform, se3_exp, se3_log

COLLINEAR_TOL = 1e-3
"""A parameter is held when less than this share of its column's length is
not a combination of the transforms' and earlier parameters' columns."""

WEAK_BELOW = 0.0
"""A parameter is also held when the data's whitened information on it (after
the transforms and earlier parameters) is below this (1: the data measure it
no better than its prior); 0: weakly measured parameters are estimated under
their priors."""

KINEMATICS_TEST_LEVEL = 1e-3
"""False-alarm rate of the test that the arm is not the controller's model."""

JOINTS_TOL_M = 0.01
JOINTS_TOL_RAD = np.radians(1.0)
"""Joints whose controller pose is further than this from the reported pose
contradict it (a wrong arm model, a TCP offset left in, degrees)."""


@dataclass
class KinematicProblem:
    """What the kinematic fit needs.

    Attributes
    ----------
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    arm : the controller's kinematics (and the payload for gravity).
    joints : (n, 6) encoder angles [rad].
    T_base_flange : (n, 4, 4) reported flange poses [m].
    points_target_m : per sample (k_i, 3) target points [m].
    corners_px : per sample (k_i, 2) detected corners [px].
    intrinsics : camera model (held fixed).
    X0, Y0 : start ``T_cammount_camera``, ``T_tgtmount_target`` (4x4, m).
    priors : prior sigma of every parameter.
    mask : (N_PARAMS,) True where the parameter may be estimated.
    sigma_px, sigma_robot_rot_rad, sigma_robot_trans_m : start noise scales.
    indices : dataset index of each sample (for messages).
    """

    setup: Setup
    arm: ArmGeometry
    joints: Array
    T_base_flange: Array
    points_target_m: list[Array]
    corners_px: list[Array]
    intrinsics: Intrinsics
    X0: Array
    Y0: Array
    priors: KinematicPriors | None = None
    mask: Array | None = None
    sigma_px: float = 0.2
    sigma_robot_rot_rad: float = 1e-4
    sigma_robot_trans_m: float = 1e-4
    indices: list[int] = field(default_factory=list)


@dataclass
class HeldParameter:
    """A parameter held at zero and why."""

    name: str
    reason: str


@dataclass
class KinematicResult:
    """The physical arm and the transforms in its frame.

    Attributes
    ----------
    X, Y : (4, 4) ``T_cammount_camera``, ``T_tgtmount_target`` for the physical arm [m].
    theta : (N_PARAMS,) parameters (held ones 0).
    sigma : (N_PARAMS,) their 1-sigma (0 where held).
    names : parameter names.
    free : indices of the estimated parameters.
    held : held parameters with reasons.
    covariance : covariance of ``[xi_X, xi_Y, theta_free]`` (twists ``[omega, v]``).
    correlations : correlation matrix of ``theta_free``.
    sigma_px, sigma_robot_rot_rad, sigma_robot_trans_m : estimated noise scales.
    statistic, dof, p_value : likelihood-ratio test against ``theta = 0``.
    cost : the fit's whitened sum of squares (corners, per-sample twists and
        parameter priors) under the returned noise scales: twice the negative
        log-likelihood up to a constant, for comparing fits at common scales.
    used : whether the model is used (``on``, or ``auto`` and the test says so).
    reason : why it is or is not used.
    """

    X: Array
    Y: Array
    theta: Array
    sigma: Array
    names: tuple[str, ...]
    free: list[int]
    held: list[HeldParameter]
    covariance: Array
    correlations: Array
    sigma_px: float
    sigma_robot_rot_rad: float
    sigma_robot_trans_m: float
    statistic: float = 0.0
    dof: int = 0
    p_value: float = 1.0
    cost: float = 0.0
    used: bool = False
    reason: str = ""


def check_joints(arm: ArmGeometry, joints: Array, T_base_flange: Array,
                 indices: list[int]) -> None:
    """Raise :class:`CalibrationError` naming the first sample whose joints contradict its pose.

    The controller's kinematics at the joints must give the reported flange
    pose to within :data:`JOINTS_TOL_M` / :data:`JOINTS_TOL_RAD`.
    """
    F = fk(arm, joints)
    for k, (Fi, Ri) in enumerate(zip(F, T_base_flange, strict=True)):
        d = se3_log(invert_transform(Fi) @ np.asarray(Ri, dtype=float))
        dt, dr = float(np.linalg.norm(Fi[:3, 3] - Ri[:3, 3])), float(np.linalg.norm(d[:3]))
        if dt > JOINTS_TOL_M or dr > JOINTS_TOL_RAD:
            idx = indices[k] if indices else k
            raise CalibrationError(
                f"samples[{idx}].joints: the {arm.name} kinematics at these joints put the "
                f"flange {1000 * dt:.1f} mm and {np.degrees(dr):.2f} deg from the reported "
                "pose: a different arm model, a TCP offset left in the pose, or joints in "
                "degrees?")


class _Chain:
    """The residual function of the kinematic fit over its parameter vector."""

    def __init__(self, prob: KinematicProblem, free: list[int], sigma_prior: Array):
        self.p = prob
        self.free = list(free)
        self.sp = np.asarray(sigma_prior, dtype=float)[self.free]
        self.n = len(prob.joints)
        self.q = np.asarray(prob.joints, dtype=float)
        F_ctrl = fk(prob.arm, self.q)
        self.corr = np.einsum("nij,njk->nik", np.asarray(prob.T_base_flange, dtype=float),
                              np.array([invert_transform(F) for F in F_ctrl]))
        self.pts_all = np.concatenate([np.c_[np.asarray(P, float), np.ones(len(P))]
                                       for P in prob.points_target_m])
        self.sample_of = np.concatenate([np.full(len(P), i)
                                         for i, P in enumerate(prob.points_target_m)])
        self.tau = gravity_torques(prob.arm, self.q)
        self.uv = np.concatenate([np.asarray(u, float).reshape(-1, 2)
                                  for u in prob.corners_px]).ravel()
        self.counts = [len(P) for P in prob.points_target_m]
        self.n_corner_rows = 2 * sum(self.counts)
        self.k = len(self.free)
        self.dim = 12 + self.k + 6 * self.n

    def theta(self, x: Array) -> Array:
        th = np.zeros(N_PARAMS)
        th[self.free] = self.sp * x[12:12 + self.k]
        return th

    def state(self, x: Array, sig: dict[str, float]) -> tuple[Array, Array, Array, Array]:
        X = self.p.X0 @ se3_exp(x[:6])
        Y = self.p.Y0 @ se3_exp(x[6:12])
        u = x[12 + self.k:].reshape(self.n, 6)
        n = np.c_[sig["rot"] * u[:, :3], sig["trans"] * u[:, 3:]]
        return X, Y, self.theta(x), n

    def arm_flanges(self, theta: Array) -> Array:
        """Physical flange poses before the random twists (n, 4, 4)."""
        return self.corr @ fk(self.p.arm, self.q, theta, torques=self.tau)

    def project(self, X: Array, Y: Array, F: Array, sig: dict[str, float]) -> Array:
        M = F if self.p.setup == "eye_to_hand" else _inv_many(F)
        C = np.einsum("ij,njk,kl->nil", invert_transform(X), M, Y)
        P = np.einsum("nij,nj->ni", C[self.sample_of, :3, :], self.pts_all)
        intr = self.p.intrinsics
        z3 = np.zeros(3)
        if intr.model == "fisheye":
            img, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), z3, z3, intr.K,
                                               intr.dist[:4].copy())
        else:
            img, _ = cv2.projectPoints(P, z3, z3, intr.K, intr.dist)
        return (img.reshape(-1) - self.uv) / sig["px"]

    def residuals(self, x: Array, sig: dict[str, float], F_arm: Array | None = None) -> Array:
        X, Y, theta, n = self.state(x, sig)
        if F_arm is None:
            F_arm = self.arm_flanges(theta)
        r_px = self.project(X, Y, F_arm @ se3_exp_many(n), sig)
        return np.concatenate([r_px, x[12 + self.k:], x[12:12 + self.k]])

    def jacobian(self, x: Array, sig: dict[str, float], r0: Array) -> Array:
        """Forward-difference Jacobian; the per-sample twists are perturbed together
        (each touches only its own sample's rows), the arm's poses computed once
        for all but the kinematic columns."""
        J = np.zeros((len(r0), self.dim))
        F_arm = self.arm_flanges(self.theta(x))
        h_glob = np.r_[np.full(12, 1e-7), np.full(self.k, 1e-4)]
        for j in range(12 + self.k):
            xp = x.copy()
            xp[j] += h_glob[j]
            J[:, j] = (self.residuals(xp, sig, F_arm if j < 12 else None) - r0) / h_glob[j]
        h = 1e-4
        starts = np.r_[0, np.cumsum(self.counts)] * 2
        base = 12 + self.k
        for c in range(6):
            xp = x.copy()
            xp[base + c::6] += h
            d = (self.residuals(xp, sig, F_arm) - r0) / h
            for i in range(self.n):
                col = base + 6 * i + c
                J[starts[i]:starts[i + 1], col] = d[starts[i]:starts[i + 1]]
                J[self.n_corner_rows + 6 * i + c, col] = 1.0
        return J

    def groups(self) -> dict[str, np.ndarray]:
        m = self.n_corner_rows
        idx = np.arange(6 * self.n).reshape(self.n, 6) + m
        return {"px": np.arange(m), "rot": idx[:, :3].ravel(), "trans": idx[:, 3:].ravel()}


def _gauss_newton(ch: _Chain, x: Array, sig: dict[str, float], max_iter: int = 15
                  ) -> tuple[Array, Array, Array]:
    lam = 1e-6
    r = ch.residuals(x, sig)
    cost = float(r @ r)
    J = ch.jacobian(x, sig, r)
    for _ in range(max_iter):
        A = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(10):
            step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            xn = x + step
            rn = ch.residuals(xn, sig)
            cn = float(rn @ rn)
            if cn < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        small = cost - cn < 1e-7 * max(cost, 1.0)
        x, r, cost = xn, rn, cn
        lam = max(lam * 0.1, 1e-9)
        J = ch.jacobian(x, sig, r)
        if small:
            break
    return x, r, J


def _fit(ch: _Chain, sig: dict[str, float], estimate_noise: bool, x0: Array | None = None
         ) -> tuple[Array, Array, Array, dict[str, float]]:
    x = np.zeros(ch.dim) if x0 is None else x0.copy()
    sig = dict(sig)
    rescaled = False
    for _ in range(4 if estimate_noise else 1):
        x, r, J = _gauss_newton(ch, x, sig)
        rescaled = False
        if not estimate_noise:
            break
        h = np.einsum("ij,ij->i", J, J @ np.linalg.pinv(J.T @ J, hermitian=True))
        done = True
        old, new = dict(sig), dict(sig)
        for name, rows in ch.groups().items():
            red = float(np.sum(1.0 - h[rows]))
            if red <= 1e-6:
                continue
            factor = float(r[rows] @ r[rows]) / red
            floor = {"px": 1e-5, "rot": 1e-8, "trans": 1e-8}[name]
            new[name] = max(sig[name] * np.sqrt(factor), floor)
            if abs(factor - 1.0) > 0.05 and new[name] > floor * 1.0001:
                done = False
        if done:
            break  # converged: keep the scales this fit was made under
        sig = new
        # keep the physical state: the per-sample twists are whitened by the scales
        u = x[12 + ch.k:].reshape(ch.n, 6)
        u[:, :3] *= old["rot"] / sig["rot"]
        u[:, 3:] *= old["trans"] / sig["trans"]
        x[12 + ch.k:] = u.ravel()
        rescaled = True
    if rescaled:
        # the scales changed after the last fit: the residuals and the Jacobian returned
        # (the likelihood-ratio test's and the covariance's) must be under the scales returned
        r = ch.residuals(x, sig)
        J = ch.jacobian(x, sig, r)
    return x, r, J, sig


def identifiable(prob: KinematicProblem, sigma_prior: Array, mask: Array,
                 sigma_px: float) -> tuple[list[int], list[HeldParameter]]:
    """Which parameters the data can separate from the transforms and each other.

    Column-by-column in the order of :func:`solver.kinematic_model.parameter_names`
    against the corner Jacobian at the start (robot poses exact), each column
    scaled by the parameter's prior sigma and whitened by ``sigma_px``.
    Returns the free indices and the held ones with reasons.
    """
    everything = [j for j in range(N_PARAMS) if mask[j]]
    ch = _Chain(prob, everything, sigma_prior)
    sig = {"px": sigma_px, "rot": 1.0, "trans": 1.0}
    x = np.zeros(ch.dim)
    r0 = ch.residuals(x, sig)
    rows = slice(0, ch.n_corner_rows)
    Jfull = np.zeros((ch.n_corner_rows, 12 + ch.k))
    h = np.r_[np.full(12, 1e-7), np.full(ch.k, 1e-3)]
    for j in range(12 + ch.k):
        xp = x.copy()
        xp[j] += h[j]
        Jfull[:, j] = (ch.residuals(xp, sig)[rows] - r0[rows]) / h[j]
    return independent_parameters(Jfull[:, :12], Jfull[:, 12:], everything, mask)


def independent_parameters(J_transforms: Array, J_parameters: Array, columns: list[int],
                           mask: Array | None = None
                           ) -> tuple[list[int], list[HeldParameter]]:
    """The identifiability rule of :func:`identifiable` on given Jacobian columns.

    Parameters
    ----------
    J_transforms : (m, 12) whitened corner Jacobian of the two transforms' twists.
    J_parameters : (m, len(columns)) whitened corner Jacobian of the parameters
        ``columns`` (indices into :func:`solver.kinematic_model.parameter_names`,
        in that order), each column scaled by its prior sigma.
    mask : (N_PARAMS,) parameters that may be estimated (the others are listed
        as masked); default all.

    Returns
    -------
    The free indices and the held ones with reasons (the planner applies the
    same rule to its predicted views, :mod:`planner.kinematic_plan`).
    """
    names = parameter_names()
    mask = np.ones(N_PARAMS, bool) if mask is None else np.asarray(mask, bool)
    Q, _ = np.linalg.qr(J_transforms)
    basis = [Q]
    free: list[int] = []
    held = [HeldParameter(names[j], "not estimated (masked)")
            for j in range(N_PARAMS) if not mask[j]]
    for col, j in enumerate(columns):
        v = J_parameters[:, col]
        norm = float(np.linalg.norm(v))
        if norm < 1e-12:
            held.append(HeldParameter(names[j], "does not change what the camera sees"))
            continue
        B = np.hstack(basis)
        res = v - B @ (B.T @ v)
        rn = float(np.linalg.norm(res))
        if rn < COLLINEAR_TOL * norm:
            QX = basis[0]
            alone = float(np.linalg.norm(v - QX @ (QX.T @ v)))
            what = ("a change of the two transforms" if alone < COLLINEAR_TOL * norm
                    else "the transforms and the other parameters")
            held.append(HeldParameter(names[j], f"indistinguishable from {what}"))
            continue
        if rn < WEAK_BELOW:
            held.append(HeldParameter(
                names[j], f"the data measure it to {1.0 / rn:.1f}x its prior sigma only"))
            continue
        free.append(j)
        basis.append((res / rn)[:, None])
    order = {n: i for i, n in enumerate(names)}
    held.sort(key=lambda hp: order[hp.name])
    return free, held


def fit_kinematics(prob: KinematicProblem, mode: str = "auto",
                   noise: dict[str, float] | None = None) -> KinematicResult:
    """Estimate the kinematic parameters with ``X`` and ``Y`` (see the module docstring).

    Parameters
    ----------
    prob : the problem (joints, reported poses, corners, start transforms, priors, mask).
    mode : ``"on"`` uses the estimate whatever the test says; ``"auto"`` only
        when the likelihood-ratio test rejects the controller's kinematics.
    noise : noise scales ``{"px", "rot", "trans"}`` [px, rad, m] to hold instead of
        estimating them from ``prob``'s start values (to compare two fits'
        ``cost`` under one noise model).

    Returns
    -------
    KinematicResult; with the model not used, ``X``, ``Y`` are still the fit's.
    """
    priors = prob.priors or default_priors(prob.arm)
    mask = np.ones(N_PARAMS, bool) if prob.mask is None else np.asarray(prob.mask, bool)
    sp = np.asarray(priors.sigma, dtype=float)
    free, held = identifiable(prob, sp, mask, prob.sigma_px)
    sig0 = dict(noise) if noise is not None else {
        "px": prob.sigma_px, "rot": prob.sigma_robot_rot_rad, "trans": prob.sigma_robot_trans_m}
    ch = _Chain(prob, free, sp)
    x, r, J, sig = _fit(ch, sig0, estimate_noise=noise is None)
    k = len(free)
    data_rows = slice(0, len(r) - k)
    cost_on = float(r[data_rows] @ r[data_rows])
    off = _Chain(prob, [], sp)
    x_off0 = np.r_[x[:12], x[12 + k:]]
    _, r_off, _, _ = _fit(off, sig, estimate_noise=False, x0=x_off0)
    cost_off = float(r_off @ r_off)
    statistic = max(cost_off - cost_on, 0.0)
    p = float(chi2.sf(statistic, k)) if k > 0 else 1.0
    A = J.T @ J
    try:
        cov_all = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        cov_all = np.linalg.pinv(A)
    g = 12 + k
    cov = cov_all[:g, :g].copy()
    scale = np.r_[np.ones(12), ch.sp]
    cov = cov * np.outer(scale, scale)
    X, Y, theta, _ = ch.state(x, sig)
    sigma = np.zeros(N_PARAMS)
    sigma[free] = np.sqrt(np.clip(np.diag(cov)[12:], 0.0, None))
    sd = np.sqrt(np.clip(np.diag(cov)[12:], 1e-300, None))
    corr = cov[12:, 12:] / np.outer(sd, sd) if k else np.zeros((0, 0))
    if mode == "on":
        used, reason = k > 0, ("kinematics: on" if k else "no parameter is identifiable")
    else:
        used = k > 0 and p < KINEMATICS_TEST_LEVEL
        reason = (f"likelihood ratio {statistic:.1f} on {k} parameters, p = {p:.2g} "
                  f"({'<' if used else '>='} {KINEMATICS_TEST_LEVEL:g}): "
                  + ("the arm differs from the controller's kinematics" if used
                     else "the controller's kinematics explain the data; model held at zero"))
    return KinematicResult(
        X=X, Y=Y, theta=theta, sigma=sigma, names=parameter_names(), free=free, held=held,
        covariance=cov, correlations=corr, sigma_px=sig["px"],
        sigma_robot_rot_rad=sig["rot"], sigma_robot_trans_m=sig["trans"],
        statistic=statistic, dof=k, p_value=p, cost=float(r @ r), used=used, reason=reason,
    )
