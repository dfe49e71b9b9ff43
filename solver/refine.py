"""Maximum-likelihood refinement of ``X``, ``Y`` from image corners and robot poses.

Model
-----
For sample ``i`` the robot reports ``F_i`` (``T_base_flange``); the true flange
pose is ``F_i @ se3_exp(d_i)`` with a small flange-frame twist ``d_i``
(rotation [rad], translation [m]). With ``X = X0 @ se3_exp(xi_X)`` and
``Y = Y0 @ se3_exp(xi_Y)`` the target point ``p`` is seen at::

    u = project(inv(X) @ mount_motion(setup, F_i @ se3_exp(d_i)) @ Y @ p)

Observations and their noise scales (standard deviations):

- every corner coordinate, ``sigma_px`` [px];
- the prior ``d_i = 0`` on the rotation part, ``sigma_robot_rot_rad``, and on the
  translation part, ``sigma_robot_trans_m`` — the robot's reported pose error;
- with ``refine_intrinsics``, a loose prior holding the intrinsics near their
  start values (:func:`intrinsics_prior_sigma`).

All residuals are whitened by their scale and minimised, the corners under a
robust loss (on whitened residuals), the priors quadratically: damped
Gauss-Newton on the block normal equations, polished by
``scipy.optimize.least_squares`` with the analytic sparse Jacobian (see
:func:`refine`). The three scales are estimated from the data by variance
component estimation (Förstner): after each solve, for each group ``g`` the
weighted square sum ``Ω_g`` is compared with its redundancy
``r_g = Σ (1 - h_jj)`` (``h`` the leverages of the group's rows) and the group
is rescaled by ``Ω_g / r_g``; solve and rescale repeat until the factors are
1. With ``model_robot_noise=False`` the corrections are left out (robot poses
taken as exact) and only ``sigma_px`` is estimated.

The normal matrix is kept in block form (global parameters ``X``, ``Y`` and
optionally the intrinsics; one 6x6 block per sample), and the marginal
covariance of the global parameters is the inverse of its Schur complement.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from solver.problem import Intrinsics, Setup
from solver.transforms import Array, invert_transform

_N_INTR_DIST = 5
_FLOORS = {"pixel": 1e-5, "robot_rot": 1e-8, "robot_trans": 1e-8, "sys_rot": 1e-9,
           "sys_trans": 1e-9}


@dataclass
class NoiseModel:
    """Standard deviations of the observations.

    Attributes
    ----------
    sigma_px : each corner coordinate [px].
    sigma_robot_rot_rad : each axis of the reported flange orientation [rad].
    sigma_robot_trans_m : each axis of the reported flange position [m].
    """

    sigma_px: float = 0.5
    sigma_robot_rot_rad: float = 2e-4
    sigma_robot_trans_m: float = 2e-4
    sigma_systematic_rot_rad: float = 2e-4
    sigma_systematic_trans_m: float = 2e-4

    def as_groups(self) -> dict[str, float]:
        return {
            "pixel": self.sigma_px,
            "robot_rot": self.sigma_robot_rot_rad,
            "robot_trans": self.sigma_robot_trans_m,
            "sys_rot": self.sigma_systematic_rot_rad,
            "sys_trans": self.sigma_systematic_trans_m,
        }

    @classmethod
    def from_groups(cls, g: dict[str, float]) -> NoiseModel:
        return cls(g["pixel"], g["robot_rot"], g["robot_trans"],
                   g.get("sys_rot", 2e-4), g.get("sys_trans", 2e-4))


@dataclass
class RefineResult:
    """Refined unknowns with their covariance and the estimated noise.

    Attributes
    ----------
    X, Y : (4, 4) refined ``T_cammount_camera`` and ``T_tgtmount_target`` [m].
    intrinsics : the intrinsics used (refined when asked).
    corrections : (n, 6) flange twists ``d_i`` [rad, m] (zeros when the robot
        is taken as exact); true flange pose = reported ``@ se3_exp(d_i)``;
        the random and the systematic part together.
    noise : estimated (or given) noise scales.
    covariance : (12 [+9], 12 [+9]) covariance of ``[xi_X, xi_Y (, intrinsics)]``,
        right-perturbation twists ``[omega, v]`` of ``X`` and ``Y`` (rad, m),
        scaled by ``variance_factor``.
    variance_factor : a-posteriori variance factor (weighted square sum over
        redundancy); ≈ 1 when the noise scales fit the data.
    redundancy : redundancy of each observation group.
    dof : residual rows less unknowns (the divisor of ``variance_factor``).
    nfev : residual evaluations over all solves.
    vce_iterations : solve-and-rescale rounds.
    systematic : (n, 6) the systematic part of ``corrections`` (the field of
        ``systematic_basis``; zeros without one).
    systematic_coefficients : (k,) its coefficients.
    """

    X: Array
    Y: Array
    intrinsics: Intrinsics
    corrections: Array
    noise: NoiseModel
    covariance: Array
    variance_factor: float
    redundancy: dict[str, float] = field(default_factory=dict)
    dof: int = 1
    nfev: int = 0
    vce_iterations: int = 0
    systematic: Array | None = None
    systematic_coefficients: Array | None = None


def se3_exp_many(xi: Array) -> Array:
    """``se3_exp`` of each row of ``xi`` (n, 6) → (n, 4, 4)."""
    xi = np.asarray(xi, dtype=float).reshape(-1, 6)
    w, v = xi[:, :3], xi[:, 3:]
    th = np.linalg.norm(w, axis=1)
    W = np.zeros((len(xi), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    small = th < 1e-6
    ts = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ts - np.sin(ts)) / ts**3)
    J = np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W)
    T = np.zeros((len(xi), 4, 4))
    T[:, :3, :3] = Rotation.from_rotvec(w).as_matrix()
    T[:, :3, 3] = np.einsum("nij,nj->ni", J, v)
    T[:, 3, 3] = 1.0
    return T


def _inv_many(T: Array) -> Array:
    R = np.transpose(T[:, :3, :3], (0, 2, 1))
    out = np.zeros_like(T)
    out[:, :3, :3] = R
    out[:, :3, 3] = -np.einsum("nij,nj->ni", R, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


#: The intrinsics of a pinhole camera with OpenCV's plumb_bob distortion, in the order
#: the joint refinement holds them (:func:`intrinsics_names`).
INTRINSICS_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def intrinsics_names(intrinsics: Intrinsics) -> tuple[str, ...]:
    """Names of the intrinsics the solver refines jointly, in its order
    (:func:`_intrinsics_vector`, :func:`intrinsics_prior_sigma`): ``fx, fy, cx, cy`` and
    ``k1, k2, p1, p2, k3`` (plumb_bob, rational_polynomial: the first five
    coefficients) or ``k1 .. k4`` (fisheye)."""
    if intrinsics.model == "fisheye":
        return INTRINSICS_NAMES[:4] + ("k1", "k2", "k3", "k4")
    return INTRINSICS_NAMES


def _intrinsics_vector(intr: Intrinsics) -> Array:
    d = np.zeros(_N_INTR_DIST if intr.model != "fisheye" else 4)
    m = min(len(d), len(intr.dist))
    d[:m] = intr.dist[:m]
    K = intr.K
    return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], d])


def _intrinsics_from_vector(base: Intrinsics, vec: Array) -> Intrinsics:
    K = base.K.copy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = vec[:4]
    dist = base.dist.copy()
    nd = len(vec) - 4
    if len(dist) < nd:
        dist = np.concatenate([dist, np.zeros(nd - len(dist))])
    dist[:nd] = vec[4:]
    return Intrinsics(K=K, dist=dist, width=base.width, height=base.height, model=base.model)


def intrinsics_prior_sigma(intr: Intrinsics) -> Array:
    """Prior standard deviations of ``[fx, fy, cx, cy, dist...]`` when refining them.

    Focal lengths 2 % of their value, principal point 2 % of the image size,
    radial terms 0.1, tangential 0.01: loose enough for factory or
    estimated intrinsics to move where the data say, tight enough to keep a
    few views of a small target from running the model away.
    """
    vec = _intrinsics_vector(intr)
    size = float(max(intr.width, intr.height))
    sig = np.empty_like(vec)
    sig[:2] = 0.02 * np.abs(vec[:2])
    sig[2:4] = 0.02 * size
    if intr.model == "fisheye":
        sig[4:] = 0.1
    else:
        sig[4:] = [0.1, 0.1, 0.01, 0.01, 0.1][: len(vec) - 4]
    return sig


def _project(P_cam: Array, intr: Intrinsics, want_jac: bool) -> tuple[Array, Array | None]:
    """Pixels (N, 2) of camera-frame points and ``[d uv/d P (N,2,3), d uv/d intr (N,2,k)]``."""
    z3 = np.zeros(3)
    if intr.model == "fisheye":
        img, jac = cv2.fisheye.projectPoints(
            P_cam.reshape(-1, 1, 3), z3, z3, intr.K, intr.dist[:4].copy()
        )
        if not want_jac:
            return img.reshape(-1, 2), None
        jac = jac.reshape(-1, 2, 15)
        return img.reshape(-1, 2), np.concatenate([jac[:, :, 11:14], jac[:, :, 0:8]], axis=2)
    img, jac = cv2.projectPoints(P_cam, z3, z3, intr.K, intr.dist)
    if not want_jac:
        return img.reshape(-1, 2), None
    jac = jac.reshape(-1, 2, jac.shape[1])
    nd = _N_INTR_DIST
    dist_jac = np.zeros((len(P_cam), 2, nd))
    m = min(nd, jac.shape[2] - 10)
    dist_jac[:, :, :m] = jac[:, :, 10 : 10 + m]
    return img.reshape(-1, 2), np.concatenate([jac[:, :, 3:6], jac[:, :, 6:10], dist_jac], axis=2)


def _cross_rows(a: Array, b: Array) -> Array:
    """Row-wise ``a_k,r × b_k`` for ``a`` (N, 2, 3) and ``b`` (N, 3)."""
    bx, by, bz = b[:, None, 0], b[:, None, 1], b[:, None, 2]
    ax, ay, az = a[:, :, 0], a[:, :, 1], a[:, :, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=2)


class _Bundle:
    """Residuals and block Jacobian of the refinement (see module docstring)."""

    def __init__(
        self,
        setup: Setup,
        T_base_flange: list[Array],
        points: list[Array],
        corners: list[Array],
        intrinsics: Intrinsics,
        X0: Array,
        Y0: Array,
        robot: bool,
        refine_intrinsics: bool,
        basis: Array | None = None,
        basis_rot: Array | None = None,
    ) -> None:
        self.setup = setup
        self.F0 = np.array([np.asarray(T, dtype=float) for T in T_base_flange])
        self.n = len(self.F0)
        self.P = np.vstack(points)
        self.obs = np.vstack(corners)
        self.sid = np.concatenate([np.full(len(p), i) for i, p in enumerate(points)])
        self.row_sid = np.repeat(self.sid, 2)
        pe = np.cumsum([len(p) for p in points])
        self.point_slices = [slice(int(a), int(z)) for a, z in zip(np.r_[0, pe[:-1]], pe,
                                                                   strict=True)]
        ends = 2 * pe
        self.row_slices = [slice(int(a), int(z)) for a, z in zip(np.r_[0, ends[:-1]], ends,
                                                                 strict=True)]
        self.intr0 = intrinsics
        self.X0, self.Y0 = np.asarray(X0, float), np.asarray(Y0, float)
        self.robot = robot
        self.k_intr = len(_intrinsics_vector(intrinsics)) if refine_intrinsics else 0
        self.basis = None if basis is None or not robot else np.asarray(basis, dtype=float)
        self.k_sys = 0 if self.basis is None else self.basis.shape[2]
        self.sys_rot = (np.zeros(self.k_sys, bool) if basis_rot is None
                        else np.asarray(basis_rot, bool))
        self.beta0 = np.zeros(self.k_sys)
        self.i_sys = 12 + self.k_intr
        self.n_glob = 12 + self.k_intr + self.k_sys
        self.n_loc = 6 if robot else 0
        self.n_params = self.n_glob + self.n_loc * self.n
        self.m_pix = 2 * len(self.P)
        self.m_pri = self.n_loc * self.n
        self.intr_ref = _intrinsics_vector(intrinsics)
        self.intr_sigma = intrinsics_prior_sigma(intrinsics)
        self.m_sys0 = self.m_pix + self.m_pri + self.k_intr
        self.m = self.m_sys0 + self.k_sys
        self._build_pattern()

    def _build_pattern(self) -> None:
        rows_pix = np.arange(self.m_pix)
        cols_g = np.arange(self.n_glob)
        r = [np.repeat(rows_pix, self.n_glob)]
        c = [np.tile(cols_g, self.m_pix)]
        if self.robot:
            r.append(np.repeat(rows_pix, 6))
            c.append((self.n_glob + 6 * self.row_sid[:, None] + np.arange(6)).ravel())
            pr = self.m_pix + np.arange(6 * self.n)
            r.append(pr)
            c.append(self.n_glob + np.arange(6 * self.n))
        if self.k_intr:
            r.append(self.m_pix + self.m_pri + np.arange(self.k_intr))
            c.append(12 + np.arange(self.k_intr))
        if self.k_sys:
            r.append(self.m_sys0 + np.arange(self.k_sys))
            c.append(self.i_sys + np.arange(self.k_sys))
        self._rows = np.concatenate(r)
        self._cols = np.concatenate(c)

    def recentre(self, p: Array) -> None:
        """Move the start values of ``X``, ``Y`` (and intrinsics) to those of ``p``."""
        X, Y, _, intr = self.state(p)
        self.X0, self.Y0, self.intr0 = X, Y, intr
        self.beta0 = self.beta(p)

    def beta(self, p: Array) -> Array:
        """Coefficients of the systematic robot-error field (start value + step)."""
        return self.beta0 + p[self.i_sys : self.n_glob]

    def systematic(self, p: Array) -> Array:
        """(n, 6) flange twists of the systematic field at every sample."""
        if not self.k_sys:
            return np.zeros((self.n, 6))
        return self.basis @ self.beta(p)

    def split(self, p: Array) -> tuple[Array, Array, Array, Array]:
        xiX, xiY = p[:6], p[6:12]
        dk = p[12 : 12 + self.k_intr]
        d = p[self.n_glob :].reshape(self.n, 6) if self.robot else np.zeros((self.n, 6))
        return xiX, xiY, d, dk

    def state(self, p: Array) -> tuple[Array, Array, Array, Intrinsics]:
        xiX, xiY, d, dk = self.split(p)
        if self.k_sys:
            d = d + self.systematic(p)
        E = se3_exp_many(np.vstack([xiX, xiY, d]) if self.robot else np.vstack([xiX, xiY]))
        X = self.X0 @ E[0]
        Y = self.Y0 @ E[1]
        F = self.F0 @ E[2:] if self.robot else self.F0.copy()
        intr = self.intr0
        if self.k_intr:
            intr = _intrinsics_from_vector(self.intr0, _intrinsics_vector(self.intr0) + dk)
        return X, Y, F, intr

    def _per_sample(self, R: Array, t: Array | None, V: Array) -> Array:
        """``R[s] @ V_k (+ t[s])`` for every point ``k`` of sample ``s`` (V: (N, 3))."""
        out = np.empty_like(V)
        for s, sl in enumerate(self.point_slices):
            out[sl] = V[sl] @ R[s].T
            if t is not None:
                out[sl] += t[s]
        return out

    def _rows_times(self, G: Array, R: Array) -> Array:
        """``G_k @ R[s]`` for the (N, 2, 3) row pairs ``G`` of every sample ``s``."""
        out = np.empty_like(G)
        for s, sl in enumerate(self.point_slices):
            out[sl] = G[sl] @ R[s]
        return out

    def evaluate(self, p: Array, sig: dict[str, float], want_jac: bool):
        """Whitened residuals (m,) and Jacobian blocks ``(Jg (m_pix, g), Jl (m_pix, 6))``."""
        X, Y, F, intr = self.state(p)
        Xi = invert_transform(X)
        M = F if self.setup == "eye_to_hand" else _inv_many(F)
        C = Xi[None] @ M @ Y[None]
        Pc = self._per_sample(C[:, :3, :3], C[:, :3, 3], self.P)
        uv, jac = _project(Pc, intr, want_jac)
        sp = sig["pixel"]
        r_pix = ((uv - self.obs) / sp).ravel()
        if self.robot:
            d = self.split(p)[2]
            r_pri = np.concatenate(
                [d[:, :3] / sig["robot_rot"], d[:, 3:] / sig["robot_trans"]], axis=1
            ).ravel()
            r = np.concatenate([r_pix, r_pri])
        else:
            r = r_pix
        if self.k_intr:
            r = np.concatenate([r, (_intrinsics_vector(intr) - self.intr_ref) / self.intr_sigma])
        if self.k_sys:
            r = np.concatenate([r, self.beta(p) / self.sys_sigma(sig)])
        if not want_jac:
            return r, None, None
        N = len(self.P)
        G = jac[:, :, :3] / sp
        Jg = np.empty((N, 2, self.n_glob))
        Jg[:, :, 0:3] = _cross_rows(G, Pc)
        Jg[:, :, 3:6] = -G
        H = self._rows_times(G, C[:, :3, :3])
        Jg[:, :, 6:9] = -_cross_rows(H, self.P)
        Jg[:, :, 9:12] = H
        if self.k_intr:
            Jg[:, :, 12 : 12 + self.k_intr] = jac[:, :, 3 : 3 + self.k_intr] / sp
        Jl = None
        if self.robot:
            Jl = np.empty((N, 2, 6))
            q = self.P @ Y[:3, :3].T + Y[:3, 3]
            if self.setup == "eye_to_hand":
                A = Xi[None] @ F
                H = self._rows_times(G, A[:, :3, :3])
                Jl[:, :, :3] = -_cross_rows(H, q)
                Jl[:, :, 3:] = H
            else:
                Finv = _inv_many(F)
                q = self._per_sample(Finv[:, :3, :3], Finv[:, :3, 3], q)
                H = G @ Xi[:3, :3]
                Jl[:, :, :3] = _cross_rows(H, q)
                Jl[:, :, 3:] = -H
            if self.k_sys:
                Jg[:, :, self.i_sys :] = np.einsum(
                    "nrj,njk->nrk", Jl, self.basis[self.sid])
            Jl = Jl.reshape(self.m_pix, 6)
        Jg = Jg.reshape(self.m_pix, self.n_glob)
        return r, Jg, Jl

    def sys_sigma(self, sig: dict[str, float]) -> Array:
        """(k_sys,) prior scale of every systematic coefficient."""
        return np.where(self.sys_rot, sig["sys_rot"], sig["sys_trans"])

    def prior_diag(self, sig: dict[str, float]) -> Array:
        per = np.r_[np.full(3, 1.0 / sig["robot_rot"]), np.full(3, 1.0 / sig["robot_trans"])]
        return np.tile(per, self.n)

    def sparse(self, Jg: Array, Jl: Array | None, sig: dict[str, float]) -> csr_matrix:
        data = [Jg.ravel()]
        if self.robot:
            data += [Jl.ravel(), self.prior_diag(sig)]
        if self.k_intr:
            data.append(1.0 / self.intr_sigma)
        if self.k_sys:
            data.append(1.0 / self.sys_sigma(sig))
        return csr_matrix(
            (np.concatenate(data), (self._rows, self._cols)), shape=(self.m, self.n_params)
        )

    def groups(self) -> dict[str, np.ndarray]:
        """Row indices of each observation group whose scale is estimated."""
        out = {"pixel": np.arange(self.m_pix)}
        if self.robot:
            pri = self.m_pix + np.arange(6 * self.n).reshape(self.n, 6)
            out["robot_rot"] = pri[:, :3].ravel()
            out["robot_trans"] = pri[:, 3:].ravel()
        if self.k_sys:
            rows = self.m_sys0 + np.arange(self.k_sys)
            out["sys_rot"] = rows[self.sys_rot]
            out["sys_trans"] = rows[~self.sys_rot]
        return out


def _rho(z: Array, loss: str) -> Array:
    """``(3, m)``: scipy's robust loss ``rho(z)`` and its first two derivatives, ``z = r^2``."""
    z = np.asarray(z, dtype=float)
    out = np.empty((3,) + z.shape)
    if loss == "linear":
        out[0], out[1], out[2] = z, 1.0, 0.0
    elif loss == "soft_l1":
        t = 1.0 + z
        out[0], out[1], out[2] = 2.0 * (np.sqrt(t) - 1.0), t**-0.5, -0.5 * t**-1.5
    elif loss == "huber":
        big = z > 1.0
        zs = np.maximum(z, 1e-300)
        sq = np.sqrt(zs)
        out[0] = np.where(big, 2.0 * sq - 1.0, z)
        out[1] = np.where(big, 1.0 / sq, 1.0)
        out[2] = np.where(big, -0.5 / (sq * zs), 0.0)
    elif loss == "cauchy":
        t = 1.0 + z
        out[0], out[1], out[2] = np.log1p(z), 1.0 / t, -1.0 / t**2
    elif loss == "arctan":
        t = 1.0 + z**2
        out[0], out[1], out[2] = np.arctan(z), 1.0 / t, -2.0 * z / t**2
    else:
        raise ValueError(
            f"unknown loss {loss!r}; expected linear, soft_l1, huber, cauchy or arctan")
    return out


