"""The path check every move of a run passes before the arm moves.

:class:`MoveGuard` holds what the check needs from the cell (model, home,
envelope, target) and the run's current estimates of the camera and target
mounting, and checks the moveJ path from where the arm stands to where it is
sent (:func:`planner.paths.check_joint_path`).

Before the run has an estimate of ``X`` / ``Y`` (no guess in the config and
no bootstrap yet), the parts of the check that need them are left out: the
camera keep-out sphere (eye-to-hand) and the tool points (target outline
eye-to-hand, camera eye-in-hand). Only the bootstrap moves, small rotations
and translations about home, are made in that state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.bodies import Capsules, ToolBodySizes
from planner.candidates import mount_capsules, mount_points
from planner.models import URModel
from planner.paths import DEFAULT_STEP_RAD, PathCheck, check_joint_path
from planner.safety import Envelope
from solver.problem import Setup, TargetSpec
from solver.transforms import Array

HOME_ADVICE = (
    "jog the arm near home first (freedrive or the pendant), or run `handeye teach` to "
    "record a home pose from where it stands"
)


@dataclass
class MoveGuard:
    """Checks moveJ paths of one cell against its envelope.

    Attributes
    ----------
    setup, model, q_home, envelope, target : the cell.
    X, Y : current estimates of ``T_cammount_camera`` and ``T_tgtmount_target``
        (4x4, m), or None while unknown.
    step_rad : joint resolution of the path check [rad].
    """

    setup: Setup
    model: URModel
    q_home: Array
    envelope: Envelope
    target: TargetSpec
    X: Array | None = None
    Y: Array | None = None
    step_rad: float = DEFAULT_STEP_RAD
    tool_bodies: ToolBodySizes | None = None

    def capsules(self) -> Capsules | None:
        """The body on the flange as capsules once the estimate it needs is known: the
        target plate (eye-to-hand, from Y) or the camera body (eye-in-hand, from X)."""
        needed = self.Y if self.setup == "eye_to_hand" else self.X
        if self.tool_bodies is None or needed is None:
            return None
        X = np.eye(4) if self.X is None else np.asarray(self.X, dtype=float)
        Y = np.eye(4) if self.Y is None else np.asarray(self.Y, dtype=float)
        return mount_capsules(self.setup, X, Y, self.target, self.tool_bodies)

    def mount(self) -> tuple[Array | None, Array | None]:
        """``(tool_points_flange, T_base_camera)`` from the current estimates.

        Each part is None while the estimate it needs is unknown.
        """
        X = None if self.X is None else np.asarray(self.X, dtype=float)
        Y = None if self.Y is None else np.asarray(self.Y, dtype=float)
        if self.setup == "eye_to_hand":
            tool = None if Y is None else mount_points(self.setup, np.eye(4), Y, self.target)[0]
            return tool, X
        return (None if X is None else mount_points(self.setup, X, np.eye(4), self.target)[0]), None

    def check(self, q_from: Array, q_to: Array) -> PathCheck:
        """The verdict on the moveJ path from ``q_from`` to ``q_to`` (6,) [rad]."""
        tool, T_base_camera = self.mount()
        return check_joint_path(
            self.model, q_from, q_to, self.q_home, self.envelope, step_rad=self.step_rad,
            T_base_camera=T_base_camera, tool_points_flange=tool,
            tool_capsules_flange=self.capsules(),
        )
