"""The predicted touch error over the working volume, as a result JSON carries it and as
every view (the CLI's solve/calibrate output, the report, the dashboard) says it.

The numbers are :mod:`solver.touch`'s (:func:`solver.touch.touch_error_map` with a
kinematics estimate, :func:`solver.touch.transform_only_map` without); this module
only gathers their inputs from a result and its problem, and words them.
"""

from __future__ import annotations

import numpy as np

from solver.problem import HandEyeProblem

TOUCH_ERROR_SCHEMA = "handeye-touch-error/1"
TOUCH_ERROR_SCHEMA_VERSION = 1
"""The version of the result JSON's ``touch_error`` block (its keys and their meaning,
docs/dataset-format.md), as ``kinematics`` carries ``handeye-kinematics/1``. A block
without ``schema`` was written before the field was added and is version 1."""


def _none_for_nan(grid) -> list[list[float | None]]:
    """A 2-D grid as nested lists, NaN (not reached) as None."""
    return [[float(v) if np.isfinite(v) else None for v in row]
            for row in np.asarray(grid, dtype=float)]


def correction_unavailable_reason(out: dict) -> str | None:
    """Why a result's commands cannot go through a corrected arm, or None when they can."""
    block = out.get("kinematics")
    if isinstance(block, dict) and block.get("used"):
        return None
    if isinstance(block, dict):
        return f"the kinematic error model was not used ({block.get('reason') or 'not used'})"
    return ("no kinematics estimate (it needs joints for every sample, a UR robot.model and "
            "solve.kinematics auto or on)")


def touch_error_block(out: dict, problem: HandEyeProblem) -> dict | None:
    """The ``touch_error`` block of a result JSON: the predicted touch error over the
    working volume, with and without correction, and its top view (docs/dataset-format.md).

    With a used ``kinematics`` block: :func:`solver.touch.touch_error_map` of the estimated
    arm; otherwise :func:`solver.touch.transform_only_map` of the camera's statistical
    1-sigma, with correction unavailable. The volume is the problem's ``task``, else the
    box of the used samples' flange positions. None without used samples.
    """
    from solver.kinematic_solve import parameter_covariance, physical_arm_of
    from solver.problem import unknown_names
    from solver.touch import task_of_samples, touch_error_map, transform_only_map

    used = set(int(i) for i in out.get("samples_used") or [])
    samples = [s for s in problem.samples if s.index in used]
    if not samples:
        return None
    flanges = np.array([np.asarray(s.T_base_flange, dtype=float) for s in samples])
    task = problem.task or task_of_samples(list(flanges))
    x_name, _ = unknown_names(out["setup"])
    reason = correction_unavailable_reason(out)
    if reason is None:
        block = out["kinematics"]
        arm, theta = physical_arm_of(block)
        m = touch_error_map(out["setup"], arm, theta, parameter_covariance(block),
                            np.asarray(out[x_name]), np.asarray(block[x_name]),
                            np.array([np.asarray(s.joints, dtype=float) for s in samples]),
                            task)
    else:
        u = out.get("uncertainty") or {}
        stat = u.get("statistical") or u
        m = transform_only_map(out["setup"], np.asarray(out[x_name]), flanges, task,
                               float(stat.get("translation_mm_1sigma") or 0.0),
                               float(stat.get("rotation_deg_1sigma") or 0.0))
    return touch_error_json(m, task, "given" if problem.task is not None else "samples",
                            reason)


def touch_error_json(m, task, task_from: str, correction_unavailable: str | None) -> dict:
    """The ``touch_error`` block of a :class:`solver.touch.TouchErrorMap` over ``task``
    (``task_from``: ``given`` or ``samples``; ``correction_unavailable``: why, or None)."""
    summary = m.summary()
    return {
        "schema": TOUCH_ERROR_SCHEMA,
        "schema_version": TOUCH_ERROR_SCHEMA_VERSION,
        "basis": m.basis,
        "task": task.to_dict(),
        "task_from": task_from,
        "uncorrected": summary["uncorrected"],
        "corrected": summary["corrected"],
        "systematic": summary["systematic"],
        "correction_unavailable": correction_unavailable,
        "grid": {"x_m": m.x_m.tolist(), "y_m": m.y_m.tolist(), "z_m": m.z_m.tolist()},
        "top_view_uncorrected_mm": _none_for_nan(m.top_view("uncorrected")),
        "top_view_corrected_mm": (None if m.corrected_mm is None
                                  else _none_for_nan(m.top_view("corrected"))),
    }


def _mm(v) -> str:
    return "n/a" if v is None else f"{float(v):.3f}"


def touch_error_lines(block: dict | None) -> list[str]:
    """The predicted touch error over the working volume (a result's ``touch_error``):
    without correction, and with it or why it is unavailable (RMS and max, mm)."""
    if not block:
        return []
    task = block.get("task") or {}
    lo, hi = task.get("box_min_m") or [0, 0, 0], task.get("box_max_m") or [0, 0, 0]
    box = " x ".join(f"{1000 * (b - a):.0f}" for a, b in zip(lo, hi, strict=False))
    u, c = block.get("uncorrected") or {}, block.get("corrected")
    src = "given task box" if block.get("task_from") == "given" else "box of the samples"
    grid = block.get("grid") or {}
    n = int(np.prod([len(grid.get(k) or []) for k in ("x_m", "y_m", "z_m")]))
    reached = int(u.get("points", 0))
    points = f"{reached} points" if reached == n else f"{reached} of {n} points within reach"
    lines = [f"predicted touch error over the working volume ({src}, {box} mm, {points}):"]
    if block.get("basis") == "kinematics":
        sys_rms = (block.get("systematic") or {}).get("rms")
        lines.append(f"  without correction (this camera pose, the controller's IK): "
                     f"RMS {_mm(u.get('rms'))} mm, max {_mm(u.get('max'))} mm (the estimated "
                     f"arm's systematic error, RMS {_mm(sys_rms)} mm, and the estimate's "
                     "1-sigma)")
        lines.append(f"  with correction (handeye correct; the estimate's 1-sigma): "
                     f"RMS {_mm((c or {}).get('rms'))} mm, max {_mm((c or {}).get('max'))} mm")
    else:
        lines.append(f"  transform only (the camera's 1-sigma at the tip; the arm taken as the "
                     f"controller's model): RMS {_mm(u.get('rms'))} mm, max "
                     f"{_mm(u.get('max'))} mm")
        lines.append(f"  correction unavailable: {block.get('correction_unavailable')}")
    return lines


def planned_touch_error_lines(figures: dict | None) -> list[str]:
    """What a plan made for the kinematic error model predicts, in words: the touch-error
    1-sigma over the task volume with the model on and off (RMS and max, mm) and the
    poses the model needs (``figures``: :func:`planner.kinematic_plan.plan_figures`).
    The same lines in ``handeye plan``, the report and (in JavaScript) the dashboard."""
    if not figures or "touch_error_mm_1sigma" not in figures:
        return []
    on = figures["touch_error_mm_1sigma"]["model_on"]
    off = figures["touch_error_mm_1sigma"]["model_off"]
    needed = figures.get("needed_poses")
    return [
        f"predicted touch error 1-sigma over the task volume ({on['task_poses']} poses): "
        f"model on RMS {on['rms_mm']:.2f} mm, max {on['max_mm']:.2f} mm; "
        f"model off RMS {off['rms_mm']:.2f} mm, max {off['max_mm']:.2f} mm",
        "poses the model needs: " + (f"{needed}" if needed is not None else "more than looked at")
        + f" ({figures.get('needed_rule', '')})",
    ]
