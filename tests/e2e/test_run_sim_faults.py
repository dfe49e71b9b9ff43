"""Faults injected into the simulated cell during the automated run: a protective stop,
a dropped connection, bad frames, the target out of view, a cancel. Each run keeps what
it captured in its log.

Real parts throughout: the simulated UR controller runs as its own process on
127.0.0.1 and is driven by the real ``ur_rtde`` client; frames are rendered
and detected with OpenCV; the log is a real MCAP file.
"""

import pytest

from service.log.logreader import read_run
from tests.e2e.test_run_sim import run, sim_config

pytestmark = pytest.mark.slow


def test_protective_stop_at_pose_5_stops_the_run_and_keeps_the_frames(tmp_path):
    cfg, text = sim_config(tmp_path, faults={"protective_stop_at_pose": 5})
    out, events = run(cfg, text, n_poses=8)
    assert out.state == "failed"
    assert "protective stop" in out.error
    log = read_run(out.mcap_path)
    captured = [e for e in events if e.kind == "detection"]
    assert len(log.samples) == len(captured)
    assert any(e.data.get("pose") == 5 for e in events if e.kind == "pose")
    assert not any(e.data.get("pose") == 6 for e in events if e.kind == "pose")


def test_connection_drop_mid_run_ends_cleanly_or_recovers(tmp_path):
    cfg, text = sim_config(tmp_path, faults={"drop_connection_at_pose": 3})
    out, events = run(cfg, text, n_poses=6)
    log = read_run(out.mcap_path)
    assert len(log.samples) == len([e for e in events if e.kind == "detection"])
    if out.state == "failed":
        assert "connect" in out.error.lower()
    else:
        assert out.state == "succeeded"


def test_black_and_stale_frames_are_retried_and_the_run_succeeds(tmp_path):
    cfg, text = sim_config(tmp_path, faults={"black_frame_at_poses": [2],
                                             "stale_frame_at_poses": [4]})
    out, events = run(cfg, text, n_poses=6)
    assert out.state == "succeeded", out.error
    warnings = " ".join(e.message for e in events if e.kind == "log")
    assert "black" in warnings and "stale" in warnings


def test_target_out_of_view_at_three_poses_is_skipped_with_a_reason(tmp_path):
    cfg, text = sim_config(tmp_path, faults={"target_hidden_at_poses": [2, 3, 5]})
    out, events = run(cfg, text, n_poses=8)
    assert out.state == "succeeded", out.error
    skipped = [e for e in events if e.kind == "detection" and not e.data["found"]]
    assert len(skipped) == 3
    assert len(out.result["samples_rejected"]) >= 3
    assert all(r["reason"] for r in out.result["samples_rejected"])


def test_cancel_mid_run_stops_and_keeps_what_was_captured(tmp_path):
    cfg, text = sim_config(tmp_path)
    out, events = run(cfg, text, n_poses=8, cancel_at_pose=3)
    assert out.state == "cancelled"
    log = read_run(out.mcap_path)
    assert len(log.samples) == len([e for e in events if e.kind == "detection"])
    assert not any(e.data.get("pose") == 4 for e in events if e.kind == "pose")
