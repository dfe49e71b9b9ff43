"""The kinematic error model in a solve: from a transform-only result to one that
knows the arm (:func:`with_kinematics`, called by :func:`solver.calibrate.calibrate`).

With joints for every used sample and the arm's kinematics in the problem,
the arm's deviation from the controller's kinematics is estimated with the
two transforms (:mod:`solver.kinematic_fit`). When it is used (``on``, or
``auto`` and the likelihood-ratio test says the arm is not the controller's
model), the result's camera pose becomes the one that minimises the
predicted touch error over the task volume under the controller's own
kinematics (:func:`solver.touch.task_transform`), and the estimate in the
physical arm's frame goes under ``kinematics`` with the parameters, their
1-sigmas and what was held. Otherwise the result stays the transform-only one
and ``kinematics`` says why.

The intrinsics are chosen again under the kinematic model. The transform-only
solve sees the arm's systematic error as misfit, and refined intrinsics absorb
part of it (a focal length a few pixels off, a camera pose a millimetre off
along its axis). So when that solve chose to refine them, the arm is fitted
with the given and with the refined intrinsics, under one noise model, and
the refined ones are kept only when the likelihood-ratio test of
:func:`solver.calibrate.select_intrinsics_refinement` (its level, one degree
of freedom per refined intrinsic) still prefers them with the arm modelled.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.stats import chi2

from solver.kinematic_fit import KinematicProblem, KinematicResult, check_joints, fit_kinematics
from solver.kinematic_model import ArmGeometry, default_priors, parameter_names
from solver.problem import (
    CalibrationError,
    HandEyeProblem,
    HandEyeResult,
    Intrinsics,
    Sample,
    unknown_names,
)
from solver.refine import intrinsics_prior_sigma
from solver.touch import task_of_samples, task_transform
from solver.transforms import transform_to_pose

KINEMATICS_MODES = ("auto", "on", "off")
DEFAULT_ACCURACY_MM = 0.5
"""Prior 1-sigma of the arm's link errors when no accuracy is declared [mm]."""

INTRINSICS_TEST_LEVEL = 1e-3
"""False-alarm rate of the test that keeps refined intrinsics under the kinematic model
(the transform-only choice's level, :data:`solver.calibrate.INTRINSICS_TEST_LEVEL`)."""

KINEMATICS_SCHEMA = "handeye-kinematics/1"
KINEMATICS_SCHEMA_VERSION = 1
"""The version of the result JSON's ``kinematics`` block (its keys and their meaning,
docs/dataset-format.md). A block without ``schema`` is a version 1 block written before
the field was added; a later major version is refused by :func:`physical_arm_of`."""


def kinematics_block(setup: str, kr: KinematicResult, mode: str, arm_dict: dict) -> dict:
    """The ``kinematics`` block of the result JSON (without the task part)."""
    x_name, y_name = unknown_names(setup)
    k = len(kr.free)
    return {
        "schema": KINEMATICS_SCHEMA,
        "schema_version": KINEMATICS_SCHEMA_VERSION,
        "mode": mode,
        "used": bool(kr.used),
        "reason": kr.reason,
        "likelihood_ratio": float(kr.statistic),
        "dof": int(kr.dof),
        "p_value": float(kr.p_value),
        "arm": arm_dict,
        x_name: np.asarray(kr.X).tolist(),
        y_name: np.asarray(kr.Y).tolist(),
        f"{x_name}_ur_pose": transform_to_pose(kr.X).tolist(),
        "parameters": {kr.names[j]: {"value": float(kr.theta[j]) if kr.used else 0.0,
                                     "sigma": float(kr.sigma[j])} for j in kr.free},
        "held": [{"name": h.name, "reason": h.reason} for h in kr.held],
        "correlations": {"names": [kr.names[j] for j in kr.free],
                         "matrix": np.round(kr.correlations, 4).tolist() if k else []},
        "noise": {"pixel_px": kr.sigma_px,
                  "robot_rotation_deg": float(np.degrees(kr.sigma_robot_rot_rad)),
                  "robot_translation_mm": 1000.0 * kr.sigma_robot_trans_m},
    }


