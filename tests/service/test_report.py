"""The calibration report's content, from a run log written here (no browser)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from service.log.logreader import LogError
from service.log.recording import RunRecorder
from service.log.report import noise_rows, render_report, report_context
from service.sim.controller import POLYSCOPE_VERSION, SERIAL_NUMBER
from solver.problem import Detection, Intrinsics
from solver.projection import project_points
from solver.transforms import invert_transform, make_transform, rotvec_to_matrix
from tests.service.report_fixtures import APPROVER

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
INTR = Intrinsics(K=[[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]], dist=[0.0] * 5,
                  width=640, height=480)
X = make_transform(rotvec_to_matrix([3.0, 0.1, 0.0]), [0.5, 0.0, 1.2])   # T_base_camera
Y = make_transform(np.eye(3), [0.0, 0.0, 0.05])                           # T_flange_target
GRID = np.array([[x, y, 0.0] for x in np.linspace(0, 0.1, 5) for y in np.linspace(0, 0.08, 4)])


def _flange(i: int) -> np.ndarray:
    return make_transform(rotvec_to_matrix([3.1, 0.05 * i, 0.02 * i]), [0.5, 0.02 * i, 0.45])


def _result(rejected: list[dict]) -> dict:
    return {
        "setup": "eye_to_hand", "T_base_camera": X.tolist(), "T_flange_target": Y.tolist(),
        "camera": INTR.to_dict(), "samples_used": [0, 2], "samples_rejected": rejected,
        "residuals": {"reprojection_rms_px": 0.2, "rotation_rms_deg": 0.01,
                      "translation_rms_mm": 0.1},
        "uncertainty": {"rotation_deg_1sigma": 0.02, "translation_mm_1sigma": 0.2,
                        "target_rotation_deg_1sigma": 0.02, "target_translation_mm_1sigma": 0.2},
        "per_sample": [{"index": i, "reprojection_rms_px": 0.2, "rotation_deg": 0.01,
                        "translation_mm": 0.1} for i in (0, 2)],
        "method": "test", "noise": {"pixel_px": 0.2}, "accepted": False,
        "why": ["reprojection RMS too large"],
    }


@pytest.fixture
def run_log(tmp_path):
    return _write_log(tmp_path / "run.mcap", _result([{"index": 1, "reason": "target not found"}]))


def _write_log(path, result: dict, metadata: dict | None = None):
    rec = RunRecorder(path, config_text="setup: eye_to_hand\n", software_version="9.9.9",
                      metadata=metadata)
    for i in range(3):
        C = invert_transform(X) @ _flange(i) @ Y
        uv = project_points(GRID, C, INTR) + (0.3 if i == 2 else 0.0)
        det = None if i == 1 else Detection(uv, GRID, None)
        rec.log_frame(i, np.full((480, 640), 120, np.uint8), 1_000 + i, INTR,
                      T_base_flange=_flange(i), joints=None, detection=det,
                      reason="target not found" if det is None else None)
    rec.log_result(result)
    rec.close()
    return rec.path


def test_the_summary_names_the_software_version_and_the_verdict(run_log):
    html = render_report(report_context(run_log, replay=False))
    assert "9.9.9" in html and "NOT ACCEPTED" in html and "reprojection RMS too large" in html


def test_a_rejected_frame_keeps_its_thumbnail_with_the_reason(run_log):
    html = render_report(report_context(run_log, replay=False))
    assert re.search(r'<figure class="rejected">.*?rejected: target not found</figcaption>',
                     html, re.S)


def test_reprojected_corners_follow_the_result_through_the_reported_pose(run_log):
    ctx = report_context(run_log, replay=False)
    assert len(ctx["thumbnails"]) == 3
    # sample 2's detections were shifted by 0.3 px: the largest residual sets the gain
    assert ctx["residual_gain"] == pytest.approx(18.0 / (0.3 * np.sqrt(2) * 360 / 640), rel=1e-6)


def test_the_change_against_a_previous_calibration_is_reported(run_log):
    moved = X.copy()
    moved[0, 3] += 0.002
    ctx = report_context(run_log, previous={"T_base_camera": moved.tolist()}, replay=False)
    assert ctx["change"]["translation_mm"] == pytest.approx(2.0)
    assert ctx["change"]["rotation_deg"] == pytest.approx(0.0, abs=1e-9)


def test_a_log_with_a_result_but_no_frames_gets_a_report_that_says_no_station_was_logged(
        tmp_path):
    rec = RunRecorder(tmp_path / "no-frames.mcap", config_text="setup: eye_to_hand\n",
                      software_version="9.9.9")
    rec.log_result(_result([]))
    rec.close()
    html = render_report(report_context(rec.path, replay=False))
    assert re.search(r'<p id="coverage-chart"[^>]*>No frame was logged: there is no station',
                     html)
    assert 'id="residual-chart"' in html and "NOT ACCEPTED" in html


# --- a run that ended without a result is filed too ----------------------------------------

JOINTS_AT_END = [-1.5, -1.6, 1.8, -0.3, 1.57, 0.1]


def _unfinished_run(tmp_path, name: str, events: list[tuple]) -> Path:
    """A log like the runner's when it ends early: two bootstrap frames, then ``events``."""
    rec = RunRecorder(tmp_path / name, config_text="setup: eye_to_hand\n",
                      software_version="9.9.9",
                      metadata={"run_id": name, "started_utc": "2026-01-02T03:04:05.000+00:00"})
    for i, label in enumerate(("home", "bootstrap 1")):
        C = invert_transform(X) @ _flange(i) @ Y
        rec.log_frame(i, np.full((480, 640), 120, np.uint8), 1_767_323_046_000_000_000 + i,
                      INTR, T_base_flange=_flange(i), joints=None,
                      detection=Detection(project_points(GRID, C, INTR), GRID, None),
                      reason=None, label=label, step="bootstrap")
    for kind, message, level, data in events:
        rec.log_event(kind, message, level=level, data=data)
    rec.close()
    return rec.path


