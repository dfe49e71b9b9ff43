"""The calibration pipeline: from samples to a :class:`HandEyeResult`.

1. Every sample gets its target pose ``C_i``: the given ``T_camera_target`` or a
   PnP of its detection; samples without either are rejected with the reason.
2. Minimum-data checks: at least ``min_samples`` usable samples, and relative
   robot rotations about at least two different axes (otherwise the problem
   has no unique solution) — :class:`CalibrationError` says what to change.
3. Closed-form dual-quaternion solve (least median of squares over sample
   triples, :mod:`solver.outliers`) as the start.
4. Refinement on the image corners with the robot's pose error modelled and
   the noise scales estimated from the data (:mod:`solver.refine`).
5. Outliers: when some sample is grossly off the robust start
   (:data:`GROSS_FACTOR`), it and every sample the robust start did not fit
   are first held aside; each is rejected with the reason if the refinement
   of the others confirms it, and used otherwise (one gross outlier can drag
   a refinement of all samples with it). Then, while the worst sample's
   reprojection RMS is far above the others', it is rejected with the
   reason and the solve repeated; again after a change of the robot prior (step 6), except when
   that prior was chosen by leave-one-out (few samples): a weaker prior
   moves the residuals of good samples too, and on few views their spread
   is then no evidence of a wrong sample. With exactly as many samples as
   the prior choice needs, the prior is chosen first and the worst sample
   judged under it: a rejection would otherwise leave the choice no data,
   and a view may be out of line only under the estimated robot noise.
6. Robot-prior choice (``robot_prior="auto"``): if a weaker prior than the
   estimated robot noise (down to robot poses taken as exact) predicts
   held-out views clearly better — the sign of a systematic robot error —
   the solve is repeated with it, and its uncertainty is the sandwich
   covariance under the estimated noise (:func:`select_robot_prior`). With
   k-fold selection (more than :data:`LOO_BELOW` samples) the weaker prior
   must also move ``X``, ``Y`` further than random robot error at the
   estimated scales explains (:func:`prior_change_statistic`); otherwise
   the held-out gain is taken for chance and the estimated noise kept. On
   the planning benchmark's 15 planned stations, whose robot error is
   random, two of 30 trials had picked a weaker prior this way and ended
   0.10-0.18 deg off instead of 0.007 deg. With leave-one-out selection
   (:data:`LOO_BELOW` samples or fewer) a weaker prior is only considered
   when the estimated robot noise is larger than an arm's pose error
   plausibly is (``prior_choice_min_robot_noise_mm`` / ``_deg``). With the
   arm's pose repeatability declared (``robot_repeatability_mm``), no prior
   tighter than that repeatability is tried, so robot poses are never taken
   as exact (:func:`allowed_prior_factors`).
7. Intrinsics choice (``refine_intrinsics="auto"``): the intrinsics are
   refined jointly only when the corners fit clearly better with them free
   (likelihood-ratio test) and held-out views are predicted better
   (:func:`select_intrinsics_refinement`); otherwise the given ones are kept.
8. Uncertainty (:mod:`solver.uncertainty`) and per-sample quality
   (:mod:`solver.quality`).
9. With joints (``kinematics``), the arm's kinematic error model
   (:mod:`solver.kinematic_solve`) on the used samples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from solver.crossval import fold_assignment
from solver.kinematic_solve import with_kinematics
from solver.linear import solve_linear
from solver.outliers import (
    OUTLIER_FLOOR_PX,
    OUTLIER_SIGMA,
    out_of_line,
    robust_linear,
    worst_outlier,
)
from solver.pnp import solve_pnp
from solver.problem import (
    CalibrationError,
    Detection,
    HandEyeProblem,
    HandEyeResult,
    Intrinsics,
    Rejection,
    Sample,
    TargetSpec,
    mount_motion,
)
from solver.projection import project_points
from solver.quality import (
    overall_residuals,
    predicted_camera_target,
    reprojection_errors,
    sample_quality,
)
from solver.refine import (
    NoiseModel,
    RefineResult,
    intrinsics_prior_sigma,
    refine,
    sandwich_covariance,
)
from solver.robot_error import absorb_systematic, field_rms, position_field_basis
from solver.targets import target_points
from solver.transforms import Array, invert_transform, is_rigid_transform, se3_log
from solver.uncertainty import uncertainty_from_covariance, with_robot_accuracy

LOO_BELOW = 12
"""Up to this many used samples the robot-prior choice is leave-one-out."""

GROSS_FACTOR = 10.0
"""A sample whose chain residual at the robust start is more than this many
times the median is held aside from the first refinement (a stale frame, a
wrong detection); on the real datasets the largest ratio is 14 (of 8 views)
and mostly below 6, a stale frame's is in the hundreds."""