def _loss_weights(r: Array, loss: str, f_scale: float) -> Array:
    """IRLS weights ``rho'(z)`` of scipy's robust losses, ``z = (r/f)^2``."""
    return _rho((np.asarray(r) / f_scale) ** 2, loss)[1]


def _row_weights(b: _Bundle, r: Array, loss: str, f_scale: float) -> Array:
    """IRLS weights of every row: the robust loss acts on the corner rows only.

    The priors (robot corrections, intrinsics) stay quadratic: a sample whose
    reported pose is far off is found by the outlier check on its reprojection
    with the reported pose, and a robust prior would only cost efficiency.
    """
    w = np.ones(len(r))
    w[: b.m_pix] = _loss_weights(r[: b.m_pix], loss, f_scale)
    return w


def _row_cost(b: _Bundle, r: Array, loss: str, f_scale: float) -> float:
    """Cost of the rows: robust on the corners, quadratic on the priors."""
    return _robust_cost(r[: b.m_pix], loss, f_scale) + 0.5 * float(np.sum(r[b.m_pix :] ** 2))


def _pixel_only_loss(b: _Bundle, loss: str):
    """A ``least_squares`` loss callable: ``loss`` on the corner rows, linear on the rest."""
    if loss == "linear":
        return "linear"

    def rho(z: Array) -> Array:
        out = _rho(z, "linear")
        out[:, : b.m_pix] = _rho(z[: b.m_pix], loss)
        return out

    return rho