def test_a_failed_run_is_filed_as_not_a_calibration_result_with_its_cause_and_the_arm(tmp_path):
    path = _unfinished_run(tmp_path, "failed.mcap", [
        ("pose", "pose 3 of 14", "info", {"pose": 3, "step": "capture"}),
        ("error", "protective stop during capture: the arm is stopped", "error",
         {"state": "failed", "step": "capture", "joints": JOINTS_AT_END,
          "tcp_pose": [0.1, 0.5, 0.4, 3.1, 0.0, 0.0]}),
    ])
    ctx = report_context(path, replay=False)
    html = render_report(ctx)
    assert ctx["verdict"] == "NOT A CALIBRATION RESULT" and not ctx["complete"]
    assert ctx["end"]["state"] == "failed" and ctx["end"]["last_action"] == "pose 3 of 14"
    assert "protective stop during capture" in html
    assert "-85.94, -91.67, 103.13" in ctx["end"]["arm"]["joints_deg"]
    assert re.search(r'id="not-a-result".*NOT A CALIBRATION RESULT', html, re.S)
    assert len(ctx["thumbnails"]) == 2 and "ACCEPTED" not in html.replace("NOT ACCEPTED", "")


def test_a_cancelled_run_is_filed_with_the_refused_approval(tmp_path):
    path = _unfinished_run(tmp_path, "cancelled.mcap", [
        ("awaiting_approval", "the plan of 14 poses waits for approval", "info",
         {"stage": "plan", "step": "approval"}),
        ("not_approved", "the plan was not approved", "info",
         {"stage": "plan", "by": "operator at the terminal (user qe)"}),
        ("error", "the plan was not approved; the arm is at home; 2 frames kept", "warning",
         {"state": "cancelled", "step": "approval", "joints": JOINTS_AT_END}),
    ])
    ctx = report_context(path, replay=False)
    assert ctx["end"]["state"] == "cancelled"
    assert [(a["stage"], a["answer"], a["by"]) for a in ctx["approvals"]] == [
        ("plan", "asked", ""), ("plan", "NOT APPROVED", "operator at the terminal (user qe)")]
    assert "NOT A CALIBRATION RESULT" in render_report(ctx)


def test_a_log_that_stops_without_an_end_is_filed_as_interrupted_at_its_last_frame(tmp_path):
    path = _unfinished_run(tmp_path, "killed.mcap", [])
    ctx = report_context(path, replay=False)
    assert ctx["end"]["state"] == "interrupted"
    assert "last logged frame (sample 1, bootstrap 1)" in ctx["end"]["arm"]["where"]


