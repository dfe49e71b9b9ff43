"""Plans that make the arm's kinematic error identifiable, and what they predict.

With the kinematic error model on (``solve.kinematics: on`` or ``auto``), the
solve estimates the arm's parameters ``theta`` (:mod:`solver.kinematic_model`)
with the two transforms, each held by its prior from the arm's declared
accuracy (:func:`solver.kinematic_model.default_priors`). The planner plans
for them by the rule it plans the intrinsics by (:mod:`planner.selection`):
they join the unknowns of the Fisher information the D-optimal selection
maximises.

Information
-----------
A parameter moves the physical flange off the controller's by the right twist
``G(q) theta`` (:func:`solver.kinematic_model.flange_parameter_jacobian`, the
fit's own parameterisation), so its corner derivative is that of the reported
flange pose, ``d uv / d theta = d_uv_d_robot @ G(q)``. The parameters are
whitened by their prior sigmas (``u = theta / sigma_prior``, prior information
the identity). Which of them the solve estimates is decided by the solve's own
rule (:func:`solver.kinematic_fit.independent_parameters`) applied to the
predicted views of the candidates: a parameter that no view of this kind can
tell from the transforms (joint 1's zero offset from the camera's rotation
about the base's z in eye-to-hand, the flange's errors from the target's
mounting) is held, and the selection plans for the others.

Touch error
-----------
The error of a task point (:class:`solver.touch.TaskVolume`) seen by the camera
and commanded through the result is, to first order in the estimate's errors
``delta`` (estimate minus truth) and the held parameters' true values ``h``,
``e_w = J_X(w) dX + D_f(w) du_f - D_h(w) h`` [m], with ``J_X`` the camera side
(the camera point mapped by ``X``) and ``D = J_obs - J_tip`` the arm's: the
tool tip's displacement at the task pose's joints (``J_tip``) and, eye-in-hand,
the observing station's flange (``J_obs``, stations taken in turn as
:func:`solver.touch.task_transform` does). ``delta`` has the covariance
``C = inv(F + P)`` (``F`` the stations' information on the transforms, the
intrinsics when refined and the estimated parameters; ``P`` the solve's
priors) and is biased by the held ones, ``A h`` with ``A = C F_(est, held)``.
So ``Sigma_w = G_w C G_wᵀ + B_w B_wᵀ``, ``G_w = [J_X, 0, .., D_f]``,
``B_w = G_w A - D_h`` (``h`` has unit prior in whitened units). With the model
off every parameter is held: its prior (the declared accuracy) is the error a
transform-only solve cannot see, less what the camera pose absorbs. The
reported figure per task pose is ``sqrt(trace(Sigma_w))``, the RMS length of
the error vector [mm]; over the task grid its RMS and maximum (given the
intrinsics when they are refined: the camera's measurement of the point is
taken as exact, as :mod:`solver.touch` takes it). With the model
on this is the error through the corrected arm (``handeye correct``); a
result's rigid task-volume camera pose (:func:`solver.touch.task_transform`)
adds the residual a rigid transform leaves, which depends on the arm's true
error and no plan changes.

Poses needed
------------
:data:`NEEDED_RULE`: the smallest pose count at which the predicted touch-error
RMS with the model on is within :data:`NEEDED_TOLERANCE` of what
:func:`needed_max_poses` poses give (more poses no longer improve it by more
than that), over the greedy D-optimal order of the same candidates.

Frames: base = the controller's base, flange = DH frame 6; metres, radians;
``X = T_cammount_camera`` (:mod:`solver.problem`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.selection import StationJacobians, greedy_d_optimal, information_factors
from planner.visibility import skew_batch
from solver.kinematic_fit import independent_parameters
from solver.kinematic_model import (
    N_PARAMS,
    ArmGeometry,
    flange_parameter_jacobian,
    parameter_names,
)
from solver.problem import Setup
from solver.touch import TaskVolume
from solver.transforms import Array, invert_transform

NEEDED_TOLERANCE = 0.10
"""A pose count is enough when more poses lower the predicted touch error by less
than this share."""

NEEDED_RULE = ("the smallest pose count whose predicted touch-error RMS (model on) is "
               f"within {100 * NEEDED_TOLERANCE:.0f} % of that of {{n_max}} poses")

TRAVEL_BUDGET = 1.2
"""The model-on plan's moveJ travel time is at most this times the model-off plan's
for the same pose count (:func:`planner.plan.plan_poses` constrains the selection)."""

IDENTIFIABILITY_STATIONS = 120
"""At most this many candidates (evenly spread) decide which parameters are held."""


@dataclass
class KinematicPlanning:
    """What the planner needs to plan for the arm's kinematic error model.

    Attributes
    ----------
    arm : the controller's kinematics (:func:`planner.kinematic_correction.arm_geometry`).
    prior_sigma : (N_PARAMS,) the solve's prior 1-sigma of every parameter
        (:func:`solver.kinematic_model.default_priors` from the declared accuracy).
    task : the working volume the touch error is predicted over.
    mode : ``on`` | ``auto`` (as configured; both plan for the model).
    """

    arm: ArmGeometry
    prior_sigma: Array
    task: TaskVolume
    mode: str = "on"

    def __post_init__(self) -> None:
        self.prior_sigma = np.asarray(self.prior_sigma, dtype=float).reshape(N_PARAMS)


@dataclass
class TouchPrediction:
    """Predicted 1-sigma of the touch error over the task volume.

    Attributes
    ----------
    rms_mm, max_mm : RMS and largest over the task poses of ``sqrt(trace(Sigma_w))`` [mm].
    n_poses : task poses the controller's IK reaches (on the home branch's side).
    """

    rms_mm: float
    max_mm: float
    n_poses: int

    def to_dict(self) -> dict:
        return {"rms_mm": float(self.rms_mm), "max_mm": float(self.max_mm),
                "task_poses": int(self.n_poses)}


@dataclass
class KinematicPrediction:
    """What a set of stations predicts for the kinematic error model.

    Attributes
    ----------
    names : the estimated (free) parameters' names.
    sigma : (len(names),) their predicted 1-sigma [rad, m, rad/(N m)].
    prior_sigma : (len(names),) their prior 1-sigma.
    held : held parameters (name, reason) by the solve's rule on the candidates.
    touch_on, touch_off : touch-error prediction solved with the model on / off.
    """

    names: list[str]
    sigma: Array
    prior_sigma: Array
    held: list[tuple[str, str]]
    touch_on: TouchPrediction
    touch_off: TouchPrediction

    def to_dict(self) -> dict:
        return {
            "parameters": {n: {"sigma": float(s), "prior_sigma": float(p),
                               "ratio": float(s / p)}
                           for n, s, p in zip(self.names, self.sigma, self.prior_sigma,
                                              strict=True)},
            "held": [{"name": n, "reason": r} for n, r in self.held],
            "touch_error_mm_1sigma": {"model_on": self.touch_on.to_dict(),
                                      "model_off": self.touch_off.to_dict()},
        }


@dataclass
class KinematicPlanSummary:
    """The kinematic part of a plan (:attr:`planner.plan.Plan.kinematics`).

    Attributes
    ----------
    prediction : at the plan's stations.
    needed_poses : pose count by :data:`NEEDED_RULE` (None: not reached by ``n_max``).
    needed_rule : the rule, in words.
    curve_rms_mm : predicted touch-error RMS (model on) for 3.. ``n_max`` greedy poses.
    travel_time_off_s : moveJ travel time of the model-off plan of the same count [s].
    travel_ratio : the plan's travel time over that (at most :data:`TRAVEL_BUDGET`).
    notes : how the selection was constrained, if it was.

    In JSON (:meth:`to_dict`) ``needed_poses`` is left out when not reached.
    """

    prediction: KinematicPrediction
    needed_poses: int | None
    needed_rule: str
    curve_rms_mm: list[float]
    travel_time_off_s: float
    travel_ratio: float
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        out = self.prediction.to_dict()
        if self.needed_poses is not None:
            out["needed_poses"] = int(self.needed_poses)
        out.update({
            "needed_rule": self.needed_rule,
            "touch_error_rms_mm_by_poses": {str(3 + k): float(v)
                                            for k, v in enumerate(self.curve_rms_mm)},
            "travel_time_model_off_s": float(self.travel_time_off_s),
            "travel_ratio": float(self.travel_ratio),
        })
        return out


PLAN_FIGURE_KEYS = ("touch_error_mm_1sigma", "needed_poses", "needed_rule")
"""The keys of a plan's kinematic block (:meth:`KinematicPlanSummary.to_dict`) that every
view of the plan shows beside its poses (:func:`plan_figures`)."""


def plan_figures(kinematics: dict) -> dict:
    """What the operator is shown of a plan made for the kinematic error model.

    Parameters
    ----------
    kinematics : a plan's kinematic block as in its JSON (:meth:`KinematicPlanSummary.to_dict`,
        ``handeye-plan/1``'s ``kinematics``).

    Returns
    -------
    ``{"touch_error_mm_1sigma": {"model_on", "model_off": {rms_mm, max_mm, task_poses}},
    "needed_poses": int, "needed_rule": str}``: the predicted touch-error 1-sigma over the
    task volume with the model on and off [mm], and the poses the model needs
    (``needed_poses`` left out when the rule was not met within the poses looked at).
    """
    return {k: kinematics[k] for k in PLAN_FIGURE_KEYS if k in kinematics}


def kinematic_columns(jac: StationJacobians, joints: Array, planning: KinematicPlanning
                      ) -> Array:
    """Whitened corner derivatives ``(K, P, 2, N_PARAMS)`` of the parameters at stations.

    ``d_uv_d_robot @ G(q_k) * prior_sigma``: a unit of each column is one prior
    sigma of its parameter.
    """
    G = flange_parameter_jacobian(planning.arm, joints) * planning.prior_sigma
    return np.einsum("kpij,kjn->kpin", jac.d_uv_d_robot, G)


def held_parameters(jac: StationJacobians, kin_columns: Array, pixel_noise_px: float
                    ) -> tuple[list[int], list[tuple[str, str]]]:
    """The parameters the solve would estimate from views like these, by its rule
    (:func:`solver.kinematic_fit.independent_parameters`, robot poses exact).

    Returns the free indices and the held ``(name, reason)``.
    """
    K = len(jac.valid)
    pick = np.unique(np.linspace(0, K - 1, min(K, IDENTIFIABILITY_STATIONS)).astype(int))
    valid = jac.valid[pick]
    Jt = np.concatenate([jac.d_uv_d_X[pick], jac.d_uv_d_Y[pick]], axis=-1)[valid]
    Jk = kin_columns[pick][valid]
    Jt = Jt.reshape(-1, 12) / pixel_noise_px
    Jk = Jk.reshape(-1, N_PARAMS) / pixel_noise_px
    free, held = independent_parameters(Jt, Jk, list(range(N_PARAMS)))
    return free, [(h.name, h.reason) for h in held]


@dataclass
class TouchJacobians:
    """First-order touch error at the task poses (see the module doc).

    Attributes
    ----------
    J_X : (W, 3, 6) w.r.t. the right twist of ``X`` [m per rad, m per m].
    D : (W, 3, N_PARAMS) ``J_obs - J_tip`` w.r.t. the whitened parameters [m].
    """

    J_X: Array
    D: Array


def task_joints(model, task: TaskVolume, q_ref: Array, per_axis: int = 3) -> Array:
    """Joints ``(W, 6)`` of the task poses the controller's IK reaches on ``q_ref``'s branch
    (``task.q_ref`` when given; :func:`planner.kinematics.ik_keeping_branch`); unreachable
    ones are left out."""
    from planner.kinematics import ik_keeping_branch

    ref = np.asarray(task.q_ref if task.q_ref is not None else q_ref, dtype=float)
    out = []
    for W in task.poses(per_axis):
        q = ik_keeping_branch(model, W, ref)
        if q is not None:
            out.append(q)
    return np.array(out).reshape(-1, 6)


def touch_jacobians(setup: Setup, planning: KinematicPlanning, X: Array, q_task: Array,
                    q_obs: Array) -> TouchJacobians:
    """:class:`TouchJacobians` at task joints ``q_task`` (W, 6), observed (eye-in-hand)
    from the stations ``q_obs`` (n, 6) in turn; ``X`` the camera's mount pose (4x4)."""
    from solver.kinematic_model import fk

    arm, task = planning.arm, planning.task
    q_task = np.asarray(q_task, dtype=float).reshape(-1, 6)
    F = fk(arm, q_task)
    G = flange_parameter_jacobian(arm, q_task) * planning.prior_sigma
    tcp = task.tcp_m
    tip = np.einsum("wij,j->wi", F[:, :3, :3], tcp) + F[:, :3, 3]
    # tool tip displacement of a flange twist: R_F [-[tcp]x, I]
    lever = np.concatenate([-np.broadcast_to(skew_batch(tcp[None])[0], (len(F), 3, 3)),
                            np.broadcast_to(np.eye(3), (len(F), 3, 3))], axis=2)
    J_tip = F[:, :3, :3] @ lever @ G
    X = np.asarray(X, dtype=float)
    if setup == "eye_to_hand":
        p_c = (invert_transform(X)[:3] @ np.c_[tip, np.ones(len(tip))].T).T
        J_obs = np.zeros_like(J_tip)
        R_cam = np.broadcast_to(X[:3, :3], (len(F), 3, 3))
    else:
        q_obs = np.asarray(q_obs, dtype=float).reshape(-1, 6)
        pick = np.arange(len(F)) % len(q_obs)
        F_obs = fk(arm, q_obs)[pick]
        G_obs = flange_parameter_jacobian(arm, q_obs)[pick] * planning.prior_sigma
        cam = F_obs @ X
        p_c = np.einsum("wij,wj->wi", np.linalg.inv(cam)[:, :3], np.c_[tip, np.ones(len(tip))])
        y = np.einsum("ij,wj->wi", X[:3, :3], p_c) + X[:3, 3]
        lever_obs = np.concatenate([-skew_batch(y), np.broadcast_to(np.eye(3), (len(F), 3, 3))],
                                   axis=2)
        J_obs = F_obs[:, :3, :3] @ lever_obs @ G_obs
        R_cam = cam[:, :3, :3]
    J_X = R_cam @ np.concatenate([-skew_batch(p_c), np.broadcast_to(np.eye(3), (len(F), 3, 3))],
                                 axis=2)
    return TouchJacobians(J_X=J_X, D=J_obs - J_tip)