@dataclass
class SolveOptions:
    """How :func:`calibrate` solves.

    Attributes
    ----------
    refine : refine the closed-form solution on the image corners.
    model_robot_noise : give every sample a flange-pose correction held by a
        prior whose scale is estimated (False: robot poses taken as exact).
    refine_intrinsics : also estimate fx, fy, cx, cy and the distortion; ``"auto"``
        does so only when the corners fit clearly better with them free and
        held-out views are predicted better (:func:`select_intrinsics_refinement`).
    loss : robust loss of the refinement (``linear``, ``soft_l1``, ``huber``,
        ``cauchy``, ``arctan``), on residuals whitened by their noise scale.
    f_scale : where the robust loss departs from least squares [noise sigmas].
    outlier_sigma : a sample is rejected when its reprojection RMS is more
        than this many robust sigmas (1.4826 MAD) above the median (and more
        than 2.5x the median).
    max_outlier_fraction : never reject more than this share of the usable samples.
    min_samples : fewest usable samples to solve with (at least 3).
    reject_outliers : run the outlier rejection.
    noise : start values of the noise scales (estimated unless ``estimate_noise`` is False).
    estimate_noise : estimate the noise scales by variance component estimation.
    min_axis_spread_deg : the relative rotation axes must spread at least this much.
    robot_prior : ``"auto"`` chooses the robot-prior scale by cross-validation
        (:func:`select_robot_prior`; with 12 samples or fewer only when the
        estimated robot noise is implausibly large, see
        ``prior_choice_min_robot_noise_mm``); ``"estimated"`` keeps the scales
        estimated by variance components.
    min_samples_for_selection : fewest used samples for the ``"auto"`` choice.
    prior_selection_min_z : paired standard errors by which a weaker robot prior
        must predict held-out views better to be chosen (:func:`choose_prior_factor`);
        None: :func:`default_prior_min_z` of the number of used samples.
    prior_choice_min_robot_noise_mm, prior_choice_min_robot_noise_deg : with
        :data:`LOO_BELOW` samples or fewer, a weaker robot prior is considered
        only when the estimated robot noise exceeds one of these (per axis).
        An arm's reported pose is off by at most about 1 mm (absolute
        accuracy; repeatability is 0.03-0.1 mm); a larger estimate says the
        robot-noise model is absorbing some other misfit, and held-out views
        are then the better judge (of the 28 training sets of 6 views of
        each real ViSP set, all eye-in-hand ones estimate 2.6-3.6 mm and
        keep the choice, and 23 eye-to-hand ones). Below them, leave-one-out picks a
        weaker prior by chance: on the simulated cells with 6 and 10
        planned stations (random robot error, and the as-built arm of
        ``service.sim``), in 10-55 % of the runs, multiplying the RMS
        rotation error by up to about 5 with no better prediction of new
        views.
    robot_accuracy_mm, robot_accuracy_deg : the arm's absolute accuracy (1 sigma
        per axis), added to the reported uncertainty as a systematic term
        (:func:`solver.uncertainty.with_robot_accuracy`).
    kinematics : the arm's kinematic error model when the samples carry joints
        (:mod:`solver.kinematic_solve`): ``"auto"`` uses it when a
        likelihood-ratio test says the arm is not the controller's model,
        ``"on"`` always, ``"off"`` never.
    robot_error : ``"gates"`` (default): the robot's pose error is random, and
        the prior choice of step 6 trusts the poses more when held-out views
        say so; ``"field"``: one model with a random and a systematic part
        (:mod:`solver.robot_error`), every scale by variance components, the
        systematic part the transforms can carry handed to them, and no
        prior choice (a declared repeatability bounds the random part from
        below). Not yet the default: see ``benchmarks/accuracy.py``.
    robot_repeatability_mm : the arm's pose repeatability as its datasheet
        gives it (ISO 9283 RP, "±" mm; 0: not declared). No arm returns to a
        pose better than this, so a weaker robot prior is not considered
        whose translation scale falls below the per-axis sigma it implies
        (:func:`allowed_prior_factors`).
    """

    refine: bool = True
    model_robot_noise: bool = True
    refine_intrinsics: bool | str = "auto"
    loss: str = "soft_l1"
    outlier_sigma: float = OUTLIER_SIGMA
    max_outlier_fraction: float = 0.3
    min_samples: int = 3
    f_scale: float = 3.0
    reject_outliers: bool = True
    noise: NoiseModel | None = None
    estimate_noise: bool = True
    min_axis_spread_deg: float = 2.0
    robot_prior: str = "auto"
    min_samples_for_selection: int = 6
    prior_selection_min_z: float | None = None
    prior_choice_min_robot_noise_mm: float = 1.0
    prior_choice_min_robot_noise_deg: float = 0.1
    robot_accuracy_mm: float = 0.0
    robot_accuracy_deg: float = 0.0
    robot_repeatability_mm: float = 0.0
    kinematics: str = "auto"
    robot_error: str = "gates"

    def __post_init__(self) -> None:
        if self.robot_error not in ("gates", "field"):
            raise ValueError(f"robot_error must be 'gates' or 'field', got {self.robot_error!r}")
        if self.kinematics not in ("auto", "on", "off"):
            raise ValueError(f"kinematics must be 'auto', 'on' or 'off', got "
                             f"{self.kinematics!r}")
        if self.refine_intrinsics not in (True, False, "auto"):
            raise ValueError(f"refine_intrinsics must be true, false or 'auto', got "
                             f"{self.refine_intrinsics!r}")
        if self.robot_repeatability_mm < 0:
            raise ValueError(f"robot_repeatability_mm must be >= 0, got "
                             f"{self.robot_repeatability_mm!r}")
        if self.robot_prior not in ("auto", "estimated"):
            raise ValueError(f"robot_prior must be 'auto' or 'estimated', got "
                             f"{self.robot_prior!r}")


@dataclass
class _Obs:
    """A usable sample: its motion, measured target pose and corners."""

    sample: Sample
    M: Array
    C: Array
    detection: Detection
    virtual: bool
    ambiguous: bool


def _virtual_detection(C: Array, intrinsics: Intrinsics, target: TargetSpec | None) -> Detection:
    """Corners a pose-only sample would show: the target's features projected with ``C``."""
    if target is not None:
        try:
            ids, pts = target_points(target)
        except ValueError:
            ids, pts = None, None
    else:
        ids, pts = None, None
    if pts is None:
        g = np.linspace(0.0, 0.1, 3)
        xx, yy = np.meshgrid(g, g)
        pts = np.stack([xx.ravel(), yy.ravel(), np.zeros(9)], axis=1)
        ids = np.arange(9)
    return Detection(corners_px=project_points(pts, C, intrinsics), points_target_m=pts, ids=ids)


def prepare_samples(problem: HandEyeProblem) -> tuple[list[_Obs], list[Rejection]]:
    """Usable samples (with ``C_i`` and corners) and the rejections of the others."""
    obs: list[_Obs] = []
    rejected: list[Rejection] = []
    for s in problem.samples:
        if not is_rigid_transform(np.asarray(s.T_base_flange, dtype=float), tol=1e-5):
            rejected.append(Rejection(s.index, "robot pose is not a rigid transform"))
            continue
        det = s.detection
        if det is None and s.T_camera_target is None:
            rejected.append(Rejection(s.index, "target not found in the image"))
            continue
        if det is not None and len(det) < 4:
            rejected.append(
                Rejection(s.index, f"only {len(det)} target points detected (need at least 4)")
            )
            continue
        ambiguous = False
        if s.T_camera_target is not None:
            C = np.asarray(s.T_camera_target, dtype=float)
        else:
            try:
                pnp = solve_pnp(det, problem.intrinsics)
            except CalibrationError as exc:
                rejected.append(Rejection(s.index, f"target pose not found: {exc}"))
                continue
            C, ambiguous = pnp.T_camera_target, pnp.ambiguous
        virtual = det is None
        if virtual:
            det = _virtual_detection(C, problem.intrinsics, problem.target)
        M = mount_motion(problem.setup, s.T_base_flange)
        obs.append(_Obs(sample=s, M=M, C=C, detection=det, virtual=virtual, ambiguous=ambiguous))
    return obs, rejected


