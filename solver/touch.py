"""Touch error: where the tool lands when the camera's point is sent to the controller.

The robot works in a *task volume*: tool-tip positions in a box of the base
frame, with the flange in given orientations and the tool tip at ``tcp_m`` in
the flange frame. A user turns a camera point into a robot target with the
result's camera pose and commands it; the controller moves the joints by its
own kinematics, and the physical arm puts the tip somewhere else. The camera
pose that minimises that error over the volume is, in the controller's
kinematics, the rigid transform that best maps camera-observed points to the
tips the controller has to command for the physical tip to reach them
(:func:`task_transform`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.kinematic_model import ArmGeometry, fk, ik_numeric
from solver.transforms import Array, invert_transform, matrix_to_rotvec, rotvec_to_matrix


@dataclass
class TaskVolume:
    """Where the robot works.

    Attributes
    ----------
    box_min_m, box_max_m : (3,) corners of the tool-tip box in the base frame [m].
    tool_rotvecs : (k, 3) flange orientations used there, UR rotation vectors [rad].
    tcp_m : (3,) the tool tip in the flange frame [m].
    q_ref : (6,) joints [rad] the arm works near (its IK branch there), or None:
        the branch nearest the calibration stations.
    """

    box_min_m: Array
    box_max_m: Array
    tool_rotvecs: Array
    tcp_m: Array
    q_ref: Array | None = None

    def __post_init__(self) -> None:
        self.box_min_m = np.asarray(self.box_min_m, dtype=float).reshape(3)
        self.box_max_m = np.asarray(self.box_max_m, dtype=float).reshape(3)
        self.tool_rotvecs = np.asarray(self.tool_rotvecs, dtype=float).reshape(-1, 3)
        self.tcp_m = np.asarray(self.tcp_m, dtype=float).reshape(3)
        if np.any(self.box_max_m < self.box_min_m):
            raise ValueError("task.box_max_m must be >= task.box_min_m on every axis")
        if len(self.tool_rotvecs) == 0:
            raise ValueError("task.tool_rotvecs: at least one orientation")

    def to_dict(self) -> dict:
        return {"box_min_m": self.box_min_m.tolist(), "box_max_m": self.box_max_m.tolist(),
                "tool_rotvecs": self.tool_rotvecs.tolist(), "tcp_m": self.tcp_m.tolist()}

    def poses(self, per_axis: int = 3) -> list[Array]:
        """Flange poses (4x4) whose tips sample the box evenly, orientations taken in turn:
        the centres of ``per_axis`` equal cells along every axis of non-zero extent.

        A mean over these poses is the midpoint rule for the mean over the box (what
        "over the working volume" means for a touch error); the edge-to-edge grid of
        :func:`task_grid`, drawn as the map, would weight the box's faces and corners
        as much as its inside.
        """
        axes = [lo + (hi - lo) * (np.arange(per_axis) + 0.5) / per_axis if hi > lo
                else np.array([lo]) for lo, hi in zip(self.box_min_m, self.box_max_m,
                                                      strict=True)]
        return _poses_at_grid(self, axes)


def task_of_samples(T_base_flange: list[Array]) -> TaskVolume:
    """The region of a dataset's samples: the box of their flange positions, their
    orientations, zero TCP."""
    F = np.asarray(T_base_flange, dtype=float)
    return TaskVolume(box_min_m=F[:, :3, 3].min(axis=0), box_max_m=F[:, :3, 3].max(axis=0),
                      tool_rotvecs=np.array([matrix_to_rotvec(T[:3, :3]) for T in F]),
                      tcp_m=np.zeros(3))


def kabsch(p: Array, c: Array) -> Array:
    """The rigid transform (4x4) minimising ``sum |T p_k - c_k|^2`` (points (n, 3))."""
    p = np.asarray(p, dtype=float)
    c = np.asarray(c, dtype=float)
    pm, cm = p.mean(axis=0), c.mean(axis=0)
    U, _, Vt = np.linalg.svd((p - pm).T @ (c - cm))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cm - R @ pm
    return T


@dataclass
class TaskTransform:
    """The camera pose for an uncorrected arm and its predicted touch error.

    Attributes
    ----------
    X : (4, 4) ``T_base_camera`` / ``T_flange_camera`` for the controller's kinematics.
    rms_mm, max_mm : predicted touch error over the task poses with ``X`` [mm] (eye-in-hand:
        each seen from every calibration station).
    n_poses : task poses reached (the physical arm's IK converged).
    """

    X: Array
    rms_mm: float
    max_mm: float
    n_poses: int


def _nearest(seeds: list[Array], arm: ArmGeometry, W: Array) -> Array:
    F = fk(arm, np.array(seeds))
    d = np.linalg.norm(F[:, :3, 3] - W[:3, 3], axis=1) + 0.2 * np.linalg.norm(
        F[:, :3, :3] - W[:3, :3], axis=(1, 2))
    return np.array(seeds[int(np.argmin(d))])


def _ik_seed(seeds: list[Array], arm: ArmGeometry, W: Array, q_ref: Array | None) -> Array:
    """Start joints for the controller's IK of flange pose ``W`` on the branch it takes.

    With ``q_ref`` (the joints the arm works near): ``q_ref`` turned about joint 1 by
    the azimuth from its flange to ``W``'s. Turning joint 1 moves the arm rigidly
    about the base axis, so the seed keeps ``q_ref``'s shoulder, elbow and wrist
    branch, the solution nearest ``q_ref`` that the controller's IK (and
    :func:`planner.kinematics` nearest-solution choice) takes; a Newton step from
    ``q_ref`` itself wanders to another branch when the azimuths differ by much,
    and a physical arm's error differs between branches. Without ``q_ref``: the
    seed (calibration station or pose solved before) whose flange is nearest ``W``.
    """
    if q_ref is None:
        return _nearest(seeds, arm, W)
    q = np.asarray(q_ref, dtype=float).copy()
    F0 = fk(arm, q[None])[0]
    turn = np.arctan2(W[1, 3], W[0, 3]) - np.arctan2(F0[1, 3], F0[0, 3])
    q[0] += (turn + np.pi) % (2.0 * np.pi) - np.pi
    return q


def task_transform(setup: str, arm: ArmGeometry, theta: Array, X_physical: Array,
                   sample_joints: Array, task: TaskVolume, per_axis: int = 3) -> TaskTransform:
    """The camera pose minimising the predicted touch error over the task volume.

    For each task pose the tip target ``c`` the user must command (with the task
    orientation) for the physical tip to land on the pose's tip is found by fixed-point
    steps ``c += tip - physical_tip(ik(c))``, the controller's IK seeded on
    ``task.q_ref``'s branch (:func:`_ik_seed`; without it, the nearest of the samples'
    joints and the poses solved before). The camera sees the tip at ``inv(X_physical) @
    tip`` (eye-to-hand) or, from every one of the samples' stations as an observation
    pose, at ``inv(F_phys(q_obs) X_physical) @ tip`` (eye-in-hand: where the arm looks
    from matters as much as where it touches, since the arm's error at the observation
    pose moves what the camera reports), and the user maps it with the controller's pose
    ``fk(q_obs)``. The result is the rigid transform fitting those pairs
    (:func:`kabsch`).

    Parameters
    ----------
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    arm : the controller's kinematics; theta : the physical arm's parameters.
    X_physical : (4, 4) the camera pose in the physical arm's frames.
    sample_joints : (n, 6) the calibration stations' joints [rad].
    task : the working volume.
    """
    seeds = ([np.asarray(q, dtype=float) for q in sample_joints] if task.q_ref is None
             else [np.asarray(task.q_ref, dtype=float)])
    joints_obs = np.asarray(sample_joints, dtype=float)
    F_obs_phys = fk(arm, joints_obs, theta)
    F_obs_ctrl = fk(arm, joints_obs)
    cam_pts, targets, reached = [], [], 0
    for W in task.poses(per_axis):
        R = W[:3, :3]
        tip = R @ task.tcp_m + W[:3, 3]
        commanded = tip.copy()
        q = _ik_seed(seeds, arm, W, task.q_ref)
        ok = False
        for _ in range(4):
            C = np.eye(4)
            C[:3, :3] = R
            C[:3, 3] = commanded - R @ task.tcp_m
            q, ok = ik_numeric(arm, C, q, tol_m=1e-9, tol_rad=1e-9, max_iterations=60)
            if not ok:
                break
            F = fk(arm, q[None], theta)[0]
            commanded = commanded + tip - (F[:3, :3] @ task.tcp_m + F[:3, 3])
        if not ok:
            continue
        seeds.append(q)
        reached += 1
        if setup == "eye_to_hand":
            cam_pts.append(invert_transform(X_physical)[:3] @ np.r_[tip, 1.0])
            targets.append(commanded)
        else:
            for j in range(len(joints_obs)):
                cam = invert_transform(F_obs_phys[j] @ X_physical)
                cam_pts.append(cam[:3] @ np.r_[tip, 1.0])
                targets.append(invert_transform(F_obs_ctrl[j])[:3] @ np.r_[commanded, 1.0])
    if reached < 3:
        raise ValueError("the physical arm reaches fewer than 3 poses of the task volume")
    P, C = np.array(cam_pts), np.array(targets)
    X = kabsch(P, C)
    err = np.linalg.norm((P @ X[:3, :3].T + X[:3, 3]) - C, axis=1)
    return TaskTransform(X=X, rms_mm=1000.0 * float(np.sqrt(np.mean(err**2))),
                         max_mm=1000.0 * float(err.max()), n_poses=reached)


# --- the predicted touch error over the task volume, point by point ---------------------
GRID_XY = 5
"""Grid points per horizontal axis of the task box for the touch-error map."""
GRID_Z = 2
"""Grid levels over the box's height (1 when the box is flat)."""