def touch_prediction(F: Array, prior: Array, n_t: int, estimated: list[int],
                     tj: TouchJacobians) -> TouchPrediction:
    """Predicted touch-error 1-sigma from the information of a set of stations.

    Parameters
    ----------
    F : (n_t + N_PARAMS, n_t + N_PARAMS) summed information on ``[t, u]``: the
        transforms' twists and the intrinsics when refined (``n_t`` of them, X's
        twist first), then the whitened parameters ``u``.
    prior : (n_t, n_t) the solve's prior information on ``t`` (zero on X, Y).
    n_t : number of transform (and intrinsics) unknowns.
    estimated : indices of the parameters the solve estimates (the rest are held).
    tj : the touch error's Jacobians.

    The camera's own measurement of a task point is taken as exact, as
    :mod:`solver.touch` takes it: with the intrinsics refined (``n_t > 12``) the
    figures are those given the intrinsics (their rows and columns left out),
    the error of the transforms and the arm; a camera model that is off
    mismeasures the point itself, by how much depending on how the point is
    measured.

    Returns ``inf`` figures when the stations do not determine the estimate.
    """
    if n_t > 12:
        keep = list(range(12)) + list(range(n_t, n_t + N_PARAMS))
        F, prior, n_t = F[np.ix_(keep, keep)], prior[:12, :12], 12
    est = list(range(n_t)) + [n_t + j for j in estimated]
    held = [n_t + j for j in range(N_PARAMS) if j not in set(estimated)]
    Fe = F[np.ix_(est, est)].copy()
    Fe[:n_t, :n_t] += prior
    Fe[n_t:, n_t:] += np.eye(len(estimated))
    Fe = 0.5 * (Fe + Fe.T)
    w = np.linalg.eigvalsh(Fe)
    if len(tj.J_X) == 0 or w[0] <= 1e-12 * max(w[-1], 1e-300):
        return TouchPrediction(float("inf"), float("inf"), len(tj.J_X))
    C = np.linalg.inv(Fe)
    A = C @ F[np.ix_(est, held)]
    W = len(tj.J_X)
    G = np.zeros((W, 3, len(est)))
    G[:, :, :6] = tj.J_X
    G[:, :, n_t:] = tj.D[:, :, estimated]
    B = G @ A - tj.D[:, :, [h - n_t for h in held]]
    var = np.einsum("wij,jk,wik->w", G, C, G) + np.einsum("wij,wij->w", B, B)
    s_mm = 1000.0 * np.sqrt(np.maximum(var, 0.0))
    return TouchPrediction(float(np.sqrt(np.mean(s_mm**2))), float(s_mm.max()), W)