def check_minimum_data(n_usable: int, n_total: int, rejected: list[Rejection],
                       min_samples: int) -> None:
    """Raise :class:`CalibrationError` when fewer than ``min_samples`` samples are usable."""
    need = max(3, int(min_samples))
    if n_usable >= need:
        return
    why = ""
    if rejected:
        reasons = sorted({r.reason for r in rejected})
        why = f"; {len(rejected)} rejected ({'; '.join(reasons[:3])})"
    raise CalibrationError(
        f"need at least {need} usable samples with the target seen, got {n_usable} "
        f"of {n_total}{why}: capture more robot poses with the target in view"
    )


def relative_rotation_axes(motions: list[Array], min_angle_deg: float = 0.5) -> tuple[Array, float]:
    """Unit axes of the relative rotations ``R_j R_i^T`` (all pairs) above ``min_angle_deg``,
    and the largest relative rotation angle [deg]."""
    R = np.array([np.asarray(M, dtype=float)[:3, :3] for M in motions])
    i, j = np.triu_indices(len(R), k=1)
    rel = R[j] @ np.transpose(R[i], (0, 2, 1))
    rv = Rotation.from_matrix(rel).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    if len(ang) == 0:
        return np.zeros((0, 3)), 0.0
    keep = ang > np.radians(min_angle_deg)
    return rv[keep] / ang[keep, None], float(np.degrees(ang.max()))


def check_motion_diversity(motions: list[Array], min_spread_deg: float = 2.0) -> float:
    """Raise :class:`CalibrationError` unless the robot rotated about two different axes.

    With all relative rotations about parallel axes (or no rotation at all) the
    calibration is not unique. Returns the spread [deg]: the largest angle
    between a relative rotation axis and their principal axis.
    """
    axes, max_angle = relative_rotation_axes(motions)
    if len(axes) == 0:
        raise CalibrationError(
            f"the tool orientation barely changes between samples (largest relative rotation "
            f"{max_angle:.2f} deg): tilt the tool by 15-45 deg between stations, "
            "about different axes"
        )
    _, _, vt = np.linalg.svd(axes, full_matrices=False)
    cosang = np.clip(np.abs(axes @ vt[0]), 0.0, 1.0)
    spread = float(np.degrees(np.arccos(cosang).max()))
    if spread < min_spread_deg:
        raise CalibrationError(
            f"all relative rotations between samples are about parallel axes (spread "
            f"{spread:.2f} deg): the calibration is then not unique — rotate the tool about "
            "at least two different axes"
        )
    return spread


def _noise_dict(fit: RefineResult, estimated: NoiseModel, selection: PriorSelection | None,
                intrinsics_choice: IntrinsicsSelection | None = None) -> dict[str, float]:
    """Noise figures of the result: the estimated scales, the robot-prior factor
    the solve used, the final variance factor and, when chosen, the
    intrinsics choice (its likelihood ratio and the held-out RMS with the
    given and the refined intrinsics)."""
    out = {
        "pixel_px": float(estimated.sigma_px),
        "robot_rotation_deg": float(np.degrees(estimated.sigma_robot_rot_rad)),
        "robot_translation_mm": float(1000.0 * estimated.sigma_robot_trans_m),
        "variance_factor": float(fit.variance_factor),
    }
    if fit.systematic is not None and fit.systematic.size:
        rot, trans = field_rms(fit.systematic)
        out["robot_systematic_rotation_deg"] = float(np.degrees(rot))
        out["robot_systematic_translation_mm"] = 1000.0 * trans
    if selection is not None:
        out["robot_prior_factor"] = float(selection.factor)
        if selection.specification_p is not None:
            out["robot_prior_specification_p"] = selection.specification_p
        for lam, rms in selection.cv_rms_px.items():
            out[f"cv_rms_px_prior_{lam:g}"] = float(rms)
    if intrinsics_choice is not None:
        out["intrinsics_refined"] = float(intrinsics_choice.refined)
        out["intrinsics_likelihood_ratio"] = intrinsics_choice.likelihood_ratio
        for name, rms in intrinsics_choice.cv_rms_px.items():
            out[f"cv_rms_px_intrinsics_{name}"] = float(rms)
    return out


def _fit(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics, X0: Array,
         Y0: Array, opts: SolveOptions) -> RefineResult:
    args = (
        problem.setup,
        [o.sample.T_base_flange for o in obs],
        [o.detection.points_target_m for o in obs],
        [o.detection.corners_px for o in obs],
    )
    if not opts.refine:
        lin = solve_linear([o.M for o in obs], [o.C for o in obs])
        return refine(*args, intrinsics, lin.X, lin.Y, model_robot_noise=False,
                      loss=opts.loss, f_scale=opts.f_scale, iterate=False)
    basis = rot = None
    if opts.robot_error == "field" and opts.model_robot_noise:
        field = position_field_basis(args[1])
        basis, rot = field.basis, field.rotational
    return refine(
        *args, intrinsics, X0, Y0,
        model_robot_noise=opts.model_robot_noise,
        refine_intrinsics=opts.refine_intrinsics,
        loss=opts.loss, f_scale=opts.f_scale,
        noise=opts.noise, estimate_noise=opts.estimate_noise,
        systematic_basis=basis, systematic_rot=rot,
        robot_trans_floor_m=(1e-3 * opts.robot_repeatability_mm / ISO9283_RP_PER_SIGMA
                             if basis is not None else 0.0),
    )


