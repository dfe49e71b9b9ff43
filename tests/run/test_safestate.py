"""Specification of the safe state a failed run ends in (``service.run.safestate``)."""

from __future__ import annotations

import numpy as np

from planner.paths import PathCheck
from service.robot.base import RobotState
from service.run.safestate import decide_safe_state

HOME = np.array([-1.57, -1.7, 1.9, -0.2, 1.57, 0.0])
AWAY = HOME + 0.3
READY = RobotState(True, False, False, "RUNNING", AWAY)
SAFE = PathCheck(None, 20)
UNSAFE = PathCheck("at 40 % of the path (joints [...] deg): wrist singular", 20, 8, 0.4)


def test_a_ready_arm_with_a_safe_path_returns_home():
    assert decide_safe_state(READY, AWAY, HOME, SAFE).action == "return_home"


def test_an_unsafe_path_home_leaves_the_arm_stopped_and_says_why():
    d = decide_safe_state(READY, AWAY, HOME, UNSAFE)
    assert d.action == "stay"
    assert "path home is not safe" in d.why and "wrist singular" in d.why


def test_a_protective_stop_leaves_the_arm_stopped():
    state = RobotState(True, True, False, "RUNNING", AWAY)
    d = decide_safe_state(state, AWAY, HOME, SAFE)
    assert d.action == "stay" and "protective stop" in d.why


def test_a_lost_controller_leaves_the_arm_stopped():
    state = RobotState(False, False, False, "DISCONNECTED", None)
    assert decide_safe_state(state, None, HOME, None).action == "stay"


def test_an_arm_at_home_stays_there():
    assert decide_safe_state(READY, HOME, HOME, SAFE).action == "at_home"