def parameter_sigma(F: Array, prior: Array, n_t: int, estimated: list[int]) -> Array:
    """Predicted 1-sigma of the estimated parameters in whitened units (share of their
    prior sigma), marginal over the transforms; ``inf`` when singular."""
    est = list(range(n_t)) + [n_t + j for j in estimated]
    Fe = F[np.ix_(est, est)].copy()
    Fe[:n_t, :n_t] += prior
    Fe[n_t:, n_t:] += np.eye(len(estimated))
    try:
        C = np.linalg.inv(0.5 * (Fe + Fe.T))
    except np.linalg.LinAlgError:
        return np.full(len(estimated), np.inf)
    return np.sqrt(np.maximum(np.diag(C)[n_t:], 0.0))


def predict(F: Array, prior: Array, n_t: int, free: list[int], held: list[tuple[str, str]],
            planning: KinematicPlanning, tj: TouchJacobians) -> KinematicPrediction:
    """:class:`KinematicPrediction` from the summed information ``F`` of a station set
    (layout as in :func:`touch_prediction`)."""
    names = parameter_names()
    ratio = parameter_sigma(F, prior, n_t, free)
    ps = planning.prior_sigma[free]
    return KinematicPrediction(
        names=[names[j] for j in free], sigma=ratio * ps, prior_sigma=ps, held=held,
        touch_on=touch_prediction(F, prior, n_t, free, tj),
        touch_off=touch_prediction(F, prior, n_t, [], tj),
    )