def gaussian_efficiency(loss: str, f_scale: float) -> float:
    """``E[rho'(r^2/f^2) r^2]`` for ``r ~ N(0, 1)``: the weighted square sum a
    unit-variance Gaussian residual contributes on average (1 for ``linear``)."""
    x, wq = np.polynomial.hermite_e.hermegauss(60)
    return float(np.sum(wq * _loss_weights(x, loss, f_scale) * x**2) / np.sqrt(2.0 * np.pi))


@dataclass
class _Normal:
    """Weighted normal equations in block form (globals ``g``, per-sample ``l``).

    ``cov_*`` are the blocks of the inverse normal matrix (unit variance
    factor); ``lev`` the leverage of every row; ``step`` the Gauss-Newton step.
    """

    cov_gg: Array
    cov_gl: Array | None
    cov_ll: Array | None
    lev: Array
    step: Array


def _normal(b: _Bundle, r: Array, Jg: Array, Jl: Array | None, w: Array,
            sig: dict[str, float], damping: float = 0.0, want_lev: bool = True) -> _Normal:
    """Block normal equations of the IRLS-weighted problem, their inverse and step."""
    sw = np.sqrt(w)
    wp = sw[: b.m_pix, None]
    Ag = Jg * wp
    e = r[: b.m_pix] * sw[: b.m_pix]
    Ngg = Ag.T @ Ag
    gg = Ag.T @ e
    if b.k_intr:
        ri = slice(b.m_pix + b.m_pri, b.m_sys0)
        ki = np.arange(12, 12 + b.k_intr)
        wi = w[ri] / b.intr_sigma**2
        Ngg[ki, ki] += wi
        gg[ki] += w[ri] * r[ri] / b.intr_sigma
    if b.k_sys:
        rs = slice(b.m_sys0, b.m)
        ks = np.arange(b.i_sys, b.n_glob)
        ss = b.sys_sigma(sig)
        Ngg[ks, ks] += w[rs] / ss**2
        gg[ks] += w[rs] * r[rs] / ss
    if damping:
        Ngg = Ngg + damping * np.diag(np.diag(Ngg))
    if not b.robot:
        cov = np.linalg.pinv(Ngg)
        lev = np.zeros(0)
        if want_lev:
            lev = np.concatenate([np.sum((Ag @ cov) * Ag, axis=1),
                                  _global_prior_leverage(b, cov, w, sig)])
        return _Normal(cov, None, None, lev, -cov @ gg)
    Al = Jl * wp
    rp = slice(b.m_pix, b.m_pix + b.m_pri)
    pd = b.prior_diag(sig).reshape(b.n, 6) * sw[rp].reshape(b.n, 6)
    e_pri = r[rp].reshape(b.n, 6) * sw[rp].reshape(b.n, 6)
    n, g = b.n, b.n_glob
    Ngl = np.empty((n, g, 6))
    Nll = np.empty((n, 6, 6))
    gl = pd * e_pri
    for s, sl in enumerate(b.row_slices):
        Ngl[s] = Ag[sl].T @ Al[sl]
        Nll[s] = Al[sl].T @ Al[sl]
        gl[s] += Al[sl].T @ e[sl]
    Nll[:, np.arange(6), np.arange(6)] += pd**2
    if damping:
        Nll[:, np.arange(6), np.arange(6)] *= 1.0 + damping
    Nll_inv = np.linalg.inv(Nll)
    K = Ngl @ Nll_inv
    S = Ngg - np.sum(K @ np.transpose(Ngl, (0, 2, 1)), axis=0)
    cov_gg = np.linalg.pinv(S)
    cov_gl = -(cov_gg[None] @ K)
    cov_ll = Nll_inv + np.transpose(K, (0, 2, 1)) @ cov_gg[None] @ K
    step_g = -(cov_gg @ gg + np.sum(cov_gl @ gl[:, :, None], axis=0)[:, 0])
    rhs_l = gl + (np.transpose(Ngl, (0, 2, 1)) @ step_g)
    step_l = -(Nll_inv @ rhs_l[:, :, None])[:, :, 0]
    if not want_lev:
        lev = np.zeros(0)
    else:
        lev = np.empty(b.m)
        lev[rp] = (np.diagonal(cov_ll, axis1=1, axis2=2) * pd**2).ravel()
        lev[b.m_pix + b.m_pri :] = _global_prior_leverage(b, cov_gg, w, sig)
        AgC = Ag @ cov_gg
        for s, sl in enumerate(b.row_slices):
            a, l_ = Ag[sl], Al[sl]
            lev[sl] = np.sum(AgC[sl] * a, axis=1) + np.sum(
                (2.0 * (a @ cov_gl[s]) + l_ @ cov_ll[s]) * l_, axis=1
            )
    return _Normal(cov_gg, cov_gl, cov_ll, lev, np.concatenate([step_g, step_l.ravel()]))


