"""The automated run end to end on the simulated cell: the README's demo run, whose log
the tests read, an eye-in-hand cell and a dry run (the runs with faults injected are in
``test_run_sim_faults.py``, so the two files run on two workers).

Real parts throughout: the simulated UR controller runs as its own process on
127.0.0.1 and is driven by the real ``ur_rtde`` client; frames are rendered
and detected with OpenCV; the log is a real MCAP file.
"""

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from service.config import load_config, parse_config
from service.log.logreader import read_run
from service.run.runner import RunOptions, run_calibration
from solver.transforms import transform_error
from tests.service.sim_fixtures import free_loopback_host

pytestmark = pytest.mark.slow

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def sim_config(tmp_path: Path, name: str = "sim.yaml", **sim_overrides):
    doc = yaml.safe_load((CONFIGS / name).read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(tmp_path / "runs")
    doc["sim"].update(sim_overrides)
    text = yaml.safe_dump(doc)
    return parse_config(doc, source=name), text


def run(cfg, text, n_poses: int, cancel_at_pose: int | None = None, **kw):
    events = []
    cancel = threading.Event()

    def on_event(ev):
        events.append(ev)
        if cancel_at_pose and ev.kind == "pose" and ev.data.get("pose") == cancel_at_pose:
            cancel.set()

    out = run_calibration(cfg, text, RunOptions(n_poses=n_poses, **kw), on_event, cancel)
    return out, events


@pytest.fixture(scope="module")
def cli_run(demo_sim_run):
    """The README's demo path: ``handeye calibrate --json`` on the simulated cell (the
    session's shared run, tests/e2e/demo_run.py)."""
    return demo_sim_run


def test_calibration_recovers_the_simulated_truth_within_3_sigma(cli_run):
    out, cfg, _ = cli_run
    X_true, Y_true = cfg.truth()
    dr, dt = transform_error(np.asarray(out["T_base_camera"]), X_true)
    u = out["uncertainty"]
    assert dt <= 3 * u["translation_mm_1sigma"] + 0.05
    assert dr <= 3 * u["rotation_deg_1sigma"] + 0.005
    assert out["accepted"], out["why"]


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_the_good_simulated_run_passes_every_shipped_configs_acceptance_limits(cli_run, name):
    from service.run.acceptance import judge

    out, _, _ = cli_run
    verdict = judge(out, load_config(CONFIGS / name).acceptance)
    assert verdict.accepted, verdict.why


def test_calibration_uses_at_least_twelve_planned_poses(cli_run):
    out, _, _ = cli_run
    assert out["plan"]["n_poses"] >= 12
    assert len(out["samples_used"]) >= 12


def test_result_gives_paste_ready_formats(cli_run):
    out, _, _ = cli_run
    f = out["formats"]
    assert f["ur_pose_polyscope"].startswith("p[")
    assert "static_transform_publisher" in f["ros_static_transform_publisher"]
    assert np.allclose(f["matrix"], out["T_base_camera"])


def test_mcap_log_holds_every_captured_frame_and_the_result(cli_run):
    out, _, _ = cli_run
    log = read_run(out["mcap_path"])
    assert not log.truncated
    assert len(log.samples) == len(out["samples_used"]) + len(out["samples_rejected"])
    assert np.allclose(log.result["T_base_camera"], out["T_base_camera"])
    assert "setup: eye_to_hand" in log.config_text


def test_run_log_places_the_camera_in_tf_under_the_images_frame_name(cli_run):
    out, _, _ = cli_run
    log = read_run(out["mcap_path"])
    cams = [t for t in log.transforms if (t["parent"], t["child"]) == ("base", "camera")]
    assert len(cams) == 2  # from the bootstrap, and the solved one at the end
    np.testing.assert_allclose(cams[-1]["T"], out["T_base_camera"], atol=1e-9)
    assert any((t["parent"], t["child"]) == ("flange", "target") for t in log.transforms)


def test_run_log_annotates_every_frame_and_reprojects_the_used_ones(cli_run):
    from mcap.reader import make_reader

    out, _, _ = cli_run
    per_stamp: dict[int, int] = {}
    with open(out["mcap_path"], "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic == "/camera/annotations":
                per_stamp[message.log_time] = per_stamp.get(message.log_time, 0) + 1
    log = read_run(out["mcap_path"])
    assert set(per_stamp) == {s.t_ns for s in log.samples}
    assert sum(n == 2 for n in per_stamp.values()) >= len(out["samples_used"])


def test_run_log_json_channels_obey_foxglove_schema_rules(cli_run):
    from mcap.reader import make_reader

    from service.log.foxglove_rules import schema_problems, unsafe_integers

    out, _, _ = cli_run
    with open(out["mcap_path"], "rb") as f:
        reader = make_reader(f)
        for s in reader.get_summary().schemas.values():
            if s.encoding == "jsonschema":
                assert schema_problems(json.loads(s.data), s.name) == []
        for _, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                doc = json.loads(message.data)
                assert unsafe_integers(doc) == [], channel.topic
                if channel.topic != "/handeye/result":  # the result JSON is the solve's own
                    assert None not in doc.values(), channel.topic


def test_replay_of_the_run_agrees(cli_run):
    out, _, _ = cli_run
    r = subprocess.run([sys.executable, "-m", "service.cli", "replay", out["mcap_path"], "--json"],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads(r.stdout)["agree"] is True


def test_replay_reports_altered_images(cli_run, tmp_path):
    from service.log.recording import RunRecorder

    out, _, _ = cli_run
    log = read_run(out["mcap_path"])
    altered = tmp_path / "altered.mcap"
    rec = RunRecorder(altered, config_text=log.config_text, software_version="test",
                      metadata=log.metadata)
    for s in log.samples:
        img = s.image.copy()
        if s.index == 3:
            img = np.roll(img, 2, axis=1)
        from solver.problem import Detection

        det = None
        if s.corners_px is not None:
            det = Detection(s.corners_px, np.zeros((len(s.corners_px), 3)), s.ids)
        rec.log_frame(s.index, img, s.t_ns, log.intrinsics, T_base_flange=s.T_base_flange,
                      joints=s.joints, detection=det, reason=s.reason)
    rec.log_result(log.result)
    rec.close()
    r = subprocess.run([sys.executable, "-m", "service.cli", "replay", str(altered), "--json"],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 6  # ExitCode.REPLAY_DIFFERS
    rep = json.loads(r.stdout)
    assert rep["agree"] is False
    assert 3 in rep["differences"]["frames_with_moved_corners"]


def test_export_then_solve_gives_the_same_result(cli_run, tmp_path):
    out, _, _ = cli_run
    ds = tmp_path / "exported"
    r = subprocess.run([sys.executable, "-m", "service.cli", "export", out["mcap_path"], str(ds)],
                       capture_output=True, text=True, timeout=100)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "service.cli", "solve", str(ds), "--json"],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stderr
    solved = json.loads(r.stdout)
    dr, dt = transform_error(np.asarray(solved["T_base_camera"]), np.asarray(out["T_base_camera"]))
    assert dt < 1e-3 and dr < 1e-4


def test_eye_in_hand_cell_calibrates(tmp_path):
    cfg, text = sim_config(tmp_path, "sim-eye-in-hand.yaml")
    out, _ = run(cfg, text, n_poses=10)
    assert out.state == "succeeded", out.error
    X_true, _ = cfg.truth()
    dr, dt = transform_error(np.asarray(out.result["T_flange_camera"]), X_true)
    u = out.result["uncertainty"]
    assert dt <= 3 * u["translation_mm_1sigma"] + 0.05


def test_dry_run_plans_without_moving_the_arm(tmp_path):
    cfg, text = sim_config(tmp_path)
    out, events = run(cfg, text, n_poses=6, mode="dry_run")
    assert out.state == "succeeded", out.error
    assert out.result["dry_run"] and len(out.result["plan"]["poses"]) == 6
    assert not [e for e in events if e.kind == "pose"]
