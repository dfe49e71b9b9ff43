"""A camera that stops delivering images ends the run early, in a safe state.

Real parts: the simulated UR controller process driven by the real ``ur_rtde``
client, rendered frames checked and detected with OpenCV, the MCAP log.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.e2e.test_run_sim import run, sim_config

pytestmark = pytest.mark.slow


def _poses_reached(events) -> list[int]:
    return [e.data["pose"] for e in events if e.kind == "pose"]


def _safe_state(events):
    (ev,) = [e for e in events if e.kind == "safe_state"]
    return ev


@pytest.mark.parametrize("fault", ["camera_frozen_from_pose", "camera_black_from_pose"])
def test_a_dead_camera_aborts_after_max_bad_frames_and_the_arm_returns_home(tmp_path, fault):
    cfg, text = sim_config(tmp_path, faults={fault: 2})
    out, events = run(cfg, text, n_poses=8)
    assert out.state == "failed"
    assert "3 unusable frames in a row" in out.error
    # two grabs at pose 2 and the third at pose 3: never all 8 poses
    assert max(_poses_reached(events)) == 3
    ev = _safe_state(events)
    assert ev.data["action"] == "return_home"
    assert "returned home" in out.error
    assert np.allclose(ev.data["joints"], cfg.robot.home_joints_rad, atol=2e-3)


def test_max_bad_frames_is_configurable(tmp_path):
    cfg, text = sim_config(tmp_path, faults={"camera_frozen_from_pose": 2})
    cfg.camera.max_bad_frames = 5
    out, events = run(cfg, text, n_poses=8)
    assert out.state == "failed"
    assert "5 unusable frames in a row" in out.error
    assert max(_poses_reached(events)) == 4