def with_kinematics(problem: HandEyeProblem, samples: list[Sample], result: HandEyeResult,
                    mode: str, accuracy_mm: float, noise: dict[str, float]) -> HandEyeResult:
    """``result`` with the kinematic error model applied (see the module docstring).

    Parameters
    ----------
    problem : the solve's problem (``arm`` and ``task`` may be None).
    samples : the samples the solve used.
    result : the transform-only result.
    mode : ``auto`` | ``on`` | ``off``.
    accuracy_mm : the arm's declared absolute accuracy (0: not declared).
    noise : the transform-only fit's noise scales (start values).

    Raises
    ------
    CalibrationError : joints that contradict the reported poses (naming the
        sample), or ``on`` without joints or an arm model.
    """
    if mode not in KINEMATICS_MODES:
        raise ValueError(f"solve.kinematics must be one of {KINEMATICS_MODES}, got {mode!r}")
    if mode == "off":
        return result
    have_joints = bool(samples) and all(s.joints is not None for s in samples)
    if not have_joints or problem.arm is None:
        if mode == "on":
            missing = "the arm's kinematics" if problem.arm is None else "joints for every sample"
            raise CalibrationError(f"solve.kinematics: on needs {missing}")
        return result
    joints = np.array([np.asarray(s.joints, dtype=float) for s in samples])
    flanges = np.array([np.asarray(s.T_base_flange, dtype=float) for s in samples])
    check_joints(problem.arm, joints, flanges, [s.index for s in samples])
    dets = [s.detection for s in samples]
    if any(d is None for d in dets):
        if mode == "on":
            raise CalibrationError("solve.kinematics: on needs the corners of every sample")
        return result
    accuracy = accuracy_mm if accuracy_mm > 0 else DEFAULT_ACCURACY_MM
    refined = float(noise.get("intrinsics_refined", 0.0)) == 1.0
    kp = KinematicProblem(
        setup=problem.setup, arm=problem.arm, joints=joints, T_base_flange=flanges,
        points_target_m=[d.points_target_m for d in dets], corners_px=[d.corners_px for d in dets],
        intrinsics=problem.intrinsics if refined else result.intrinsics, X0=result.X, Y0=result.Y,
        priors=default_priors(problem.arm, accuracy),
        sigma_px=max(float(noise.get("pixel_px", 0.2)), 1e-3),
        sigma_robot_rot_rad=max(np.radians(float(noise.get("robot_rotation_deg", 0.01))), 1e-6),
        sigma_robot_trans_m=max(1e-3 * float(noise.get("robot_translation_mm", 0.1)), 1e-6),
        indices=[s.index for s in samples],
    )
    kr, choice = _fit_choosing_intrinsics(kp, mode, problem.intrinsics,
                                          result.intrinsics if refined else None)
    block = kinematics_block(problem.setup, kr, mode, problem.arm.to_dict())
    if choice is not None:
        if not kr.used:
            choice["reason"] += ("; the kinematic model is not used, so the transform-only "
                                 "solve's refined intrinsics stand")
        block["intrinsics"] = choice
    if not kr.used:
        return replace(result, kinematics=block)
    if choice is not None and choice["kept"] == "given":
        result = replace(
            result, intrinsics=problem.intrinsics,
            method=result.method.replace("+intrinsics", ""),
            noise={**result.noise, "intrinsics_refined": 0.0})
    task = problem.task or task_of_samples(list(flanges))
    tt = task_transform(problem.setup, problem.arm, kr.theta, kr.X, joints, task)
    block["task"] = task.to_dict()
    block["task_from"] = "given" if problem.task is not None else "samples"
    block["predicted_touch_error_mm"] = {"rms": tt.rms_mm, "max": tt.max_mm,
                                         "poses": tt.n_poses}
    return replace(result, X=tt.X, Y=kr.Y, kinematics=block,
                   method=result.method + "+kinematics")