@dataclass
class TouchErrorMap:
    """The predicted touch error at tool-tip points filling the task box.

    Attributes
    ----------
    basis : ``"kinematics"`` (the estimated physical arm) or ``"transform_only"`` (the
        arm taken as the controller's model; correction unavailable).
    points_m : (n, 3) the tips [m, base frame]: the grid ``x_m`` x ``y_m`` x ``z_m``,
        x slowest, orientations of the task taken in turn.
    uncorrected_mm : (n,) the error with the result's camera pose and the controller's
        IK [mm] (NaN where the arm cannot reach the point). ``kinematics``: the
        root-sum-square of the systematic error the estimated arm makes there
        (``systematic_mm``) and the estimate's own 1-sigma at the tip (``corrected_mm``:
        the true arm differs from the estimate by that much either way);
        ``transform_only``: the 1-sigma of the tip from the camera pose's statistical
        1-sigma.
    corrected_mm : (n,) with the commands through the corrected arm (``handeye correct``)
        [mm]: the estimated arm's systematic error is removed, what is left is the
        estimate's own 1-sigma at the tip (from the parameters' 1-sigmas and
        correlations); None for ``transform_only``.
    x_m, y_m, z_m : the grid's axes [m].
    systematic_mm : (n,) ``kinematics``: the systematic part of ``uncorrected_mm``
        alone [mm]; None for ``transform_only``.
    """

    basis: str
    points_m: Array
    uncorrected_mm: Array
    corrected_mm: Array | None
    x_m: Array
    y_m: Array
    z_m: Array
    systematic_mm: Array | None = None

    @staticmethod
    def _stats(v: Array | None) -> dict | None:
        if v is None:
            return None
        ok = np.asarray(v)[np.isfinite(v)]
        if len(ok) == 0:
            return {"rms": None, "max": None, "points": 0}
        return {"rms": float(np.sqrt(np.mean(ok**2))), "max": float(ok.max()),
                "points": int(len(ok))}

    def summary(self) -> dict:
        """``{"uncorrected": {rms, max, points}, "corrected": {...} | None, "systematic":
        {...} | None}`` [mm] over the points reached (``rms``/``max`` None when none was)."""
        return {"uncorrected": self._stats(self.uncorrected_mm),
                "corrected": self._stats(self.corrected_mm),
                "systematic": self._stats(self.systematic_mm)}

    def top_view(self, which: str = "uncorrected") -> Array:
        """(len(y_m), len(x_m)) the largest error over the heights at each (x, y) [mm],
        NaN where no height was reached; ``which``: ``uncorrected`` or ``corrected``."""
        v = self.uncorrected_mm if which == "uncorrected" else self.corrected_mm
        if v is None:
            raise ValueError(f"no {which} touch error on the {self.basis} basis")
        cube = np.asarray(v, dtype=float).reshape(len(self.x_m), len(self.y_m), len(self.z_m))
        with np.errstate(all="ignore"):
            top = np.where(np.all(np.isnan(cube), axis=2), np.nan,
                           np.nanmax(np.where(np.isnan(cube), -np.inf, cube), axis=2))
        return top.T