def _global_prior_leverage(b: _Bundle, cov_gg: Array, w: Array,
                           sig: dict[str, float]) -> Array:
    """Leverages of the rows of the priors on global parameters: the
    intrinsics, then the systematic robot-error coefficients."""
    d = np.diag(cov_gg)
    ki = np.arange(12, 12 + b.k_intr)
    ks = np.arange(b.i_sys, b.n_glob)
    lev_i = (d[ki] * w[b.m_pix + b.m_pri : b.m_sys0] / b.intr_sigma**2 if b.k_intr
             else np.zeros(0))
    lev_s = d[ks] * w[b.m_sys0 :] / b.sys_sigma(sig) ** 2 if b.k_sys else np.zeros(0)
    return np.concatenate([lev_i, lev_s])


def _robust_cost(r: Array, loss: str, f_scale: float) -> float:
    return float(0.5 * f_scale**2 * np.sum(_rho((r / f_scale) ** 2, loss)[0]))


def _scipy_solve(b: _Bundle, p: Array, sig: dict[str, float], loss: str, f_scale: float,
                 max_nfev: int) -> tuple[Array, int]:
    """``least_squares`` (trf, robust loss, analytic sparse Jacobian) from ``p``."""
    cache: dict[str, object] = {}

    def fun(x):
        r, Jg, Jl = b.evaluate(x, sig, True)
        cache["x"], cache["J"] = x.copy(), b.sparse(Jg, Jl, sig)
        return r

    def jac(x):
        if "x" not in cache or not np.array_equal(cache["x"], x):
            fun(x)
        return cache["J"]

    sol = least_squares(fun, p, jac=jac, method="trf", loss=_pixel_only_loss(b, loss),
                        f_scale=f_scale,
                        x_scale="jac", tr_solver="lsmr", max_nfev=max_nfev)
    return sol.x, int(sol.nfev)