def _thin(detection: Detection, max_points: int) -> Detection:
    """At most ``max_points`` of a detection's features, spread evenly over its list."""
    n = len(detection)
    if n <= max_points:
        return detection
    idx = np.unique(np.linspace(0, n - 1, max_points).round().astype(int))
    return Detection(detection.corners_px[idx], detection.points_target_m[idx],
                     detection.ids[idx])


@dataclass
class PriorSelection:
    """Outcome of choosing the robot-prior scale by cross-validation.

    Attributes
    ----------
    factor : chosen multiplier of the estimated robot noise scales (0: robot
        poses taken as exact).
    cv_rms_px : ``{factor: held-out reprojection RMS [px]}`` of every candidate
        (empty: no candidate was scored, see :func:`_prior_choice_warranted`).
    specification_p : p-value of :func:`prior_change_statistic` for the
        factor the held-out views chose (None: not tested).
    """

    factor: float
    cv_rms_px: dict[float, float]
    specification_p: float | None = None


LOG_Z_SHARE = 0.5
"""Share of ``min_z`` a weaker prior must also reach on the per-view log error ratios."""


ISO9283_RP_PER_SIGMA = 3.62
"""ISO 9283 pose repeatability over the per-axis sigma of an isotropic 3-D
Gaussian position error: ``RP = mean + 3 sd`` of the distance to the mean
position, and that distance is ``sigma`` times a chi variable with 3 degrees
of freedom (mean 1.596, sd 0.673)."""

PRIOR_FACTORS = (1.0, 0.3, 0.1, 0.03, 0.0)
"""Multipliers of the estimated robot noise scales :func:`select_robot_prior` tries."""


def choose_prior_factor(per_view_mse: dict[float, Array], min_z: float = 1.0) -> float:
    """The robot-prior factor to use given each candidate's held-out per-view
    mean squared errors (same views in the same order for every candidate).

    The largest factor is the reference (the estimated noise). Another factor
    qualifies when it predicts the held-out views better by both of two paired
    tests: its mean improvement of the squared error is at least ``min_z``
    standard errors, and its mean log error ratio at least ``LOG_Z_SHARE *
    min_z``. The first weighs views by their error, as the held-out RMS does;
    the second counts every view alike, so that a fit which predicts the badly
    predicted views a little better while making well predicted views many
    times worse (a fluke of few views, seen on synthetic scenes) does not
    qualify. Of the qualifying factors, the largest within one standard error
    of the best is returned.
    """
    reference = max(per_view_mse)
    n = len(per_view_mse[reference])
    floor = 1e-12 * max(float(np.max(v)) for v in per_view_mse.values()) + 1e-300
    mse = {lam: np.asarray(v, dtype=float) for lam, v in per_view_mse.items()}
    log_mse = {lam: np.log(v + floor) for lam, v in mse.items()}

    def z(values: dict[float, Array], lam: float, than: float) -> float:
        d = values[than] - values[lam]
        se = float(np.std(d, ddof=1) / np.sqrt(n)) if n > 1 else 0.0
        return float(np.mean(d) / se) if se > 0 else 0.0

    qualifying = [lam for lam in per_view_mse
                  if lam != reference and z(mse, lam, reference) >= min_z
                  and z(log_mse, lam, reference) >= LOG_Z_SHARE * min_z]
    if not qualifying:
        return reference
    best = min(qualifying, key=lambda lam: float(np.mean(mse[lam])))
    return max(lam for lam in qualifying if z(mse, best, lam) <= 1.0)


def _robot_scaled(noise: NoiseModel, factor: float) -> NoiseModel:
    """``noise`` with both robot scales multiplied by ``factor``."""
    return NoiseModel(noise.sigma_px, noise.sigma_robot_rot_rad * factor,
                      noise.sigma_robot_trans_m * factor)


def _fold_fit_args(problem: HandEyeProblem, obs: list[_Obs], pts: list[Detection],
                   train: list[int], intrinsics: Intrinsics, X0: Array, Y0: Array) -> tuple:
    return (problem.setup, [obs[i].sample.T_base_flange for i in train],
            [pts[i].points_target_m for i in train], [pts[i].corners_px for i in train],
            intrinsics, X0, Y0)


def heldout_view_mse(
    obs: list[_Obs],
    fit_fold: Callable[[list[int], list[Detection]], RefineResult],
    k: int = 4,
    max_points: int = 60,
    loo_below: int = LOO_BELOW,
) -> Array:
    """Held-out mean squared reprojection error [px^2] of every view.

    Up to ``loo_below`` samples the folds are leave-one-out, otherwise ``k``
    seeded folds. ``fit_fold(train, detections)`` fits the samples ``train``
    given every sample's detection thinned to at most ``max_points`` corners
    (spread over the target); held-out views are predicted from their
    reported robot poses with the fit's intrinsics and scored on all their
    corners.
    """
    n = len(obs)
    k = n if n <= loo_below else min(k, n)
    folds = fold_assignment(n, k, seed=0)
    pts = [_thin(o.detection, max_points) for o in obs]
    errs = np.zeros(n)
    for f in range(k):
        train = [i for i, g in enumerate(folds) if g != f]
        fit = fit_fold(train, pts)
        for i in (i for i, g in enumerate(folds) if g == f):
            C = predicted_camera_target(fit.X, fit.Y, obs[i].M)
            e = reprojection_errors(obs[i].detection, C, fit.intrinsics)
            errs[i] = float(np.mean(np.sum(e**2, axis=1)))
    return errs


def _fold_refit(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics, X0: Array,
                Y0: Array, noise: NoiseModel, factor: float, opts: SolveOptions,
                refine_intrinsics: bool = False):
    """A light ``fit_fold`` for :func:`heldout_view_mse`: the robot prior
    scaled by ``factor`` (0: robot exact, pixel scale re-estimated)."""
    def fit_fold(train: list[int], pts: list[Detection]) -> RefineResult:
        args = _fold_fit_args(problem, obs, pts, train, intrinsics, X0, Y0)
        if factor == 0.0:
            return refine(*args, model_robot_noise=False, refine_intrinsics=refine_intrinsics,
                          loss=opts.loss, f_scale=opts.f_scale, noise=noise,
                          max_vce_iterations=3, polish=False, max_iterations=5)
        scaled = _robot_scaled(noise, factor)
        return refine(*args, model_robot_noise=True, refine_intrinsics=refine_intrinsics,
                      loss=opts.loss, f_scale=opts.f_scale, noise=scaled, estimate_noise=False,
                      polish=False, max_iterations=5)
    return fit_fold


