"""Where the arm ends when a run fails: the defined safe states.

After any failure the arm is first stopped (``stopj``). Then:

- it is **returned home** when the controller can move (connected, no
  protective or emergency stop) and the moveJ path from where it stands to
  home passes the same checks as every planned move
  (:func:`planner.paths.check_joint_path`);
- otherwise it **stays stopped where it is**, and the reason is reported.

A cancel by the operator stops the arm where it is (the operator asked it to
stop), with one exception: a run cancelled while it waits for the operator's
approval of the plan is at home already.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.paths import PathCheck
from service.robot.base import RobotState
from solver.transforms import Array

AT_HOME_RAD = 1e-3


@dataclass
class SafeStateDecision:
    """What to do with the arm after a failure, and why.

    Attributes
    ----------
    action : ``"return_home"`` (move home), ``"at_home"`` (already there, nothing
        to do) or ``"stay"`` (stay stopped where it is).
    why : one line for the operator.
    """

    action: Literal["return_home", "at_home", "stay"]
    why: str


def decide_safe_state(
    state: RobotState | None, q: Array | None, q_home: Array, path_home: PathCheck | None
) -> SafeStateDecision:
    """Decide the safe state after a failure.

    Parameters
    ----------
    state : the controller's state after the stop (None: not readable).
    q : (6,) joints where the arm stands [rad] (None: not readable).
    q_home : (6,) home joints [rad].
    path_home : the check of the moveJ path from ``q`` to home (None: not checked).
    """
    if state is None or not state.connected or q is None:
        return SafeStateDecision("stay", "the arm is stopped where it is (the controller is "
                                 "not reachable)")
    if state.protective_stop or state.emergency_stop:
        which = "protective stop" if state.protective_stop else "emergency stop"
        return SafeStateDecision("stay", f"the arm is stopped where it is ({which}); clear it on "
                                 "the pendant")
    if np.max(np.abs(np.asarray(q, dtype=float) - np.asarray(q_home, dtype=float))) <= AT_HOME_RAD:
        return SafeStateDecision("at_home", "the arm is at home")
    if path_home is None or not path_home.safe:
        why = path_home.reason if path_home is not None else "not checked"
        return SafeStateDecision("stay", f"the arm is stopped where it is (the path home is not "
                                 f"safe: {why})")
    return SafeStateDecision("return_home", "the arm returned home")