def needed_max_poses(n_poses: int, n_candidates: int) -> int:
    """The largest pose count the needed-poses curve looks at: ``max(2 n_poses, 30)``,
    at most the feasible candidates."""
    return int(min(max(2 * n_poses, 30), n_candidates))


def needed_poses(F_all: Array, factors: Array, selection_prior: Array, prior: Array, n_t: int,
                 free: list[int], tj: TouchJacobians, n_max: int
                 ) -> tuple[int | None, list[float]]:
    """The pose count :data:`NEEDED_RULE` gives, and the curve it is read from.

    Parameters
    ----------
    F_all : (K, n_t + N_PARAMS, n_t + N_PARAMS) the candidates' information.
    factors, selection_prior : the selection's information factors and prior.
    prior : the solve's prior on the transforms (n_t, n_t).
    n_max : the largest count considered (:func:`needed_max_poses`).

    Returns
    -------
    The count (None when fewer than 3 candidates) and the touch-error RMS [mm]
    for 3 .. ``n_max`` poses of the greedy D-optimal order.
    """
    if n_max < 3:
        return None, []
    order = greedy_d_optimal(factors, n_max, selection_prior)
    csum = np.cumsum(F_all[order], axis=0)
    curve = [touch_prediction(csum[n - 1], prior, n_t, free, tj).rms_mm
             for n in range(3, len(order) + 1)]
    if not curve or not np.isfinite(curve[-1]):
        return None, curve
    limit = (1.0 + NEEDED_TOLERANCE) * curve[-1]
    for k, v in enumerate(curve):
        if v <= limit:
            return 3 + k, curve
    return None, curve


def selection_factors(F_sel: Array, n_intrinsics: int) -> Array:
    """Information factors of the joint problem: a view's information has the rank of
    its target pose (6) plus the intrinsics, whatever the parameters add (they act
    through the flange pose)."""
    return information_factors(F_sel, rank=6 + n_intrinsics)