def _fixed_noise_fit(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
                     X0: Array, Y0: Array, noise: NoiseModel, factor: float,
                     opts: SolveOptions, refine_intrinsics: bool) -> RefineResult:
    """A light fit of all samples with the noise scales held (robot prior
    scaled by ``factor``, 0: robot exact), so that square sums compare."""
    args = _fold_fit_args(problem, obs, [o.detection for o in obs], list(range(len(obs))),
                          intrinsics, X0, Y0)
    scaled = _robot_scaled(noise, factor)
    return refine(*args, model_robot_noise=factor > 0.0, refine_intrinsics=refine_intrinsics,
                  loss=opts.loss, f_scale=opts.f_scale, noise=scaled, estimate_noise=False,
                  polish=False, max_iterations=5)


def select_robot_prior(
    problem: HandEyeProblem,
    obs: list[_Obs],
    intrinsics: Intrinsics,
    X0: Array,
    Y0: Array,
    noise: NoiseModel,
    opts: SolveOptions,
    factors: tuple[float, ...] = PRIOR_FACTORS,
    k: int = 4,
    max_points: int = 60,
    loo_below: int = LOO_BELOW,
    min_z: float = 1.0,
) -> PriorSelection:
    """Choose how strongly the robot prior holds the flange corrections.

    The estimated robot noise scales are multiplied by each of ``factors``
    (0 = robot exact) and every candidate is scored by k-fold held-out
    reprojection RMS (views predicted from their reported robot poses,
    :func:`heldout_view_mse`). A weaker prior than the estimated noise
    (factor < 1) is chosen only when it predicts better by at least ``min_z``
    paired standard errors (:func:`choose_prior_factor`). That happens when
    the robot's pose error is systematic (repeatable, pose-dependent) rather
    than random; with random errors the estimated scales, the
    maximum-likelihood model, are kept. The fold fits start from ``X0``, ``Y0``.
    """
    per_view = {
        lam: heldout_view_mse(obs, _fold_refit(problem, obs, intrinsics, X0, Y0, noise, lam, opts),
                              k=k, max_points=max_points, loo_below=loo_below)
        for lam in factors
    }
    chosen = choose_prior_factor(per_view, min_z)
    cv = {lam: float(np.sqrt(np.mean(e))) for lam, e in per_view.items()}
    return PriorSelection(factor=chosen, cv_rms_px=cv)


INTRINSICS_TEST_LEVEL = 1e-3
"""False-alarm rate of the likelihood-ratio test that the given intrinsics are wrong."""


@dataclass
class IntrinsicsSelection:
    """Outcome of choosing whether to refine the intrinsics.

    Attributes
    ----------
    refined : the intrinsics are refined jointly.
    cv_rms_px : held-out reprojection RMS [px] with the ``given`` and the
        ``refined`` intrinsics.
    likelihood_ratio : drop of the whitened square sum of the full-data fit
        when the intrinsics are refined, in units of its variance factor;
        chi-square with as many degrees of freedom as intrinsic parameters
        when the given intrinsics are right.
    """

    refined: bool
    cv_rms_px: dict[str, float]
    likelihood_ratio: float


def select_intrinsics_refinement(
    problem: HandEyeProblem,
    obs: list[_Obs],
    intrinsics: Intrinsics,
    X0: Array,
    Y0: Array,
    noise: NoiseModel,
    factor: float,
    opts: SolveOptions,
    min_z: float = 1.0,
    level: float = INTRINSICS_TEST_LEVEL,
    test_factor: float | None = None,
) -> IntrinsicsSelection:
    """Choose whether to refine the intrinsics jointly with the unknowns.

    Refinement adds nine unknowns (fisheye: eight), so it is chosen only when
    the data show the given intrinsics to be wrong by two tests:

    - the corners fit clearly better: the likelihood-ratio statistic of the
      full-data fits, with the robot prior scaled by ``test_factor``
      (default ``factor``), exceeds the chi-square quantile at ``level``. A
      lens model that is off distorts the pattern within each view, which no
      change of pose can absorb. The test is only as good as its noise
      model: with the robot taken as exact, random robot error shows in the
      corners, and refined intrinsics absorb part of it.
    - held-out views, with the robot prior scaled by ``factor``, are
      predicted better by the paired tests of :func:`choose_prior_factor`
      at ``min_z`` (:func:`heldout_view_mse`).

    On synthetic scenes with exact intrinsics and a 30 % systematic robot
    error the held-out test alone picked refinement in 3 of 24 scenes, each
    time at 4x the camera error; the likelihood ratio stayed at most 21
    there and was 23-1091 on the folds of the real ViSP sets.
    """
    lr_factor = factor if test_factor is None else test_factor
    full = {refined: _fixed_noise_fit(problem, obs, intrinsics, X0, Y0, noise, lr_factor, opts,
                                      refined)
            for refined in (False, True)}
    given, free = full[False], full[True]
    lr = float(given.dof * given.variance_factor - free.dof * free.variance_factor)
    lr /= max(free.variance_factor, 1e-300)
    significant = lr > float(chi2.ppf(1.0 - level, len(intrinsics_prior_sigma(intrinsics))))
    per_view = {
        refined: heldout_view_mse(obs, _fold_refit(
            problem, obs, intrinsics, X0, Y0, noise, factor, opts, refine_intrinsics=refined))
        for refined in (False, True)
    }
    cv_better = choose_prior_factor({1.0: per_view[False], 0.0: per_view[True]}, min_z) == 0.0
    return IntrinsicsSelection(
        refined=significant and cv_better,
        cv_rms_px={"given": float(np.sqrt(np.mean(per_view[False]))),
                   "refined": float(np.sqrt(np.mean(per_view[True])))},
        likelihood_ratio=lr,
    )