def test_an_unfinished_run_gives_the_run_start_and_its_duration(tmp_path):
    path = _unfinished_run(tmp_path, "failed.mcap", [])
    times = report_context(path, replay=False)["times"]
    assert times["started"] == "2026-01-02 03:04:05 UTC"
    assert times["duration"] == "1.0 s"  # to the last frame, 1 s after the start


def test_a_file_that_is_no_run_log_gets_a_one_line_reason(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"not mcap")
    with pytest.raises(LogError, match="not an MCAP file"):
        report_context(tmp_path / "x.mcap")


# --- figures in plain words --------------------------------------------------------------

def test_noise_rows_use_plain_names_units_and_no_exponents():
    rows = noise_rows({"cv_rms_px_intrinsics_given": 0.18593, "variance_factor": 1.2351,
                       "robot_rotation_deg": 5.72958e-07, "intrinsics_refined": 0.0})
    assert rows == [
        {"name": "held-out reprojection RMS with the given intrinsics", "value": "0.186",
         "unit": "px"},
        {"name": "variance factor of the final fit (about 1 when the noise model fits)",
         "value": "1.24", "unit": ""},
        {"name": "reported flange orientation noise, 1-sigma per axis", "value": "< 0.0001",
         "unit": "deg"},
        {"name": "camera intrinsics refined jointly in the solve", "value": "no", "unit": ""},
    ]


def test_the_acceptance_table_judges_each_limit_of_the_config(run_log):
    rows = report_context(run_log, replay=False)["acceptance"]
    assert [(r["limit"], r["measured"], r["passed"]) for r in rows] == [
        ("≤ 0.05 deg", "0.0200 deg", True), ("≤ 1 mm", "0.200 mm", True),
        ("≤ 1 px", "0.200 px", True), ("≥ 8", "2", False)]


# --- a real run on the simulated cell (one, shared) ---------------------------------------

@pytest.fixture(scope="module")
def sim_run(confirmed_sim_run):
    """The shared confirmed run on the simulated controller, its report context and HTML."""
    ctx = report_context(confirmed_sim_run, replay=False)
    return confirmed_sim_run, ctx, render_report(ctx)


@pytest.mark.slow
def test_the_header_names_the_run_the_cell_its_start_duration_and_verdict(sim_run):
    path, ctx, html = sim_run
    assert ctx["run_id"] == path.stem
    assert ctx["cell"].startswith(f"UR5 s/n {SERIAL_NUMBER} at ")
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", ctx["times"]["started"])
    assert re.fullmatch(r"(\d+ min )?\d+\.\d s", ctx["times"]["duration"])
    header = html.split('<div id="header">')[1].split("</div>\n")[1]
    for shown in (path.stem, SERIAL_NUMBER, ctx["times"]["started"], ctx["verdict"],
                  "Report generated"):
        assert shown in header


@pytest.mark.slow
def test_the_robot_model_serial_and_software_come_from_the_controller(sim_run):
    robot = sim_run[1]["identity"]["robot"]
    assert robot["serial_number"] == SERIAL_NUMBER
    assert robot["model"] == "UR5" and robot["configured_model"] == "ur5e"
    assert robot["software"] in POLYSCOPE_VERSION  # ur_rtde keeps the version number


@pytest.mark.slow
def test_the_camera_and_the_intrinsics_used_are_named(sim_run):
    path, ctx, html = sim_run
    cfg = yaml_doc(path)["camera"]
    assert ctx["identity"]["camera"]["driver"] == "sim"
    intr = ctx["intrinsics"]
    refined = ctx["result"]["noise"]["intrinsics_refined"] == 1.0
    assert (intr["width"], intr["height"]) == (cfg["width"], cfg["height"])
    assert ("refined jointly" in intr["how"]) == refined
    if not refined:
        assert intr["K"] == cfg["K"] and intr["dist"] == cfg["dist"]
    assert 'id="intrinsics"' in html and "1280 × 1024 px" in html


@pytest.mark.slow
def test_the_plan_approval_names_who_approved_and_when(sim_run):
    approvals = sim_run[1]["approvals"]
    approved = [a for a in approvals if a["answer"] == "APPROVED"]
    assert [(a["stage"], a["by"]) for a in approved] == [("bootstrap", APPROVER),
                                                          ("plan", APPROVER)]
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", approved[0]["time"])