def task_grid(task: TaskVolume, per_axis_xy: int = GRID_XY, per_axis_z: int = GRID_Z
              ) -> tuple[list[Array], Array, Array, Array]:
    """Flange poses (4x4) whose tips fill the box on a grid (x slowest, z fastest), the
    task's orientations taken in turn, and the grid's axes [m]."""
    n = (per_axis_xy, per_axis_xy, per_axis_z)
    axes = [np.linspace(lo, hi, k if hi > lo else 1)
            for lo, hi, k in zip(task.box_min_m, task.box_max_m, n, strict=True)]
    return _poses_at_grid(task, axes), axes[0], axes[1], axes[2]


def _poses_at_grid(task: TaskVolume, axes: list[Array]) -> list[Array]:
    """Flange poses (4x4) whose tips are the grid of ``axes`` (x slowest, z fastest), the
    task's orientations taken in turn."""
    tips = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    return [_flange_at_tip(rotvec_to_matrix(task.tool_rotvecs[k % len(task.tool_rotvecs)]),
                           tip, task.tcp_m) for k, tip in enumerate(tips)]


def _flange_at_tip(R: Array, tip: Array, tcp_m: Array) -> Array:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = tip - R @ tcp_m
    return T


def touch_error_map(setup: str, arm: ArmGeometry, theta: Array, theta_cov: Array,
                    X_used: Array, X_physical: Array, sample_joints: Array, task: TaskVolume,
                    per_axis_xy: int = GRID_XY, per_axis_z: int = GRID_Z) -> TouchErrorMap:
    """The predicted touch error of an estimated arm at every point of the task grid.

    For each grid tip ``p`` (orientation ``R``): the camera sees ``p`` through the
    physical arm's camera pose ``X_physical`` (eye-in-hand: from the calibration
    stations taken in turn, one per point); the user turns that point into
    a target with ``X_used`` (the result's camera pose) and the controller's pose at
    the station; the controller's IK (seeded on ``task.q_ref``'s branch, else from the
    nearest station) gives the joints ``q``; the physical tip lands at ``F(q; theta) tcp``, and
    ``systematic`` is its distance from ``p``. Through the corrected arm the tip lands
    on ``p`` in the model; ``corrected`` is the 1-sigma of the tip there,
    ``sqrt(trace(J Sigma J^T))`` with ``J`` the tip's derivative by the parameters at
    the joints that reach ``p`` and ``Sigma`` = ``theta_cov``; ``uncorrected`` is
    ``hypot(systematic, corrected)`` (the same parameters' uncertainty moves the
    uncorrected tip alike, to first order).

    Parameters
    ----------
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    arm : the controller's kinematics; theta : (N_PARAMS,) the physical arm's parameters.
    theta_cov : (N_PARAMS, N_PARAMS) their covariance (0 for held parameters).
    X_used : (4, 4) the result's camera pose (for the controller's kinematics).
    X_physical : (4, 4) the camera pose in the physical arm's frames.
    sample_joints : (n, 6) the calibration stations' joints [rad].
    task : the working volume.
    """
    theta = np.asarray(theta, dtype=float)
    cov = np.asarray(theta_cov, dtype=float)
    joints_obs = np.asarray(sample_joints, dtype=float)
    seeds = ([np.asarray(q, dtype=float) for q in joints_obs] if task.q_ref is None
             else [np.asarray(task.q_ref, dtype=float)])
    F_obs_phys = fk(arm, joints_obs, theta)
    F_obs_ctrl = fk(arm, joints_obs)
    poses, xs, ys, zs = task_grid(task, per_axis_xy, per_axis_z)
    tips, unc, q_phys = [], [], []
    for k, W in enumerate(poses):
        R = W[:3, :3]
        p = R @ task.tcp_m + W[:3, 3]
        tips.append(p)
        if setup == "eye_to_hand":
            seen = invert_transform(X_physical) @ np.r_[p, 1.0]
            target = (X_used @ seen)[:3]
        else:
            j = k % len(joints_obs)
            seen = invert_transform(F_obs_phys[j] @ X_physical) @ np.r_[p, 1.0]
            target = (F_obs_ctrl[j] @ X_used @ seen)[:3]
        q0 = _ik_seed(seeds, arm, W, task.q_ref)
        q, ok = ik_numeric(arm, _flange_at_tip(R, target, task.tcp_m), q0, tol_m=1e-9,
                           tol_rad=1e-9, max_iterations=60)
        qp, okp = (ik_numeric(arm, W, q, theta, tol_m=1e-9, tol_rad=1e-9, max_iterations=60)
                   if ok else (q, False))
        if not (ok and okp):
            unc.append(np.nan)
            q_phys.append(None)
            continue
        seeds.append(q)
        F = fk(arm, q[None], theta)[0]
        unc.append(1000.0 * float(np.linalg.norm(F[:3, :3] @ task.tcp_m + F[:3, 3] - p)))
        q_phys.append(qp)
    corr = np.full(len(poses), np.nan)
    reached = [k for k, qp in enumerate(q_phys) if qp is not None]
    free = np.flatnonzero(np.diag(cov) > 0)
    if reached:
        Q = np.array([q_phys[k] for k in reached])
        tcp = np.r_[task.tcp_m, 1.0]
        base = np.einsum("nij,j->ni", fk(arm, Q, theta), tcp)[:, :3]
        J = np.zeros((len(Q), 3, len(free)))
        for c, j in enumerate(free):
            h = max(1e-7, 1e-3 * float(np.sqrt(cov[j, j])))
            th = theta.copy()
            th[j] += h
            J[:, :, c] = (np.einsum("nij,j->ni", fk(arm, Q, th), tcp)[:, :3] - base) / h
        S = cov[np.ix_(free, free)]
        var = np.einsum("nic,cd,nid->n", J, S, J)
        corr[reached] = 1000.0 * np.sqrt(np.maximum(var, 0.0))
    sys_mm = np.array(unc)
    return TouchErrorMap(basis="kinematics", points_m=np.array(tips),
                         uncorrected_mm=np.hypot(sys_mm, corr), corrected_mm=corr,
                         x_m=xs, y_m=ys, z_m=zs, systematic_mm=sys_mm)