def default_prior_min_z(n_samples: int, loo_below: int = LOO_BELOW, few: float = 0.0,
                        many: float = 2.0) -> float:
    """Evidence :func:`choose_prior_factor` asks of a weaker robot prior [paired
    standard errors], given the number of used samples.

    With more than ``loo_below`` samples (k-fold selection) the estimated
    scales are the maximum-likelihood model and a weaker prior must beat them
    clearly (``many``): among five candidates a one-sigma margin is often
    reached by chance, and on synthetic scenes such picks cost accuracy. With
    fewer (leave-one-out) the choice is only asked when the estimated robot
    noise is implausibly large (:func:`_prior_choice_warranted`), so that the
    estimated model is suspect already, and any held-out gain counts
    (``few``). Measured over all 105 fold splits of the 8-view ViSP sets:
    ``few`` 0, 0.5 and 1 give 7.93, 7.99 and 8.13 px eye-in-hand and 9.60,
    9.62 and 9.62 px eye-to-hand (the value was chosen on these sets, the
    only real ones with so few views).
    """
    return few if n_samples <= loo_below else many


def _refit_with_prior(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
                      X0: Array, Y0: Array, noise: NoiseModel, factor: float,
                      opts: SolveOptions) -> RefineResult:
    """Refit with the robot prior scaled by ``factor`` (0: robot exact); the
    pixel scale is re-estimated, the robot scales kept fixed."""
    args = (problem.setup, [o.sample.T_base_flange for o in obs],
            [o.detection.points_target_m for o in obs], [o.detection.corners_px for o in obs],
            intrinsics, X0, Y0)
    if factor == 0.0:
        return refine(*args, model_robot_noise=False, refine_intrinsics=opts.refine_intrinsics,
                      loss=opts.loss, f_scale=opts.f_scale, noise=noise)
    scaled = _robot_scaled(noise, factor)
    fit = refine(*args, model_robot_noise=True, refine_intrinsics=opts.refine_intrinsics,
                 loss=opts.loss, f_scale=opts.f_scale, noise=scaled, estimate_noise=False)
    return fit


PRIOR_TEST_LEVEL = 1e-3
"""False-alarm rate of the test that the estimated robot noise is the wrong
model (:func:`prior_change_statistic`), asked of a weaker prior chosen by k-fold.

Not asked with leave-one-out (12 samples or fewer): there the test cannot
tell a systematic robot error from chance. On the ViSP folds of 6 views,
where held-out views favour the weaker prior, its p-value was 0.04-0.37;
on 6 and 10 planned synthetic stations with random robot error, 0.0002-0.7.
The real KUKA folds (21 views) give about 1e-13."""


def prior_change_statistic(estimated_fit: RefineResult, weaker_fit: RefineResult
                           ) -> tuple[float, int]:
    """Hausman statistic of the move of ``X``, ``Y`` from the fit under the
    estimated robot noise to a fit with a weaker robot prior.

    If the robot's pose error is random at the estimated scales, the first
    fit is the efficient estimate and the second is consistent but noisier,
    so their difference ``d`` (right twists of ``X`` and ``Y``) has covariance
    ``V_weaker - V_estimated`` (both under the estimated noise; the weaker
    fit's is the sandwich). ``H = dᵀ (V_weaker - V_estimated)⁺ d`` is then
    chi-square with as many degrees of freedom as that difference has
    positive eigenvalues; a large ``H`` says the estimated noise model is
    wrong (a systematic robot error moves the estimate).

    Returns
    -------
    (H, degrees of freedom); (0, 0) when a covariance is not finite (no test).
    """
    d = np.concatenate([
        se3_log(invert_transform(estimated_fit.X) @ weaker_fit.X),
        se3_log(invert_transform(estimated_fit.Y) @ weaker_fit.Y),
    ])
    V = weaker_fit.covariance[:12, :12] - estimated_fit.covariance[:12, :12]
    if not (np.all(np.isfinite(V)) and np.all(np.isfinite(d))):
        return 0.0, 0
    w, U = np.linalg.eigh(0.5 * (V + V.T))
    keep = w > 1e-9 * max(float(w[-1]), 1e-300)
    z = U[:, keep].T @ d
    return float(np.sum(z**2 / w[keep])), int(np.count_nonzero(keep))


def allowed_prior_factors(estimated: NoiseModel, repeatability_mm: float,
                          factors: tuple[float, ...] = PRIOR_FACTORS) -> tuple[float, ...]:
    """The robot-prior factors worth trying for an arm of this repeatability.

    A factor scales the estimated robot noise; the scaled translation sigma
    must stay at or above the per-axis sigma of the arm's repeatability
    (``repeatability_mm / ISO9283_RP_PER_SIGMA``), which rules out robot
    poses taken as exact (factor 0) whenever a repeatability is declared.
    The estimated scales (factor 1) are always kept. On the simulated
    eye-in-hand cell with 15 planned stations, rendered images (corners
    good to 0.005 px) and the as-built arm, held-out views chose robot poses
    exact in 2 of 12 trials and ended 0.59-0.62 deg off; every factor from
    0.03 to 1 gave 0.015-0.018 deg RMS over the 12 trials, factor 0 gave 0.22 deg.

    Parameters
    ----------
    estimated : noise scales estimated by variance components.
    repeatability_mm : ISO 9283 pose repeatability ("±" mm); 0: no floor.
    factors : candidates, largest first.
    """
    floor_m = 1e-3 * float(repeatability_mm) / ISO9283_RP_PER_SIGMA
    if floor_m <= 0.0:
        return tuple(factors)
    return tuple(f for f in factors if f == 1.0 or f * estimated.sigma_robot_trans_m >= floor_m)


def _prior_choice_warranted(n_samples: int, estimated: NoiseModel, opts: SolveOptions) -> bool:
    """Whether held-out views are asked for a weaker robot prior: always with
    k-fold selection (more than :data:`LOO_BELOW` samples); with
    leave-one-out only when the estimated robot noise exceeds
    ``opts.prior_choice_min_robot_noise_mm`` or ``_deg`` (per axis)."""
    if n_samples > LOO_BELOW:
        return True
    return bool(1000.0 * estimated.sigma_robot_trans_m > opts.prior_choice_min_robot_noise_mm
                or np.degrees(estimated.sigma_robot_rot_rad)
                > opts.prior_choice_min_robot_noise_deg)