@pytest.mark.slow
def test_bootstrap_samples_are_marked_in_the_sample_table(sim_run):
    rows = sim_run[1]["samples"]
    marked = [r["label"] for r in rows if r["bootstrap"]]
    assert marked[0] == "home" and all(m.startswith("bootstrap ") for m in marked[1:])
    assert all(r["label"].startswith("pose ") for r in rows if not r["bootstrap"])
    table = sim_run[2].split('id="samples"')[1].split("</table>")[0]
    assert table.count("BOOTSTRAP") == len(marked)


@pytest.mark.slow
def test_the_noise_table_shows_no_internal_keys(sim_run):
    table = sim_run[2].split('id="noise"')[1].split("</table>")[0]
    assert "held-out reprojection RMS with the given intrinsics" in table
    assert not re.search(r"cv_rms|variance_factor|\de-\d", table)


@pytest.mark.slow
def test_the_real_runs_acceptance_rows_pass_as_its_verdict_says(sim_run):
    ctx = sim_run[1]
    assert all(r["passed"] for r in ctx["acceptance"]) == ctx["accepted"]
    assert len(re.findall(r"<td class=\"(pass|fail)\">", sim_run[2])) == 4


def yaml_doc(path: Path) -> dict:
    import yaml

    from service.log.logreader import read_run

    return yaml.safe_load(read_run(path).config_text)


@pytest.mark.slow
def test_a_run_cancelled_at_its_approval_is_filed_with_who_refused_and_where_the_arm_was(
        tmp_path):
    """The real runner on the in-process simulated arm (no controller process)."""
    import threading

    import yaml

    from service.config import parse_config
    from service.run.events import Approval
    from service.run.runner import RunOptions, run_calibration

    doc = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    doc["robot"]["driver"] = "simulated"
    doc["sim"]["time_scale"] = 20.0
    doc["output"] = {"dir": str(tmp_path / "runs"), "live": {"enabled": False}}
    out = run_calibration(parse_config(doc, source="sim.yaml"), yaml.safe_dump(doc),
                          RunOptions(n_poses=6, approve=lambda doc, preview: Approval(
                              doc["stage"] != "plan", by=APPROVER)),  # the first moves only
                          lambda ev: None, threading.Event())
    assert out.state == "cancelled", out.error
    ctx = report_context(out.mcap_path, replay=False)
    assert ctx["verdict"] == "NOT A CALIBRATION RESULT" and ctx["end"]["state"] == "cancelled"
    assert ("plan", "NOT APPROVED", APPROVER) in [
        (a["stage"], a["answer"], a["by"]) for a in ctx["approvals"]]
    home_deg = ", ".join(f"{np.degrees(v):.2f}" for v in doc["robot"]["home_joints_rad"])
    assert ctx["end"]["arm"]["where"] == "where the arm stood when the run ended"
    assert ctx["end"]["arm"]["joints_deg"].replace("-0.00", "0.00") == home_deg
    assert all(r["bootstrap"] for r in ctx["samples"]) and ctx["samples"]


def test_a_dry_run_is_filed_as_a_dry_run_not_as_an_interrupted_one(tmp_path):
    rec = RunRecorder(tmp_path / "dry.mcap", config_text="setup: eye_to_hand\n",
                      software_version="9.9.9", metadata={"mode": "dry_run"})
    rec.log_event("result", "dry run complete: nothing moved", data={"checks": {}})
    rec.close()
    end = report_context(rec.path, replay=False)["end"]
    assert end["state"] == "dry run"
    assert end["cause"].startswith("dry run complete: nothing moved: a dry run checks the cell")


def test_approvals_of_every_stage_are_listed_in_order(tmp_path):
    """The two-stage flow: each stage asked as a step ``approval`` naming its stage."""
    path = _unfinished_run(tmp_path, "stages.mcap", [
        ("step", "waiting for the operator to approve the first moves: 7 bootstrap moves",
         "info", {"step": "approval", "stage": "bootstrap"}),
        ("log", "bootstrap moves approved by the operator", "info",
         {"step": "approval", "stage": "bootstrap"}),
        ("step", "the plan of 14 poses waits for approval", "info",
         {"step": "approval", "stage": "plan"}),
        ("approved", "plan approved by API client b", "info",
         {"step": "capture", "stage": "plan", "by": "API client b"}),
    ])
    rows = [(a["stage"], a["answer"], a["by"]) for a in
            report_context(path, replay=False)["approvals"]]
    assert rows == [("bootstrap", "asked", ""), ("bootstrap", "APPROVED", "not recorded"),
                    ("plan", "asked", ""), ("plan", "APPROVED", "API client b")]