def _gauss_newton(b: _Bundle, p: Array, sig: dict[str, float], loss: str, f_scale: float,
                  iterations: int) -> tuple[Array, int]:
    """A few damped IRLS Gauss-Newton steps (block Schur solve); never raises the cost."""
    r, Jg, Jl = b.evaluate(p, sig, True)
    cost = _row_cost(b, r, loss, f_scale)
    nfev = 1
    lam = 1e-6
    for _ in range(iterations):
        w = _row_weights(b, r, loss, f_scale)
        step = _normal(b, r, Jg, Jl, w, sig, damping=lam, want_lev=False).step
        while True:
            q = p + step
            r_new = b.evaluate(q, sig, False)[0]
            nfev += 1
            c_new = _row_cost(b, r_new, loss, f_scale)
            if c_new <= cost or lam > 1e3:
                break
            lam *= 10.0
            step = _normal(b, r, Jg, Jl, w, sig, damping=lam, want_lev=False).step
        if c_new > cost:
            break
        converged = cost - c_new < 1e-9 * max(cost, 1e-30)
        p, cost = q, c_new
        lam = max(lam / 10.0, 1e-9)
        r, Jg, Jl = b.evaluate(p, sig, True)
        nfev += 1
        if converged:
            break
    return p, nfev


def _vce_update(name: str, sigma: float, factor: float,
                history: dict[str, tuple[float, float]], floor: float) -> float:
    """New scale of a group from its variance factor (secant-accelerated fixed point).

    The plain update ``sigma^2 *= factor`` converges slowly when a group's
    redundancy depends strongly on its own scale (robot priors); the slope of
    ``log factor`` against ``log sigma^2`` from the previous round gives a
    secant step towards ``factor = 1``.
    """
    lf = float(np.log(np.clip(factor, 1e-4, 1e4)))
    ls = 2.0 * float(np.log(sigma))
    step = lf
    if name in history:
        ls0, lf0 = history[name]
        if abs(ls - ls0) > 1e-9:
            slope = (lf - lf0) / (ls - ls0)
            if -5.0 < slope < -0.05:
                step = -lf / slope
    history[name] = (ls, lf)
    step = float(np.clip(step, -4.6, 4.6))
    return max(float(np.exp(0.5 * (ls + step))), floor)