def _fit_choosing_intrinsics(kp: KinematicProblem, mode: str, given: Intrinsics,
                             refined: Intrinsics | None) -> tuple[KinematicResult, dict | None]:
    """The kinematic fit with the intrinsics chosen under it (module docstring).

    ``kp`` holds the given intrinsics; ``refined`` are the transform-only solve's
    refined ones (None: it kept the given, and so does this). Returns the fit
    kept and, with ``refined``, the choice as the ``kinematics.intrinsics``
    block: ``kept`` (``given`` | ``refined``), ``likelihood_ratio``, ``dof``.
    """
    kr = fit_kinematics(kp, mode)
    if refined is None:
        return kr, None
    noise = {"px": kr.sigma_px, "rot": kr.sigma_robot_rot_rad, "trans": kr.sigma_robot_trans_m}
    kp_refined = replace(kp, intrinsics=refined)
    at_common = fit_kinematics(kp_refined, mode, noise=noise)
    dof = len(intrinsics_prior_sigma(given))
    lr = float(kr.cost - at_common.cost)
    threshold = float(chi2.ppf(1.0 - INTRINSICS_TEST_LEVEL, dof))
    keep = lr > threshold
    choice = {"kept": "refined" if keep else "given", "likelihood_ratio": lr, "dof": dof,
              "reason": (f"likelihood ratio of the refined intrinsics with the arm modelled "
                         f"{lr:.1f}, {'above' if keep else 'not above'} {threshold:.1f} "
                         f"(chi-square, {dof} dof, level {INTRINSICS_TEST_LEVEL:g}): "
                         + ("the refined intrinsics fit better" if keep else
                            "the arm's error, not the lens, explained the misfit; "
                            "the given intrinsics are kept"))}
    return (fit_kinematics(kp_refined, mode) if keep else kr), choice


def check_kinematics_schema(block: dict) -> None:
    """Refuse a ``kinematics`` block of another schema or a later version (ValueError naming
    ``kinematics.schema`` / ``kinematics.schema_version``); one without them is version 1."""
    schema = block.get("schema", KINEMATICS_SCHEMA)
    if schema != KINEMATICS_SCHEMA:
        raise ValueError(f"kinematics.schema: {schema!r} is not {KINEMATICS_SCHEMA!r}")
    version = block.get("schema_version", KINEMATICS_SCHEMA_VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or not (
            1 <= version <= KINEMATICS_SCHEMA_VERSION):
        raise ValueError(f"kinematics.schema_version: {version!r}: this handeye reads "
                         f"version {KINEMATICS_SCHEMA_VERSION}; update handeye")


def physical_arm_of(block: dict) -> tuple[ArmGeometry, np.ndarray]:
    """The controller's kinematics and the physical arm's parameters from a result's
    ``kinematics`` block (parameters not listed, held or unused are 0).

    Raises
    ------
    ValueError : the block lacks ``arm`` or names an unknown parameter.
    """
    if not isinstance(block, dict) or not isinstance(block.get("arm"), dict):
        raise ValueError("kinematics.arm: missing")
    check_kinematics_schema(block)
    arm = ArmGeometry.from_dict(block["arm"])
    names = parameter_names()
    theta = np.zeros(len(names))
    if block.get("used"):
        for name, entry in (block.get("parameters") or {}).items():
            if name not in names:
                raise ValueError(f"kinematics.parameters: unknown parameter {name!r}")
            theta[names.index(name)] = float(entry["value"])
    return arm, theta


def parameter_covariance(block: dict) -> np.ndarray:
    """(N_PARAMS, N_PARAMS) covariance of the parameters of a ``kinematics`` block, from
    their ``sigma`` and ``correlations`` (0 rows and columns for held or unlisted ones).

    Raises ValueError naming the key when the correlations do not fit the parameters.
    """
    names = parameter_names()
    n = len(names)
    cov = np.zeros((n, n))
    params = block.get("parameters") or {}
    corr = block.get("correlations") or {}
    listed = list(corr.get("names") or [])
    matrix = np.asarray(corr.get("matrix") or np.zeros((0, 0)), dtype=float)
    if matrix.shape != (len(listed), len(listed)):
        raise ValueError("kinematics.correlations: matrix does not fit names")
    sig = {}
    for name, entry in params.items():
        if name not in names:
            raise ValueError(f"kinematics.parameters: unknown parameter {name!r}")
        sig[name] = float(entry.get("sigma", 0.0))
    idx = [names.index(m) for m in listed]
    for a, ia in enumerate(idx):
        for b, ib in enumerate(idx):
            cov[ia, ib] = matrix[a, b] * sig.get(listed[a], 0.0) * sig.get(listed[b], 0.0)
    for name, s in sig.items():  # a parameter without correlations: its variance alone
        i = names.index(name)
        if name not in listed:
            cov[i, i] = s * s
    return cov
