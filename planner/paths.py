"""The safety check of one joint-space move (moveJ), at a given joint resolution.

A UR ``moveJ`` interpolates every joint linearly in time with a common
profile, so the arm's path is the straight line from ``q_from`` to ``q_to``
in joint space. :func:`check_joint_path` samples that line so that no joint
turns by more than ``step_rad`` between samples and runs every sample through
the per-configuration checks of :mod:`planner.safety` (joint windows, wrist-3
cable window, singularities, workspace box, keep-out planes, the camera
keep-out sphere and link clearance). It is the check of the first move from
wherever the arm stands, of every planned move and of the return home.

Frames: base frame, metres; joints in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.bodies import Capsules
from planner.models import URModel
from planner.safety import Envelope, check_configurations
from solver.transforms import Array

DEFAULT_STEP_RAD = np.radians(1.0)


@dataclass
class PathCheck:
    """The verdict on one moveJ path.

    Attributes
    ----------
    reason : None when every sample is safe, else why the first unsafe one is
        not (with where along the path it lies).
    n_samples : configurations checked, both ends included.
    first_unsafe : index of the first unsafe sample (None when safe); 0 means
        the start itself is unsafe.
    fraction : how far along the path (0..1) the first unsafe sample lies
        (None when safe).
    largest_joint_move_rad : the largest single-joint rotation of the move [rad].
    """

    reason: str | None
    n_samples: int
    first_unsafe: int | None = None
    fraction: float | None = None
    largest_joint_move_rad: float = 0.0

    @property
    def safe(self) -> bool:
        return self.reason is None


def joint_path(q_from: Array, q_to: Array, step_rad: float = DEFAULT_STEP_RAD) -> Array:
    """Samples ``(K, 6)`` [rad] of the joint-space line from ``q_from`` to ``q_to``.

    Both ends are included and no joint changes by more than ``step_rad``
    between neighbouring samples (``K >= 2``).
    """
    if not step_rad > 0:
        raise ValueError(f"step_rad must be > 0, got {step_rad}")
    q_from = np.asarray(q_from, dtype=float).reshape(6)
    q_to = np.asarray(q_to, dtype=float).reshape(6)
    steps = max(1, int(np.ceil(float(np.max(np.abs(q_to - q_from))) / step_rad)))
    frac = np.arange(steps + 1) / steps
    return q_from + (q_to - q_from) * frac[:, None]


def check_joint_path(
    model: URModel,
    q_from: Array,
    q_to: Array,
    q_home: Array,
    envelope: Envelope,
    step_rad: float = DEFAULT_STEP_RAD,
    T_base_camera: Array | None = None,
    tool_points_flange: Array | None = None,
    tool_capsules_flange: Capsules | None = None,
) -> PathCheck:
    """Check the moveJ path from ``q_from`` to ``q_to`` like every planned pose.

    Parameters
    ----------
    model : the arm.
    q_from, q_to : (6,) start and end configuration [rad].
    q_home : (6,) home configuration [rad] (the wrist-3 cable window).
    envelope : the limits.
    step_rad : largest joint change between checked samples [rad].
    T_base_camera : (4, 4) fixed camera pose (eye-to-hand keep-out sphere), or None.
    tool_points_flange : (P, 3) points fixed to the flange [m] (target outline
        eye-to-hand, camera origin eye-in-hand), or None.
    tool_capsules_flange : the body on the flange (target plate or camera body) as
        capsules in the flange frame (:func:`planner.candidates.mount_capsules`), or None.

    Returns
    -------
    PathCheck; ``reason`` names the first unsafe sample, e.g. ``"at 48 % of
    the path (joints [...] deg): wrist singular: |sin q5| = 0.012 < 0.1"``, or
    ``"the start is not safe: ..."``.
    """
    path = joint_path(q_from, q_to, step_rad)
    largest = float(np.max(np.abs(path[-1] - path[0])))
    reasons = check_configurations(
        model, path, q_home, envelope, T_base_camera=T_base_camera,
        tool_points_flange=tool_points_flange, tool_capsules_flange=tool_capsules_flange,
    )
    for k, reason in enumerate(reasons):
        if reason:
            frac = k / (len(path) - 1)
            if k == 0:
                where = "the start is not safe"
            elif k == len(path) - 1:
                where = "the end is not safe"
            else:
                deg = ", ".join(f"{v:.0f}" for v in np.degrees(path[k]))
                where = f"at {100 * frac:.0f} % of the path (joints [{deg}] deg)"
            return PathCheck(f"{where}: {reason}", len(path), k, frac, largest)
    return PathCheck(None, len(path), largest_joint_move_rad=largest)
