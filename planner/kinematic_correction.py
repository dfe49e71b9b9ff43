"""Commands that bring the physical flange where it is wanted (the corrected arm).

A result solved with the kinematic error model (:mod:`solver.kinematic_solve`)
knows the physical arm: ``fk(q; theta)``. To put the physical flange at a
wanted pose ``W`` (base frame), the joints ``q*`` with ``fk(q*; theta) = W``
are solved (seeded by the controller's closed-form IK on ``q_ref``'s branch,
nearest ``q_ref``: the branch a move from ``q_ref`` keeps), and the pose to
command, with TCP zero, is the controller's own ``fk(q*)``: the controller then
moves to ``q*`` and the physical flange reaches ``W``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.kinematics import ik_keeping_branch
from planner.models import URModel, calibrated_model, get_model
from solver.kinematic_model import ArmGeometry, fk, ik_numeric, ur_arm_geometry
from solver.transforms import Array


class OutOfReachError(ValueError):
    """A wanted pose the physical arm cannot reach; the message names it, ``index`` is its
    0-based position among the wanted poses."""

    def __init__(self, message: str, index: int):
        super().__init__(message)
        self.index = index


@dataclass
class Correction:
    """Commands for wanted physical flange poses.

    Attributes
    ----------
    command : (n, 4, 4) poses to command with TCP zero [m].
    joints : (n, 6) the joints the controller reaches there [rad].
    """

    command: Array
    joints: Array


def correct_poses(arm: ArmGeometry, theta: Array, wanted: Array,
                  q_ref: Array | None = None) -> Correction:
    """Poses to command so that the physical flange reaches each wanted pose.

    Parameters
    ----------
    arm : the controller's kinematics; theta : the physical arm's parameters.
    wanted : (n, 4, 4) wanted physical ``T_base_flange`` [m].
    q_ref : (6,) joints whose IK branch is preferred (default: the nearest to zero).

    Raises
    ------
    OutOfReachError : naming the first pose (0-based) the arm cannot reach.
    """
    model = controller_model_of(arm)
    ref = np.zeros(6) if q_ref is None else np.asarray(q_ref, dtype=float)
    commands, joints = [], []
    for k, W in enumerate(np.asarray(wanted, dtype=float).reshape(-1, 4, 4)):
        seed = ik_keeping_branch(model, W, ref)
        if seed is None:
            raise OutOfReachError(f"pose {k}: out of the arm's reach", k)
        q, ok = ik_numeric(arm, W, seed, theta, tol_m=1e-9, tol_rad=1e-9)
        if not ok:
            raise OutOfReachError(f"pose {k}: the corrected arm does not reach it", k)
        joints.append(q)
        commands.append(fk(arm, q[None])[0])
    return Correction(command=np.array(commands), joints=np.array(joints))


def arm_geometry(model: str | URModel, payload_kg: float | None = None,
                 payload_cog_m: Array | None = None) -> ArmGeometry:
    """The controller's kinematics of a UR arm with the payload, for the kinematic error
    model (:class:`solver.kinematic_model.ArmGeometry`).

    Parameters
    ----------
    model : a model name (its nominal kinematics) or a :class:`planner.models.URModel`,
        e.g. the controller's calibrated kinematics (:func:`planner.models.calibrated_model`,
        theta offsets included).
    payload_kg, payload_cog_m : the payload [kg] and its centre of gravity in the
        flange frame [m].

    The link masses are the model's (those the simulated arm's compliance uses,
    :mod:`planner.compliance`); a model without published figures gets the UR5e's
    scaled by its upper arm's length, the upper arm's and forearm's centres of
    mass at their links' midpoints (the compliances that multiply the torques are
    estimated, so only the torques' shape matters).
    """
    m = get_model(model) if isinstance(model, str) else model
    masses, coms = m.link_mass_kg, m.link_com_m
    if len(masses) != 6 or len(coms) != 6:
        ref = get_model("ur5e")
        s = abs(float(m.a[1])) / abs(float(ref.a[1]))
        masses = tuple(x * s for x in ref.link_mass_kg)
        com = list(ref.link_com_m)
        com[1] = (-0.5 * float(m.a[1]), 0.0, com[1][2] * s)
        com[2] = (-0.5 * float(m.a[2]), 0.0, com[2][2] * s)
        coms = tuple(com)
    return ur_arm_geometry(m.name, m.a, m.d, m.alpha, theta_rad=m.theta,
                           link_mass_kg=masses, link_com_m=coms,
                           payload_kg=float(payload_kg or 0.0),
                           payload_cog_m=(0.0, 0.0, 0.0) if payload_cog_m is None
                           else tuple(map(float, payload_cog_m)))


def controller_model_of(arm: ArmGeometry) -> URModel:
    """The planner's model of the arm whose kinematics ``arm`` holds (its closed-form IK
    then is the controller's): the nominal model of ``arm.name`` when the DH values
    are its own, else that model with ``arm``'s calibrated DH values."""
    nominal = get_model(arm.name)
    if all(np.array_equal(mine, theirs) for mine, theirs in (
            (arm.a_m, nominal.a), (arm.d_m, nominal.d), (arm.alpha_rad, nominal.alpha),
            (arm.theta_rad, nominal.theta))):
        return nominal
    return calibrated_model(nominal, arm.theta_rad, arm.a_m, arm.d_m, arm.alpha_rad,
                            source="the result's kinematics block")


def physical_flange_pose(arm: ArmGeometry, theta: Array, q: Array) -> Array:
    """The physical flange pose ``T_base_flange`` (4x4, m) predicted at joints ``q`` (6,)."""
    return fk(arm, np.asarray(q, dtype=float).reshape(1, 6), theta)[0]