def refine(
    setup: Setup,
    T_base_flange: list[Array],
    points_target_m: list[Array],
    corners_px: list[Array],
    intrinsics: Intrinsics,
    X0: Array,
    Y0: Array,
    *,
    model_robot_noise: bool = True,
    refine_intrinsics: bool = False,
    loss: str = "soft_l1",
    f_scale: float = 3.0,
    noise: NoiseModel | None = None,
    estimate_noise: bool = True,
    max_vce_iterations: int = 30,
    vce_tol: float = 0.01,
    max_nfev: int = 200,
    iterate: bool = True,
    polish: bool = True,
    max_iterations: int = 30,
    systematic_basis: Array | None = None,
    systematic_rot: Array | None = None,
    robot_trans_floor_m: float = 0.0,
) -> RefineResult:
    """Refine ``X``, ``Y`` (and optionally the intrinsics) from corners and robot poses.

    The solves are damped Gauss-Newton (Levenberg-Marquardt, IRLS weights of
    the robust loss) on the block normal equations: first from the start
    values, then a few steps after each variance-component round (the
    solution moves little between rounds). A final
    ``scipy.optimize.least_squares`` run (trf, same loss, analytic sparse
    Jacobian) polishes the optimum with the estimated scales.

    Parameters
    ----------
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    T_base_flange : reported flange poses (4x4, m), one per sample.
    points_target_m : per sample, (N_i, 3) target-frame points [m].
    corners_px : per sample, (N_i, 2) detected corners [px].
    intrinsics : camera model (the start value when refined).
    X0, Y0 : start values of ``T_cammount_camera``, ``T_tgtmount_target``.
    model_robot_noise : give each sample a flange correction held by a prior.
    refine_intrinsics : also estimate fx, fy, cx, cy and 5 (fisheye: 4) distortion terms.
    loss, f_scale : robust loss of ``least_squares``, on whitened residuals.
    noise : start (or, with ``estimate_noise=False``, fixed) noise scales.
    estimate_noise : estimate the scales by variance component estimation.
    max_vce_iterations, vce_tol : stop when every group's factor is within
        ``1 ± vce_tol`` or after this many rounds.
    max_nfev : evaluation budget of each ``least_squares`` run.
    iterate : False evaluates the covariance at the start values without
        solving (the noise scale then comes from the variance factor only).
    polish : run the final ``least_squares``; without it the result is that of
        the Gauss-Newton steps (enough when starting near the optimum).
    max_iterations : Gauss-Newton steps of the first solve.
    systematic_basis : (n, 6, k) basis of the systematic part of the robot's
        pose error (:mod:`solver.robot_error`): sample ``i``'s flange twist is
        ``d_i + systematic_basis[i] @ beta`` with ``beta`` global, held by a
        zero-mean prior whose scales (``sigma_systematic_*``) are estimated
        like the others. None: the robot error is random only.
    systematic_rot : (k,) True where a coefficient's prior scale is the
        rotational one (rad), False for the translational one (m).
    robot_trans_floor_m : the estimated scale of the random robot translation
        error never goes below this [m] (the arm's repeatability).
    """
    b = _Bundle(setup, T_base_flange, points_target_m, corners_px, intrinsics, X0, Y0,
                model_robot_noise, refine_intrinsics, systematic_basis, systematic_rot)
    sig = (noise or NoiseModel()).as_groups()
    floors = dict(_FLOORS, robot_trans=max(_FLOORS["robot_trans"], float(robot_trans_floor_m)))
    if estimate_noise:
        sig = {name: max(v, floors[name]) for name, v in sig.items()}
    groups = b.groups()
    kappa = np.ones(b.m)
    kappa[: b.m_pix] = gaussian_efficiency(loss, f_scale)
    p, nfev = np.zeros(b.n_params), 0
    if iterate:
        p, nfev = _gauss_newton(b, p, sig, loss, f_scale, iterations=max_iterations)
    rounds = 0
    red: dict[str, float] = {}
    history: dict[str, tuple[float, float]] = {}
    if estimate_noise and iterate:
        for _ in range(max_vce_iterations):
            rounds += 1
            r, Jg, Jl = b.evaluate(p, sig, True)
            w = _row_weights(b, r, loss, f_scale)
            lev = _normal(b, r, Jg, Jl, w, sig).lev
            factors = {}
            for name, rows in groups.items():
                red[name] = float(np.sum(1.0 - lev[rows]))
                omega = float(np.sum(w[rows] * r[rows] ** 2 / kappa[rows]))
                factors[name] = omega / red[name] if red[name] > 1e-6 else 1.0
            if all(abs(f - 1.0) < vce_tol or (f < 1.0 and sig[name] <= floors[name])
                   for name, f in factors.items()):
                break
            for name, f in factors.items():
                sig[name] = _vce_update(name, sig[name], f, history, floors[name])
            p, k = _gauss_newton(b, p, sig, loss, f_scale, iterations=3)
            nfev += k
    if iterate and polish:
        b.recentre(p)
        p[: b.n_glob] = 0.0
        p, k = _scipy_solve(b, p, sig, loss, f_scale, max_nfev)
        nfev += k
    r, Jg, Jl = b.evaluate(p, sig, True)
    w = _row_weights(b, r, loss, f_scale)
    norm = _normal(b, r, Jg, Jl, w, sig)
    for name, rows in groups.items():
        red[name] = float(np.sum(1.0 - norm.lev[rows]))
    dof = max(b.m - b.n_params, 1)
    vf = float(np.sum(w * r**2 / kappa)) / dof
    X, Y, _, intr = b.state(p)
    systematic = b.systematic(p)
    corr = b.split(p)[2] + systematic
    out_noise = NoiseModel.from_groups(sig)
    if not model_robot_noise:
        out_noise = NoiseModel(sig["pixel"] * np.sqrt(vf), 0.0, 0.0)
    k = b.i_sys
    return RefineResult(
        X=X, Y=Y, intrinsics=intr, corrections=corr.copy(), noise=out_noise,
        covariance=norm.cov_gg[:k, :k] * vf, variance_factor=vf, redundancy=red, dof=dof,
        nfev=nfev, vce_iterations=rounds,
        systematic=systematic.copy() if b.k_sys else None,
        systematic_coefficients=b.beta(p).copy() if b.k_sys else None,
    )