def transform_only_map(setup: str, X: Array, T_base_flange_obs: Array, task: TaskVolume,
                       sigma_translation_mm: float, sigma_rotation_deg: float,
                       per_axis_xy: int = GRID_XY, per_axis_z: int = GRID_Z) -> TouchErrorMap:
    """The predicted touch error without an estimate of the arm (taken as the controller's
    model, so no systematic error is predicted): the camera pose's 1-sigma carried to
    each grid tip, ``sqrt(t^2 + (r * rot)^2)`` with ``t``, ``rot`` the camera's
    statistical 1-sigma [mm, rad] (largest axis) and ``r`` the tip's distance from the
    camera [mm] (eye-in-hand: at the stations ``T_base_flange_obs`` taken in turn).
    ``corrected_mm`` is None: correction needs the estimate."""
    X = np.asarray(X, dtype=float)
    F_obs = np.asarray(T_base_flange_obs, dtype=float).reshape(-1, 4, 4)
    poses, xs, ys, zs = task_grid(task, per_axis_xy, per_axis_z)
    rot = np.radians(float(sigma_rotation_deg))
    tips, err = [], []
    for k, W in enumerate(poses):
        p = W[:3, :3] @ task.tcp_m + W[:3, 3]
        cam = X if setup == "eye_to_hand" else F_obs[k % len(F_obs)] @ X
        r_mm = 1000.0 * float(np.linalg.norm(p - cam[:3, 3]))
        tips.append(p)
        err.append(float(np.hypot(float(sigma_translation_mm), r_mm * rot)))
    return TouchErrorMap(basis="transform_only", points_m=np.array(tips),
                         uncorrected_mm=np.array(err), corrected_mm=None,
                         x_m=xs, y_m=ys, z_m=zs)