def test_an_older_logs_plan_approval_is_listed_once_without_an_approver(tmp_path):
    path = _unfinished_run(tmp_path, "old.mcap", [
        ("step", "waiting for the operator to approve the plan", "info", {"step": "approval"}),
        ("awaiting_approval", "the plan of 14 poses waits for approval", "info",
         {"step": "approval", "n_poses": 14}),
        ("step", "plan approved by the operator", "info", {"step": "capture"}),
    ])
    rows = [(a["answer"], a["by"]) for a in report_context(path, replay=False)["approvals"]]
    assert rows == [("asked", ""), ("APPROVED", "not recorded")]


def test_an_operators_cancel_while_a_stage_waits_is_listed_as_that_stages_answer(tmp_path):
    path = _unfinished_run(tmp_path, "cancel.mcap", [
        ("step", "the move home waits", "info", {"step": "approval", "stage": "home"}),
        ("error", "cancelled by the operator during approval; 0 frames kept", "warning",
         {"step": "approval", "state": "cancelled"}),
    ])
    rows = [(a["stage"], a["answer"]) for a in report_context(path, replay=False)["approvals"]]
    assert rows == [("home", "asked"), ("home", "CANCELLED")]


def test_a_result_that_failed_its_limits_is_marked_not_to_be_used_above_its_values(run_log):
    html = render_report(report_context(run_log, replay=False))  # accepted: False
    result = html.split("<h2>4 Result</h2>")[1]
    assert result.index('id="result-warning"') < result.index("<pre>")
    assert "NOT ACCEPTED: these values failed the acceptance limits" in result


def test_an_unfinished_runs_report_claims_neither_a_solve_nor_a_run_without_confirm(tmp_path):
    path = _unfinished_run(tmp_path, "failed.mcap", [
        ("error", "solve: too few samples", "error", {"state": "failed", "step": "solve"}),
    ])
    ctx = report_context(path, replay=False)
    html = render_report(ctx)
    assert "None: the run logged no result (failed)" in html
    assert "the run logged no solve result" in ctx["intrinsics"]["how"]
    assert "or it ended before its first approval" in html


def test_a_log_without_an_identity_event_says_what_it_lacks(tmp_path):
    ident = report_context(_unfinished_run(tmp_path, "old.mcap", []), replay=False)["identity"]
    assert ident["robot"]["serial_number"] == (
        "not logged (the log is older than the identity event)")  # it has frames: it connected
    assert ident["camera"]["device"] == "not in the config"


def test_an_older_logs_ask_without_a_stage_takes_the_stage_its_answer_names(tmp_path):
    path = _unfinished_run(tmp_path, "old.mcap", [
        ("awaiting_approval", "the plan waits for approval", "info", {"step": "approval"}),
        ("not_approved", "the plan was not approved", "info", {"stage": "plan", "by": "x"}),
    ])
    rows = [(a["stage"], a["answer"]) for a in report_context(path, replay=False)["approvals"]]
    assert rows == [("plan", "asked"), ("plan", "NOT APPROVED")]


def test_a_verify_s_report_shows_its_drift_verdict_and_no_pose_to_paste(tmp_path):
    result = _result([{"index": 1, "reason": "target not found"}])
    for key in ("accepted", "why"):
        result.pop(key)
    result["verdict"] = {"kind": "drift", "within_limits": True, "drift_mm": 0.05,
                         "drift_deg": 0.007, "limit_mm": 1.0, "limit_deg": 0.2,
                         "summary": "drift 0.050 mm, 0.0070 deg (limits 1 mm, 0.2 deg): "
                                    "within the limits"}
    path = _write_log(tmp_path / "verify.mcap", result, metadata={"mode": "verify"})
    html = render_report(report_context(path, replay=False))
    assert "DRIFT WITHIN LIMITS" in html and "ACCEPTED" not in html
    assert "PolyScope pose" not in html and "ROS 2:" not in html