def sandwich_covariance(
    setup: Setup,
    T_base_flange: list[Array],
    points_target_m: list[Array],
    corners_px: list[Array],
    intrinsics: Intrinsics,
    X: Array,
    Y: Array,
    corrections: Array,
    fit_noise: NoiseModel,
    true_noise: NoiseModel,
    *,
    robot_in_fit: bool,
    refine_intrinsics: bool = False,
    loss: str = "soft_l1",
    f_scale: float = 3.0,
) -> Array:
    """Covariance of ``[xi_X, xi_Y (, intrinsics)]`` of an estimate made with
    other weights than the data's noise (sandwich ``H^-1 J^T W C W J H^-1``).

    The estimate was fitted with the scales ``fit_noise`` (and, with
    ``robot_in_fit=False``, the robot poses taken as exact); the data are
    assumed to follow ``true_noise``: independent corner noise and independent
    flange errors of the given scales. Robot errors a fit ignores act on its
    corner residuals as correlated noise, ``J_d Σ_d J_d^T`` per view.
    """
    sig_fit = fit_noise.as_groups()
    sig_true = true_noise.as_groups()
    rho_px = (sig_true["pixel"] / sig_fit["pixel"]) ** 2
    if robot_in_fit:
        b = _Bundle(setup, T_base_flange, points_target_m, corners_px, intrinsics, X, Y,
                    True, refine_intrinsics)
        p = np.zeros(b.n_params)
        p[b.n_glob :] = np.asarray(corrections, dtype=float).ravel()
        r, Jg, Jl = b.evaluate(p, sig_fit, True)
        w = _row_weights(b, r, loss, f_scale)
        nm = _normal(b, r, Jg, Jl, w, sig_fit, want_lev=False)
        rp = slice(b.m_pix, b.m_pix + b.m_pri)
        pd2 = (b.prior_diag(sig_fit) ** 2 * w[rp]).reshape(b.n, 6)
        rho = np.r_[np.full(3, (sig_true["robot_rot"] / sig_fit["robot_rot"]) ** 2),
                    np.full(3, (sig_true["robot_trans"] / sig_fit["robot_trans"]) ** 2)]
        D = pd2 * (rho[None] - rho_px)
        extra = np.einsum("nij,nj,nkj->ik", nm.cov_gl, D, nm.cov_gl)
        return rho_px * nm.cov_gg + extra
    b = _Bundle(setup, T_base_flange, points_target_m, corners_px, intrinsics, X, Y,
                True, refine_intrinsics)
    sig_eval = dict(sig_fit, robot_rot=sig_true["robot_rot"], robot_trans=sig_true["robot_trans"])
    r, Jg, Jl = b.evaluate(np.zeros(b.n_params), sig_eval, True)
    w = _loss_weights(r[: b.m_pix], loss, f_scale)
    sw = np.sqrt(w)[:, None]
    A, L = Jg * sw, Jl * sw
    cov = np.linalg.pinv(A.T @ A)
    S = np.r_[np.full(3, sig_true["robot_rot"] ** 2), np.full(3, sig_true["robot_trans"] ** 2)]
    meat = np.zeros_like(cov)
    for sl in b.row_slices:
        B = A[sl].T @ L[sl]
        meat += (B * S) @ B.T
    return rho_px * cov + cov @ meat @ cov