def _select_and_refit(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
                      fit: RefineResult, opts: SolveOptions
                      ) -> tuple[RefineResult, NoiseModel, PriorSelection | None]:
    """With ``robot_prior="auto"``, choose the robot-prior scale for a fit whose
    noise was estimated and refit with it (skipped for data that fit to
    numerical precision); with more than :data:`LOO_BELOW` samples the refit
    is kept only when :func:`prior_change_statistic` rejects the estimated
    noise at :data:`PRIOR_TEST_LEVEL`. Returns the fit, the estimated noise
    and the choice."""
    estimated = fit.noise
    exact_data = estimated.sigma_px < 1e-3 and estimated.sigma_robot_trans_m < 1e-7
    if (exact_data or not (opts.refine and opts.model_robot_noise and opts.robot_prior == "auto"
                           and len(obs) >= opts.min_samples_for_selection)):
        return fit, estimated, None
    factors = allowed_prior_factors(estimated, opts.robot_repeatability_mm)
    if len(factors) < 2 or not _prior_choice_warranted(len(obs), estimated, opts):
        return fit, estimated, PriorSelection(factor=1.0, cv_rms_px={})
    min_z = opts.prior_selection_min_z
    if min_z is None:
        min_z = default_prior_min_z(len(obs))
    selection = select_robot_prior(problem, obs, fit.intrinsics, fit.X, fit.Y, estimated, opts,
                                   factors=factors, min_z=min_z)
    if selection.factor == 1.0:
        return fit, estimated, selection
    weaker = _refit_at(problem, obs, intrinsics, fit, estimated, selection.factor, opts)
    if len(obs) <= LOO_BELOW:
        return weaker, estimated, selection
    statistic, dof = prior_change_statistic(fit, weaker)
    p = float(chi2.sf(statistic, dof)) if dof > 0 else 1.0
    if p > PRIOR_TEST_LEVEL:
        return fit, estimated, replace(selection, factor=1.0, specification_p=p)
    return weaker, estimated, replace(selection, specification_p=p)


def _refit_at(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
              fit: RefineResult, estimated: NoiseModel, factor: float,
              opts: SolveOptions) -> RefineResult:
    """Refit from ``fit`` with the robot prior scaled by ``factor``; away from
    the estimated scales (factor != 1) the covariance is the sandwich under
    the estimated noise (unless the robot is taken as exact by choice)."""
    fit = _refit_with_prior(problem, obs, intrinsics, fit.X, fit.Y, estimated, factor, opts)
    if factor == 1.0 or not opts.model_robot_noise:
        return fit
    cov = sandwich_covariance(
        problem.setup, [o.sample.T_base_flange for o in obs],
        [o.detection.points_target_m for o in obs], [o.detection.corners_px for o in obs],
        fit.intrinsics, fit.X, fit.Y, fit.corrections, fit.noise, estimated,
        robot_in_fit=factor > 0.0, refine_intrinsics=opts.refine_intrinsics,
        loss=opts.loss, f_scale=opts.f_scale,
    )
    return replace(fit, covariance=cov)


def _choose_intrinsics(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
                       fit: RefineResult, estimated: NoiseModel,
                       selection: PriorSelection | None, opts: SolveOptions
                       ) -> tuple[RefineResult, IntrinsicsSelection | None]:
    """With ``refine_intrinsics="auto"``, refit with the intrinsics refined when
    the corners under the estimated noise and the held-out views under the
    chosen robot prior say so (:func:`select_intrinsics_refinement`); skipped with
    fewer than ``min_samples_for_selection`` samples or target poses given
    without corners."""
    if (opts.refine_intrinsics != "auto" or not opts.refine
            or len(obs) < opts.min_samples_for_selection or any(o.virtual for o in obs)):
        return fit, None
    unselected = 1.0 if opts.model_robot_noise else 0.0
    factor = selection.factor if selection is not None else unselected
    choice = select_intrinsics_refinement(problem, obs, intrinsics, fit.X, fit.Y, estimated,
                                          factor, opts, test_factor=unselected)
    if choice.refined:
        fit = _refit_at(problem, obs, intrinsics, fit, estimated, factor,
                        replace(opts, refine_intrinsics=True))
    return fit, choice


def _choose_intrinsics_field(problem: HandEyeProblem, obs: list[_Obs], intrinsics: Intrinsics,
                             fit: RefineResult, opts: SolveOptions
                             ) -> tuple[RefineResult, IntrinsicsSelection | None]:
    """:func:`_choose_intrinsics` for the robot-error field: the test and the
    held-out views as there, the refit with the field."""
    if (opts.refine_intrinsics != "auto" or not opts.refine
            or len(obs) < opts.min_samples_for_selection or any(o.virtual for o in obs)):
        return fit, None
    choice = select_intrinsics_refinement(problem, obs, intrinsics, fit.X, fit.Y, fit.noise,
                                          1.0, opts, test_factor=1.0)
    if choice.refined:
        fit = _fit(problem, obs, intrinsics, fit.X, fit.Y,
                   replace(opts, refine_intrinsics=True, noise=fit.noise))
    return fit, choice


def _method_name(opts: SolveOptions, intrinsics_choice: IntrinsicsSelection | None = None
                 ) -> str:
    if not opts.refine:
        return "dual_quaternion"
    name = "dual_quaternion+refine"
    if opts.model_robot_noise:
        name += "+robot_noise"
    if intrinsics_choice is not None:
        refined = intrinsics_choice.refined
    else:
        refined = opts.refine_intrinsics is True
    if refined:
        name += "+intrinsics"
    return name


def calibrate(problem: HandEyeProblem, options: SolveOptions | None = None) -> HandEyeResult:
    """Solve ``X = T_cammount_camera`` and ``Y = T_tgtmount_target`` for a problem.

    Parameters
    ----------
    problem : setup, samples (robot poses with detections and/or target
        poses), intrinsics and target.
    options : how to solve (:class:`SolveOptions`; defaults when None).

    Returns
    -------
    HandEyeResult with residuals, uncertainty (largest-axis 1-sigma), per-sample
    quality of every sample that had a target pose (used or rejected as an
    outlier), the rejections with their reasons and the estimated noise scales.

    Raises
    ------
    CalibrationError : too few usable samples, or rotations about one axis only.
    """
    opts = options or SolveOptions()
    obs, rejected = prepare_samples(problem)
    check_minimum_data(len(obs), len(problem.samples), rejected, opts.min_samples)
    check_motion_diversity([o.M for o in obs], opts.min_axis_spread_deg)
    start = robust_linear([o.M for o in obs], [o.C for o in obs])
    X, Y = start.solution.X, start.solution.Y
    intr = problem.intrinsics
    active = list(range(len(obs)))
    outliers: list[int] = []
    max_reject = int(np.floor(opts.max_outlier_fraction * len(obs)))

    def rms_px(fit: RefineResult, i: int) -> float:
        return sample_quality(obs[i].sample.index, fit.X, fit.Y, obs[i].M, obs[i].C,
                              obs[i].detection, fit.intrinsics).reprojection_rms_px

    def floor_px(noise: NoiseModel) -> float:
        return max(OUTLIER_FLOOR_PX, 3.0 * np.sqrt(2.0) * noise.sigma_px)

    def next_outlier(fit: RefineResult, noise: NoiseModel) -> int | None:
        if (not opts.reject_outliers or len(outliers) >= max_reject
                or len(active) - 1 < max(3, opts.min_samples)):
            return None
        stats = np.array([rms_px(fit, i) for i in active])
        finding = worst_outlier(stats, threshold_sigma=opts.outlier_sigma,
                                floor=floor_px(noise))
        if finding is None:
            return None
        k = active.pop(finding.position)
        outliers.append(k)
        rejected.append(Rejection(obs[k].sample.index, finding.reason))
        return k

    auto_intrinsics = opts.refine_intrinsics == "auto"
    fixed = replace(opts, refine_intrinsics=False) if auto_intrinsics else opts
    held: list[int] = []
    if start.residuals is not None:
        gross = GROSS_FACTOR * float(np.median(start.residuals))
        if np.any(start.residuals > gross):
            held = [i for i in active if not start.inliers[i]]
    if (opts.refine and opts.reject_outliers and max_reject > 0 and held
            and len(obs) - len(held) >= max(3, opts.min_samples)):
        active = [i for i in active if i not in held]
        fit = _fit(problem, [obs[i] for i in active], intr, X, Y, fixed)
        X, Y = fit.X, fit.Y
        reference = np.array([rms_px(fit, i) for i in active])
        for rms, i in sorted(((rms_px(fit, i), i) for i in held), reverse=True):
            finding = None
            if len(outliers) < max_reject:
                finding = out_of_line(rms, reference, threshold_sigma=opts.outlier_sigma,
                                      floor=floor_px(fit.noise))
            if finding is None:
                active.append(i)
            else:
                outliers.append(i)
                rejected.append(Rejection(obs[i].sample.index, finding.reason))
        active.sort()
    field = opts.refine and opts.model_robot_noise and opts.robot_error == "field"
    selecting = (opts.refine and opts.model_robot_noise and opts.robot_prior == "auto"
                 and not field)
    while True:
        fit = _fit(problem, [obs[i] for i in active], intr, X, Y, fixed)
        X, Y = fit.X, fit.Y
        if field:
            vce_noise, selection = fit.noise, None
            if next_outlier(fit, fit.noise) is not None:
                continue
            break
        defer = selecting and len(active) == opts.min_samples_for_selection
        if not defer and next_outlier(fit, fit.noise) is not None:
            continue
        fit, vce_noise, selection = _select_and_refit(problem, [obs[i] for i in active], intr,
                                                      fit, fixed)
        X, Y = fit.X, fit.Y
        if defer:
            if next_outlier(fit, fit.noise) is not None:
                factor = selection.factor if selection is not None else 1.0
                fit = _refit_at(problem, [obs[i] for i in active], intr, fit, vce_noise,
                                factor, fixed)
                X, Y = fit.X, fit.Y
            break
        if len(active) <= LOO_BELOW or next_outlier(fit, vce_noise) is None:
            break
    if field:
        fit, intrinsics_choice = _choose_intrinsics_field(problem, [obs[i] for i in active],
                                                          intr, fit, opts)
        vce_noise = fit.noise
        X, Y = absorb_systematic(
            problem.setup, [obs[i].sample.T_base_flange for i in active],
            [obs[i].detection.points_target_m for i in active],
            fit.intrinsics, fit.X, fit.Y, fit.systematic)
    else:
        fit, intrinsics_choice = _choose_intrinsics(problem, [obs[i] for i in active], intr,
                                                    fit, vce_noise, selection, opts)
        X, Y = fit.X, fit.Y
    intr = fit.intrinsics
    for o in obs:
        if o.ambiguous and not o.virtual:
            guess = predicted_camera_target(X, Y, o.M)
            o.C = solve_pnp(o.detection, intr, T_camera_target_guess=guess).T_camera_target
    used = [obs[i] for i in active]
    shown = sorted(active + outliers, key=lambda i: obs[i].sample.index)
    quality = {
        i: sample_quality(obs[i].sample.index, X, Y, obs[i].M, obs[i].C,
                          None if obs[i].virtual else obs[i].detection, intr)
        for i in shown
    }
    residuals = overall_residuals(
        [quality[i] for i in active],
        [0 if obs[i].virtual else len(obs[i].detection) for i in active],
    )
    result = HandEyeResult(
        setup=problem.setup,
        X=X,
        Y=Y,
        intrinsics=intr,
        samples_used=[o.sample.index for o in used],
        samples_rejected=sorted(rejected, key=lambda r: r.index),
        residuals=residuals,
        uncertainty=with_robot_accuracy(
            uncertainty_from_covariance(fit.covariance, X, Y),
            opts.robot_accuracy_mm, opts.robot_accuracy_deg,
        ),
        per_sample=[quality[i] for i in shown],
        method=_method_name(opts, intrinsics_choice),
        noise=_noise_dict(fit, vce_noise, selection, intrinsics_choice),
    )
    if opts.kinematics == "off" or not opts.refine:
        return result
    return with_kinematics(problem, [o.sample for o in used], result,
                           opts.kinematics, opts.robot_accuracy_mm, result.noise)
